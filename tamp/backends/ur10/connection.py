"""Connecting to a UR controller with ur_rtde: reachability probe, the three RTDE interfaces, the
speed slider, and the controller's safety and robot modes.
"""

from __future__ import annotations

import atexit
import contextlib
import logging
import math
import os
import signal
import socket
import struct
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from tamp.backends.ur10_config import (  # re-exported (see __all__): the CLI imports them from here
    UR10Config,
)
from tamp.errors import (
    ConnectionFailed,
    TampError,
)

RTDE_PORT = 30004


DASHBOARD_PORT = 29999


SETUP_TIMEOUT = 5.0
"""How long (s) ur_rtde may take to set up its interfaces after the probe (handshakes, the control
script's upload and start) before the connection counts as stalled."""


COMMAND_TIMEOUT = 5.0
"""How long (s) ur_rtde may wait for the control script's reply to a command (``setWatchdog``,
``servoStop``, ``stopScript``, ...; a healthy controller answers within a few cycles) before the
connection counts as stalled (see :func:`call_bounded`)."""


SCRIPT_STOP_GRACE = 0.1
"""How long (s) a stopped control script is watched for a safety stop that explains it."""


SAFETY_MODES = {
    1: "normal",
    2: "reduced",
    3: "protective stop",
    4: "recovery mode",
    5: "safeguard stop",
    6: "system emergency stop",
    7: "robot emergency stop",
    8: "safety violation",
    9: "safety fault",
    10: "validate joint id",
    11: "undefined safety mode",
    12: "automatic mode safeguard stop",
    13: "three-position enabling stop",
}


ROBOT_MODES = {
    -1: "no controller",
    0: "disconnected",
    1: "confirm safety",
    2: "booting",
    3: "power off",
    4: "power on",
    5: "idle (brakes engaged)",
    6: "backdrive",
    7: "running",
    8: "updating firmware",
}


ROBOT_MODE_RUNNING = 7


@dataclass
class RtdeInterfaces:
    """ur_rtde interfaces of one controller.

    ``io`` (an ``RTDEIOInterface``), when given, is used once to set the speed
    slider and then disconnected (see :func:`set_speed_slider`).
    """

    control: Any
    receive: Any
    io: Any = None

    def disconnect(self) -> None:
        for iface in (self.control, self.io, self.receive):
            if iface is not None:
                with contextlib.suppress(Exception):
                    iface.disconnect()


def _package(s: socket.socket, want: int, *, stage: str, what: str, check: str) -> bytes:
    """Read RTDE packages from ``s`` until one of type ``want`` (skipping text messages); its payload."""
    while True:
        head = _exactly(s, 3, stage=stage, what=what, check=check)
        size, kind = struct.unpack(">HB", head)
        if size < 3:
            raise ConnectionFailed(f"{what}: a malformed RTDE package during {stage} — {check}")
        body = _exactly(s, size - 3, stage=stage, what=what, check=check)
        if kind == want:
            return body
        if kind != ord("M"):  # text messages may come at any time; anything else is wrong
            raise ConnectionFailed(f"{what}: port {RTDE_PORT} does not speak RTDE protocol 2 — {check}")


def _exactly(s: socket.socket, n: int, *, stage: str, what: str, check: str) -> bytes:
    data = b""
    while len(data) < n:
        chunk = s.recv(n - len(data))
        if not chunk:
            raise ConnectionFailed(f"{what}: the connection closed during {stage} — {check}")
        data += chunk
    return data


def probe_controller(host: str, *, timeout: float, hint: str) -> None:
    """Check within ``timeout`` s that ``host`` speaks RTDE on port 30004 and the dashboard on 29999.

    Goes through every stage of the RTDE handshake that ur_rtde's receive
    interface goes through -- protocol version (package ``V``, version 2),
    controller version (``v``), an output recipe (``O``), start (``S``) and
    a first data package -- and reads the dashboard server's banner, because
    ur_rtde's constructors block without a timeout (holding the GIL) on a
    peer that stops answering at any of these stages.  Raises
    ``ConnectionFailed`` naming the host, the stage and what to check.
    """
    end = time.monotonic() + timeout
    what = f"cannot reach UR controller at {host}:{RTDE_PORT}"
    check = f"check the robot is on, the network cable and {hint}"
    stage = "the TCP connection"

    def left() -> float:
        return max(0.05, end - time.monotonic())

    def ask(s: socket.socket, kind: str, payload: bytes, name: str) -> bytes:
        nonlocal stage
        stage = f"the RTDE handshake ({name})"
        s.settimeout(left())
        s.sendall(struct.pack(">HB", 3 + len(payload), ord(kind)) + payload)
        return _package(s, ord(kind), stage=stage, what=what, check=check)

    try:
        with socket.create_connection((host, RTDE_PORT), timeout=timeout) as s:
            if ask(s, "V", struct.pack(">H", 2), "protocol version")[:1] != b"\x01":
                raise ConnectionFailed(f"{what}: port {RTDE_PORT} does not speak RTDE protocol 2 — {check}")
            ask(s, "v", b"", "controller version")
            recipe = ask(s, "O", struct.pack(">d", 10.0) + b"timestamp", "output setup")
            if recipe[:1] == b"\x00" or b"NOT_FOUND" in recipe:
                raise ConnectionFailed(f"{what}: the controller refused an RTDE output recipe — {check}")
            ask(s, "S", b"", "start")
            stage = "the first RTDE data package"
            s.settimeout(left())
            _package(s, ord("U"), stage=stage, what=what, check=check)
            with contextlib.suppress(OSError):
                s.sendall(struct.pack(">HB", 3, ord("P")))
    except TimeoutError:
        raise ConnectionFailed(f"{what}: no answer within {timeout:g} s (during {stage}) — {check}") from None
    except OSError as exc:
        raise ConnectionFailed(f"{what} ({exc.strerror or exc}) — {check}") from None
    dash = f"UR controller at {host} answers RTDE but not the dashboard server on port {DASHBOARD_PORT}"
    try:
        with socket.create_connection((host, DASHBOARD_PORT), timeout=left()) as s:
            s.settimeout(left())
            if not s.recv(64):
                raise ConnectionFailed(f"{dash} (it closed the connection) — is this a UR controller? check {hint}")
    except TimeoutError:
        raise ConnectionFailed(
            f"{dash}: no banner within {timeout:g} s — is the controller booting? check {hint}"
        ) from None
    except OSError as exc:
        raise ConnectionFailed(f"{dash} ({exc.strerror or exc}) — is this a UR controller? check {hint}") from None


class _Stalled(ConnectionFailed):
    """Raised by the alarm of :func:`bounded_wait` into the code it bounds."""


@dataclass
class Stage:
    """What a :func:`bounded_wait` block is doing now, for its error message."""

    what: str


@contextlib.contextmanager
def bounded_wait(seconds: float, what: str, *, who: str, hint: str) -> Iterator[Stage]:
    """Bound the block to ``seconds`` s, even inside a native call that blocks (and holds the GIL).

    ur_rtde's constructors wait for the controller's answers without a
    timeout, holding the GIL, so no Python thread can watch them.  A
    ``SIGALRM`` interval timer can: the signal interrupts the blocking
    system call (Python installs its handlers without ``SA_RESTART``), ur_rtde
    raises ``RuntimeError`` ("Interrupted system call"), and the handler,
    run as soon as control is back in Python, raises.  The alarm repeats every
    0.25 s until then, in case the native code retries an interrupted call.
    When the time runs out the block raises ``ConnectionFailed`` naming
    ``who`` (the peer) and the stage (the yielded :class:`Stage`, which the block
    updates; ``what`` at first), whatever the bounded code raised then.
    Outside the main thread (where signals cannot be handled) the block is
    not bounded.
    """
    stage = Stage(what)
    if threading.current_thread() is not threading.main_thread() or not hasattr(signal, "setitimer"):
        yield stage
        return
    fired = False

    def message() -> str:
        return f"{who}: no answer within {seconds:g} s while {stage.what} — {hint}"

    def alarm(signum: int, frame: object) -> None:
        nonlocal fired
        fired = True
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        raise _Stalled(message())

    previous = signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, max(seconds, 1e-3), 0.25)
    try:
        yield stage
    except (RuntimeError, OSError):
        if not fired:
            raise
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, previous)
    if fired:  # the bounded code swallowed the alarm's exception, or ur_rtde's came first
        raise _Stalled(message())


_ABANDONED: list[tuple[Any, threading.Event]] = []
"""(object, set when the call returns) of every :func:`call_bounded` call that never returned: the object stays
referenced here for good, so that it is never destroyed while its call is in flight."""

_exit_status: int | None = None


def abandoned(obj: object) -> bool:
    """Whether a :func:`call_bounded` call on ``obj`` ran out of time (it may still be in flight)."""
    return any(o is obj for o, _ in _ABANDONED)


def call_bounded(fn: Callable[..., Any], *args: Any, seconds: float, what: str, who: str, hint: str,
                 owner: object = None) -> Any:  # fmt: skip
    """``fn(*args)``, waiting at most ``seconds`` s for it to return; ``ConnectionFailed`` after that.

    For ur_rtde calls that wait for the controller's reply without a
    timeout (``RTDEControlInterface.setWatchdog``, ``servoStop``, ...: each
    blocks for minutes when the connection goes silent while it waits).
    ``fn`` runs in a daemon worker thread (ur_rtde's bindings release the
    GIL while they wait, so this thread keeps running) and is never
    interrupted: :func:`bounded_wait`'s ``SIGALRM`` inside such a call left
    the ur_rtde object to crash in its destructor.  When the time runs out,
    ``owner`` (default: ``fn``'s ``__self__``, the ur_rtde interface) is
    *abandoned*: kept referenced for good (see :func:`abandoned`; it must not
    be used, disconnected or destroyed while the call may still be in
    flight), and at the interpreter's exit the process leaves with
    ``os._exit`` (see :func:`exit_status`), so no destructor runs under the
    stuck call.  The error is one line: ``"{who}: no answer within
    {seconds} s {what} — {hint}"``.  Exceptions of ``fn`` are raised here.
    A signal handler's exception (Ctrl-C, SIGTERM) while waiting is raised
    once the call has returned or its time has run out, never with the call
    in flight and its object still in use.
    """
    box: dict[str, Any] = {}
    done = threading.Event()  # not Thread.join: an interrupted join marks a running thread as ended

    def work(f: Callable[..., Any], a: tuple[Any, ...]) -> None:
        try:
            box["value"] = f(*a)
        except BaseException as exc:  # noqa: BLE001 - handed to the caller's thread
            box["error"] = exc
        finally:
            del f, a  # its traceback keeps this frame: not the ur_rtde object
            done.set()

    deadline = time.monotonic() + seconds
    interrupted: BaseException | None = None
    threading.Thread(target=work, args=(fn, args), name=f"tamp: {what}", daemon=True).start()
    while not done.is_set():
        left = deadline - time.monotonic()
        if left <= 0:
            break
        try:
            done.wait(left)
        except BaseException as exc:  # a signal handler's exception: wait for the call first
            interrupted = interrupted or exc
    try:
        if not done.is_set():
            _abandon(getattr(fn, "__self__", fn) if owner is None else owner, done)
            if interrupted is not None:
                raise interrupted
            raise ConnectionFailed(f"{who}: no answer within {seconds:g} s {what} — {hint}")
        if interrupted is not None:
            raise interrupted
        if "error" in box:
            raise box.pop("error")
        return box.get("value")
    finally:  # a traceback that outlives the call must not keep the ur_rtde object alive
        del fn, args, owner


def _abandon(obj: object, done: threading.Event) -> None:
    if not _ABANDONED:
        atexit.register(_leave)
    _ABANDONED.append((obj, done))


def exit_status(status: int) -> None:
    """The exit status of the command line now ending (``tamp.build``'s ``main``), for :func:`_leave`.

    Only a command line sets it: a program that uses the backend as a
    library (or a test) keeps its own exit path.
    """
    global _exit_status
    _exit_status = status


def _leave() -> None:
    """At exit, with a ur_rtde call still in flight: flush and leave with ``os._exit(status)``.

    A normal interpreter exit runs the C++ destructors (static ones
    included) and may free what ur_rtde's threads still use for the abandoned
    object (no crash was seen in a few tries, but nothing rules one out).
    Without a status from :func:`exit_status` the exit goes on as usual.
    """
    if all(done.is_set() for _, done in _ABANDONED) or _exit_status is None:
        return
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    os._exit(_exit_status)


def set_speed_slider(io: Any, config: UR10Config) -> None:
    """Set the speed slider to ``config.speed_scaling`` through ``io``, then disconnect ``io``.

    The I/O interface lives only for this call: ur_rtde's ``RTDEIOInterface``
    destructor aborts the whole process (an uncaught C++ exception) when its
    connection was lost before, so it must not outlive a healthy connection.
    The slider keeps its value after the interface disconnects.
    """
    try:
        # Called only with speed_scaling set (None: the slider is left alone).
        if not io.setSpeedSlider(float(config.speed_scaling)):  # type: ignore[arg-type]
            raise ConnectionFailed(f"UR controller at {config.host} refused the speed slider {config.speed_scaling:g}")
    finally:
        with contextlib.suppress(Exception):
            io.disconnect()


def connect_rtde(config: UR10Config) -> RtdeInterfaces:
    """Open ur_rtde's receive, control and (with ``speed_scaling``) I/O interfaces, probing first.

    Raises ``ConnectionFailed`` within about ``connect_timeout`` s when the
    controller is unreachable, and ``TampError`` with an install hint
    without ur_rtde.
    """
    try:
        import rtde_control
        import rtde_io
        import rtde_receive
    except ImportError:
        raise TampError("the ur10 backend needs ur_rtde: pip install ur-rtde") from None
    host = config.host
    probe_controller(host, timeout=config.connect_timeout, hint=config.host_hint)
    made = RtdeInterfaces(None, None, None)
    check = (
        "check the robot is powered on with brakes released, in remote control, and that no other "
        f"program holds it; {config.host_hint}"
    )
    try:
        with bounded_wait(SETUP_TIMEOUT, "opening ur_rtde's receive interface (RTDE handshake and data)",
                      who=f"UR controller at {host}", hint=check) as stage:  # fmt: skip
            made.receive = rtde_receive.RTDEReceiveInterface(host, config.frequency)
            stage.what = "opening ur_rtde's control interface (RTDE handshake, control script upload and start)"
            made.control = rtde_control.RTDEControlInterface(host, config.frequency)
            if config.speed_scaling is not None:
                stage.what = "setting the speed slider through ur_rtde's I/O interface"
                set_speed_slider(rtde_io.RTDEIOInterface(host), config)
    except ConnectionFailed:
        _disconnect_bounded(made)
        raise
    except RuntimeError as exc:
        _disconnect_bounded(made)
        raise ConnectionFailed(
            f"UR controller at {host}: ur_rtde could not connect ({str(exc).strip() or type(exc).__name__}) — {check}"
        ) from None
    return made


def _disconnect_bounded(made: RtdeInterfaces) -> None:
    """Disconnect what was opened, within 1 s (a stalled peer may not answer the pause request either)."""
    with contextlib.suppress(ConnectionFailed), bounded_wait(1.0, "disconnecting", who="", hint=""):
        made.disconnect()


def pose_vector_to_matrix(pose: Sequence[float] | np.ndarray) -> np.ndarray:
    """4x4 transform of a UR pose ``[x, y, z, rx, ry, rz]`` (m, rotation vector in rad)."""
    pose = np.asarray(pose, dtype=float)
    T = np.eye(4)
    T[:3, 3] = pose[:3]
    r = pose[3:6]
    th = float(np.linalg.norm(r))
    if th > 1e-12:
        k = r / th
        K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
        T[:3, :3] = np.eye(3) + math.sin(th) * K + (1.0 - math.cos(th)) * (K @ K)
    return T
