"""The UR controller emulator: RTDE, script and dashboard services on loopback.

One network thread runs everything: it accepts and serves the TCP
connections (non-blocking sockets behind a selector) and ticks the
:class:`~robots.ursim.controller.ControllerCore` at the controller rate,
sending each subscribed RTDE data package at its recipe's frequency.

Ports (the controller's, so that ur_rtde connects unchanged): RTDE 30004,
dashboard 29999, primary 30001, secondary 30002, realtime 30003 (the three
script ports accept URScript; ur_rtde 1.6 uploads its control script to
30003).
"""

from __future__ import annotations

import collections
import logging
import math
import selectors
import socket
import struct
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np

import robots.ursim.rtde_protocol as P
from robots.models import UR10, RobotModel
from robots.ursim.arm import tcp_pose
from robots.ursim.contact import CONTACT_STIFFNESS
from robots.ursim.control_server import handle_control_request
from robots.ursim.controller import (
    COMMAND_NAMES,
    CommandRecord,
    ControllerCore,
    RobotMode,
    RuntimeState,
    SafetyMode,
    Trigger,
    poll_until,
)
from robots.ursim.script import split_programs

log = logging.getLogger("robots.ursim")

#: A ready pose of the UR10 (radians): elbow up, tool pointing down.
DEFAULT_Q0: tuple[float, ...] = (0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0)

DEFAULT_PORTS: dict[str, int] = {
    "dashboard": 29999,
    "primary": 30001,
    "secondary": 30002,
    "realtime": 30003,
    "rtde": 30004,
}

_MAX_OUTBUF = 1 << 20  # bytes queued for a client that does not read


@dataclass(eq=False)
class _Conn:
    sock: socket.socket
    service: str
    peer: str
    outbuf: bytearray = field(default_factory=bytearray)
    inbuf: bytearray = field(default_factory=bytearray)
    closed: bool = False
    stalled: bool = False  # open but silent: what it sends is read and dropped, nothing goes back
    stall_at: str = ""  # RTDE stage (package type or "data") at which it goes silent; "" never


@dataclass(eq=False)
class _RTDEConn(_Conn):
    version: int = 1
    outputs: list[P.Recipe] = field(default_factory=list)
    inputs: dict[int, P.Recipe] = field(default_factory=dict)
    next_input_id: int = 1
    started: bool = False
    owned: set[str] = field(default_factory=set)
    delayed: collections.deque = field(default_factory=collections.deque)  # (release monotonic, bytes)


@dataclass(eq=False)
class _ScriptConn(_Conn):
    text: str = ""
    last_rx: float = 0.0


class URControllerEmulator:
    """An emulated UR10 controller that the real ur_rtde client can drive.

    Use as a context manager (or call :meth:`start` / :meth:`stop`)::

        with URControllerEmulator("127.0.0.2") as emu:
            rtde_c = RTDEControlInterface("127.0.0.2")
            ...

    Parameters
    ----------
    host:
        Loopback address to bind (``127.0.0.1`` by default; any
        ``127.x.y.z`` works on Linux without configuration, so tests that
        run side by side each take their own).
    q0:
        Initial joint angles (rad).
    rate:
        Controller cycle (Hz); also the highest RTDE output frequency.
        Default 125 for a CB3 controller version (major 3), 500 otherwise.
    controller_version:
        (major, minor, bugfix, build) reported by RTDE and the dashboard;
        the default is a CB3 UR10 on PolyScope 3.15.7.
    tcp_offset:
        TCP in the flange frame ``[x, y, z, rx, ry, rz]`` (m, rotation
        vector); ``setTcp`` changes it.
    ports:
        Service name -> port (see :data:`DEFAULT_PORTS`).
    stop_deceleration:
        Joint deceleration of protective / emergency / program stops (rad/s^2).
    script_start_delay:
        Time from a script's arrival to its program running (s), standing in
        for the controller's compile time.
    protective_stop_unlock_delay:
        Minimum time between a protective stop and a successful dashboard
        ``unlock protective stop`` (s); the real controller enforces 5 s.
    remote_control:
        Reply of the dashboard's ``is in remote control`` (PolyScope >= 5.6).
    model:
        Robot model (kinematics and joint limits), :data:`robots.models.UR10`.
    control_port:
        Port of the JSON-lines control service (fault injection and queries
        from another process, see :mod:`robots.ursim.remote`); None: off.
    contact_surfaces, surface_offset, tool_box, held_mass, contact_stiffness:
        The contact model (:mod:`robots.ursim.contact`): axis-aligned boxes in
        the base frame (dicts with ``min``/``max``, m) whose top faces push
        back on the tool; a z shift of all of them (m); the tool box as
        ``{"min": [dx, dy, dz], "max": [...]}`` offsets from the TCP (m);
        the held payload's weight (kg); the spring constant (N/m).  Also
        settable later (:meth:`set_contact_surfaces`, :meth:`set_tool_box`).
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        *,
        q0: Sequence[float] = DEFAULT_Q0,
        rate: float | None = None,
        controller_version: tuple[int, int, int, int] = (3, 15, 7, 106331),
        tcp_offset: Sequence[float] = (0.0,) * 6,
        ports: dict[str, int] | None = None,
        stop_deceleration: float = 15.0,
        script_start_delay: float = 0.05,
        protective_stop_unlock_delay: float = 0.0,
        serial_number: str = "2018300001",
        remote_control: bool = True,
        model: RobotModel = UR10,
        control_port: int | None = None,
        contact_surfaces: Sequence[dict[str, Any]] = (),
        surface_offset: float = 0.0,
        tool_box: dict[str, Sequence[float]] | None = None,
        held_mass: float = 0.0,
        contact_stiffness: float = CONTACT_STIFFNESS,
    ):
        if not host.startswith("127.") and host not in ("localhost", "::1"):
            raise ValueError(f"the emulator only binds loopback addresses, not {host!r}")
        self.host = host
        self.ports = dict(DEFAULT_PORTS)
        if ports:
            self.ports.update(ports)
        self.control_port = control_port
        if rate is None:
            rate = 125.0 if controller_version[0] <= 3 else 500.0
        self.core = ControllerCore(
            q0,
            model=model,
            rate=rate,
            controller_version=controller_version,
            tcp_offset=tcp_offset,
            stop_deceleration=stop_deceleration,
            script_start_delay=script_start_delay,
            protective_stop_unlock_delay=protective_stop_unlock_delay,
            serial_number=serial_number,
            robot_model_name=model.name.upper(),
            remote_control=remote_control,
            contact_stiffness=contact_stiffness,
        )
        self.set_contact_surfaces(contact_surfaces, surface_offset=surface_offset)
        tb = tool_box or {}
        self.set_tool_box(tb.get("min"), tb.get("max"), held_mass=held_mass)
        self.dashboard_log: list[str] = []
        self.rtde_messages: list[str] = []
        self._sel: selectors.BaseSelector | None = None
        self._listeners: dict[str, socket.socket] = {}
        self._conns: list[_Conn] = []
        self._thread: threading.Thread | None = None
        self._stop_flag = False
        self._wake_r: socket.socket | None = None
        self._wake_w: socket.socket | None = None
        self._data_delay = 0.0
        self._data_suspended_until: float | None = None  # monotonic; inf = until resumed
        self._refuse_until: float | None = None
        self._pending_drop: float | None = None
        self._drop_requested = False
        self._input_owner: dict[str, _RTDEConn] = {}
        self._stalls: dict[str, str | None] = {}  # service -> stage where its new connections go silent
        self._silent_on = ""  # the command a pending go_silent waits for
        self._started = threading.Event()
        #: True once the service loop has died of an exception (the CLI then exits with status 3).
        self.crashed = False
        #: Set by the control service's ``shutdown`` request (the CLI exits on it).
        self.shutdown_requested = threading.Event()
        self.tick_overruns = 0

    # ----------------------------------------------------------- lifecycle

    def __enter__(self) -> URControllerEmulator:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def start(self) -> URControllerEmulator:
        """Bind the services and start the controller thread (returns at once)."""
        if self._thread is not None:
            raise RuntimeError("emulator already started")
        self._sel = selectors.DefaultSelector()
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._sel.register(self._wake_r, selectors.EVENT_READ, ("wake", None))
        try:
            self._open_listeners()
        except OSError:
            self._close_all()
            raise
        self._stop_flag = False
        self._thread = threading.Thread(target=self._run, name=f"ursim-{self.host}", daemon=True)
        self._thread.start()
        self._started.wait(5.0)
        self.core.event(f"emulator listening on {self.host} ports {sorted(self.ports.values())}")
        return self

    def stop(self) -> None:
        """Stop the thread and close every socket (listeners and clients)."""
        if self._thread is None:
            return
        self._stop_flag = True
        self._wake()
        self._thread.join(5.0)
        self._thread = None
        self._close_all()

    @property
    def running(self) -> bool:
        """True while the controller thread runs."""
        return self._thread is not None and self._thread.is_alive()

    def _open_listeners(self, *, with_control: bool = True) -> None:
        assert self._sel is not None
        services = dict(self.ports)
        if with_control and self.control_port:
            services["control"] = self.control_port
        for service, port in services.items():
            if service in self._listeners:
                continue
            s = socket.socket(socket.AF_INET6 if ":" in self.host else socket.AF_INET, socket.SOCK_STREAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind((self.host, port))
            s.listen(16)
            s.setblocking(False)
            self._listeners[service] = s
            self._sel.register(s, selectors.EVENT_READ, ("listen", service))

    def _close_listeners(self, *, keep_control: bool = False) -> None:
        for service, s in list(self._listeners.items()):
            if keep_control and service == "control":
                continue
            if self._sel is not None:
                try:
                    self._sel.unregister(s)
                except (KeyError, ValueError):
                    pass
            s.close()
            del self._listeners[service]

    def _close_all(self) -> None:
        for c in list(self._conns):
            self._close(c)
        self._close_listeners()
        for s in (self._wake_r, self._wake_w):
            if s is not None:
                s.close()
        self._wake_r = self._wake_w = None
        if self._sel is not None:
            self._sel.close()
            self._sel = None

    def _wake(self) -> None:
        if self._wake_w is not None:
            try:
                self._wake_w.send(b"x")
            except OSError:
                pass

    # -------------------------------------------------------------- queries

    @property
    def actual_q(self) -> np.ndarray:
        """Joint angles now (rad)."""
        with self.core.lock:
            return cast("np.ndarray", self.core.arm.q.copy())

    @property
    def actual_qd(self) -> np.ndarray:
        """Joint velocities now (rad/s)."""
        with self.core.lock:
            return cast("np.ndarray", self.core.arm.qd.copy())

    @property
    def tcp_pose(self) -> list[float]:
        """TCP pose now, ``[x, y, z, rx, ry, rz]`` (m, rotation vector), base frame."""
        with self.core.lock:
            return tcp_pose(self.core.arm.q, self.core.tcp_offset, self.core.model)

    @property
    def time(self) -> float:
        """Controller time (s since start), the RTDE ``timestamp``."""
        return self.core.time

    @property
    def safety_mode(self) -> SafetyMode:
        return self.core.safety_mode

    @property
    def robot_mode(self) -> RobotMode:
        return self.core.robot_mode

    @property
    def runtime_state(self) -> RuntimeState:
        return self.core.runtime_state

    @property
    def program_running(self) -> bool:
        """True while a program plays (``runtime_state == PLAYING``)."""
        return self.core.runtime_state == RuntimeState.PLAYING

    @property
    def program_name(self) -> str:
        return self.core.program_name

    @property
    def teach_mode(self) -> bool:
        return self.core.teach_mode

    @property
    def moving(self) -> bool:
        return self.core.arm.moving

    @property
    def commands(self) -> list[CommandRecord]:
        """Every control-script command taken from the registers, in order."""
        with self.core.lock:
            return list(self.core.commands)

    def command_names(self) -> list[str]:
        """Names of :attr:`commands` (``"MOVEJ"``, ``"MOVE_PATH"``...)."""
        return [c.name for c in self.commands]

    @property
    def events(self) -> list[tuple[float, str]]:
        """(controller time, message) of what happened: programs, faults, errors."""
        with self.core.lock:
            return list(self.core.events)

    @property
    def scripts(self) -> list[str]:
        """Every program text received on the script ports."""
        with self.core.lock:
            return list(self.core.scripts)

    @property
    def digital_outputs(self) -> int:
        """``actual_digital_output_bits``: standard 0-7, configurable 8-15, tool 16-17."""
        return self.core.digital_out

    @property
    def speed_fraction(self) -> float:
        """Speed slider (0..1)."""
        return self.core.speed_fraction

    @property
    def tcp_offset(self) -> list[float]:
        return list(self.core.tcp_offset)

    @property
    def payload(self) -> tuple[float, list[float]]:
        """(mass kg, centre of gravity m)."""
        return self.core.payload_mass, list(self.core.payload_cog)

    # -------------------------------------------------------------- contact

    def set_contact_surfaces(self, surfaces: Sequence[dict[str, Any]], surface_offset: float | None = None) -> None:
        """Replace the contact surfaces (base-frame boxes, ``min``/``max`` m) and optionally their z offset (m)."""
        with self.core.lock:
            self.core.contact.set_surfaces(surfaces, surface_offset)
            self.core.contact.update(self.core._tcp_prev[:3])

    def set_tool_box(
        self,
        min: Sequence[float] | None = None,
        max: Sequence[float] | None = None,  # noqa: A002
        held_mass: float | None = None,
    ) -> None:
        """Set the tool box (offsets from the TCP along the base axes, m; None: the TCP point) and held mass (kg)."""
        with self.core.lock:
            self.core.contact.set_tool(min, max, held_mass)
            self.core.contact.update(self.core._tcp_prev[:3])

    def reset_contact_peak(self) -> None:
        """Forget the peak contact force (it restarts from the present force)."""
        with self.core.lock:
            self.core.contact.reset_peak()

    def contact_state(self) -> dict[str, Any]:
        """The contact model now: ``force`` and ``peak_force`` (N), ``penetration`` (m), ``reading``
        (``actual_TCP_force``), ``bias``, the surfaces, offset, tool box, held mass and stiffness."""
        with self.core.lock:
            return self.core.contact.state()

    def client_count(self, service: str | None = None) -> int:
        """Open client connections (of one service: 'rtde', 'dashboard', 'realtime', ...).

        Connections to the control service are not counted.
        """
        with self.core.lock:
            return sum(1 for c in self._conns if c.service != "control" and (service is None or c.service == service))

    def wait_until(
        self, predicate: Callable[[URControllerEmulator], bool], timeout: float = 5.0, poll: float = 0.005
    ) -> bool:
        """Poll ``predicate(self)`` until true or ``timeout`` seconds pass; returns its last value."""
        return poll_until(lambda: predicate(self), timeout, poll)

    # ---------------------------------------------------------------- faults

    def _arm(
        self,
        kind: str,
        action: Callable[[], None],
        at_time: float | None,
        after: float | None,
        at_q: Sequence[float] | None,
        tol: float,
    ) -> None:
        with self.core.lock:
            if after is not None:
                t = self.core.time + float(after)
                at_time = t if at_time is None else max(at_time, t)
            if at_time is None and at_q is None:
                action()
                self.core.event(f"fault injected: {kind}")
                return
            q = None if at_q is None else np.asarray(at_q, dtype=float)
            self.core.add_trigger(Trigger(kind, action, at_time, q, tol))

    def inject_protective_stop(
        self,
        at_time: float | None = None,
        at_q: Sequence[float] | None = None,
        *,
        after: float | None = None,
        tol: float = 0.02,
        reason: str = "injected protective stop",
    ) -> None:
        """Protective stop now, at controller time ``at_time`` (s), ``after`` seconds
        from now, and/or when the arm passes within ``tol`` (rad) of ``at_q``.

        The arm stops at ``stop_deceleration``, the program pauses,
        ``safety_status_bits`` gets *protective stopped*; release it with the
        dashboard's ``unlock protective stop``.
        """
        self._arm("protective_stop", lambda: self.core.protective_stop(reason), at_time, after, at_q, tol)

    def emergency_stop(
        self,
        at_time: float | None = None,
        at_q: Sequence[float] | None = None,
        *,
        after: float | None = None,
        tol: float = 0.02,
    ) -> None:
        """Robot emergency stop (now or when due, as :meth:`inject_protective_stop`).

        The arm stops, the program stops, the arm powers off; see
        :meth:`release_emergency_stop`.
        """
        self._arm("emergency_stop", self.core.emergency_stop, at_time, after, at_q, tol)

    def release_emergency_stop(self) -> None:
        """Release the e-stop button; then ``power on`` + ``brake release`` (dashboard or :meth:`power_on`)."""
        self.core.release_emergency_stop()

    def power_on(self) -> None:
        """Power on and release the brakes (robot mode RUNNING)."""
        self.core.power_on()
        self.core.brake_release()

    def stop_script(
        self,
        at_time: float | None = None,
        at_q: Sequence[float] | None = None,
        *,
        after: float | None = None,
        tol: float = 0.02,
    ) -> None:
        """Stop the running program (as the pendant's stop button; the arm decelerates)."""
        self._arm(
            "stop_script", lambda: self.core.stop_program("stopped by fault injection"), at_time, after, at_q, tol
        )

    def drop_connections(
        self,
        at_time: float | None = None,
        at_q: Sequence[float] | None = None,
        *,
        after: float | None = None,
        tol: float = 0.02,
        refuse_for: float | None = None,
    ) -> None:
        """Close every client connection (RTDE, script, dashboard) now or when due.

        ``refuse_for``: also refuse new connections for that many seconds
        (``math.inf``: until :meth:`allow_connections`); ``None`` accepts
        reconnects at once.  The running program and the arm go on, as on a
        real controller when the network goes away.
        """
        self._arm("drop_connections", lambda: self._drop_now(refuse_for), at_time, after, at_q, tol)

    def allow_connections(self) -> None:
        """Listen again after a :meth:`drop_connections` with ``refuse_for``."""
        with self.core.lock:
            self._refuse_until = time.monotonic()
        self._wake()

    def set_data_delay(self, seconds: float) -> None:
        """Deliver every RTDE data package ``seconds`` late (0 = on time)."""
        with self.core.lock:
            self._data_delay = max(0.0, float(seconds))

    def suspend_data(self, duration: float | None = None) -> None:
        """Send no RTDE data packages for ``duration`` seconds (None: until :meth:`resume_data`).

        ur_rtde gives up on a connection after 2.5 s without data.
        """
        with self.core.lock:
            self._data_suspended_until = math.inf if duration is None else time.monotonic() + float(duration)
            self.core.event(f"fault injected: RTDE data suspended for {duration} s")

    def resume_data(self) -> None:
        """Send RTDE data packages again."""
        with self.core.lock:
            self._data_suspended_until = None

    def stall(self, service: str, at: str | None = None) -> None:
        """Make the new connections of ``service`` go silent at stage ``at`` (a peer that stalls).

        The connection stays open; from that stage on, what the client sends
        is read and dropped and nothing is sent back.  ``service``:
        ``rtde`` (``at``: the package type where it stalls -- ``V`` protocol
        version, ``v`` controller version, ``O`` output setup, ``I`` input
        setup, ``S`` start -- or ``data``: ``S`` is answered and then no data
        package is sent; None: from the first package), ``dashboard`` (no
        banner, no replies), or a script port (``primary``, ``secondary``,
        ``realtime``: the script is received and never runs).  Connections
        made before the call are not affected; :meth:`unstall` ends it.
        """
        stages = {"rtde": (None, "V", "v", "O", "I", "S", "data")}
        if service not in self.ports:
            raise ValueError(f"unknown service {service!r}; known: {', '.join(self.ports)}")
        if at not in stages.get(service, (None,)):
            raise ValueError(f"unknown stage {at!r} for {service}; known: {stages.get(service, (None,))}")
        with self.core.lock:
            self._stalls[service] = at
            self.core.event(f"fault injected: {service} connections stall at {at or 'accept'}")

    def unstall(self) -> None:
        """New connections answer again (those already stalled stay silent); cancels a pending :meth:`go_silent`."""
        with self.core.lock:
            self._stalls.clear()
            self.core.command_hooks.pop(self._silent_on, None)

    def go_silent(self, on_command: str | None = None) -> None:
        """Every open client connection goes silent, now or when the control script takes ``on_command``.

        A network that goes away without closing anything (a pulled cable):
        the RTDE, script-port and dashboard connections stay open, what
        their clients send is read and dropped, nothing more is sent back
        (not even what was queued), and new connections stall at accept.
        ``on_command`` (a name from :meth:`command_names`, e.g.
        ``"SET_WATCHDOG"``) waits for the next such command: the script takes
        it (it is recorded and takes effect) but its answer never arrives.
        The program and the arm go on (and the controller's RTDE watchdog,
        if armed, stops the program when the inputs stop).  :meth:`unstall`
        lets new connections answer again; those silenced stay silent.
        """
        if on_command is not None and on_command not in COMMAND_NAMES.values():
            raise ValueError(f"unknown control script command {on_command!r}")
        with self.core.lock:
            if on_command is None:
                self._silence_all()
                return
            self.core.command_hooks.pop(self._silent_on, None)
            self._silent_on = on_command
            self.core.command_hooks[on_command] = self._silence_all
            self.core.event(f"fault injected: connections go silent at the next {on_command}")

    def _silence_all(self) -> None:
        # under the core lock (a caller's thread or the loop's, inside the command)
        for c in self._conns:
            if c.service != "control":
                c.stalled = True
                c.outbuf.clear()
        for service in self.ports:
            if service != "control":
                self._stalls[service] = None
        self.core.event(f"fault injected: {sum(c.service != 'control' for c in self._conns)} connection(s) silent")

    def move_by_hand(self, q: Sequence[float]) -> None:
        """Move the arm by hand (teach / freedrive mode only)."""
        with self.core.lock:
            if not self.core.teach_mode:
                raise RuntimeError("the arm can only be moved by hand in teach mode")
            self.core.arm.move_by_hand(q)

    def load_script(self, text: str) -> None:
        """Run a URScript program as if it came from a script port."""
        self.core.load_program(text, source="API")

    # ----------------------------------------------------------- the loop

    def _drop_now(self, refuse_for: float | None) -> None:
        # runs on the loop thread (trigger) or a caller's thread; the loop does the closing
        with self.core.lock:
            self._pending_drop = refuse_for
            self._drop_requested = True
        self._wake()

    def _run(self) -> None:
        assert self._sel is not None
        core = self.core
        dt = core.dt
        next_tick = time.monotonic()
        self._started.set()
        try:
            while not self._stop_flag:
                timeout = max(0.0, next_tick - time.monotonic())
                events = self._sel.select(timeout)
                with core.lock:
                    if self._drop_requested:
                        # A dropped connection delivers nothing more: drop before reading
                        # what arrived since (under load that can be a whole command later).
                        self._drop_requested = False
                        self._do_drop(self._pending_drop)
                        events = [
                            (k, m)
                            for k, m in events
                            if k.data[0] == "wake" or (k.data[0] != "listen" and not k.data[1].closed)
                        ]
                    for key, mask in events:
                        kind, service = key.data
                        if kind == "wake":
                            try:
                                key.fileobj.recv(4096)  # type: ignore[union-attr]
                            except OSError:
                                pass
                        elif kind == "listen":
                            self._accept(key.fileobj, service)  # type: ignore[arg-type]
                        else:
                            conn: _Conn = service
                            if mask & selectors.EVENT_READ:
                                self._read(conn)
                            if mask & selectors.EVENT_WRITE and not conn.closed:
                                self._flush(conn)
                    if self._drop_requested:
                        self._drop_requested = False
                        self._do_drop(self._pending_drop)
                    now = time.monotonic()
                    if self._refuse_until is not None and now >= self._refuse_until:
                        self._refuse_until = None
                        try:
                            self._open_listeners()
                            core.event("accepting connections again")
                        except OSError as e:
                            core.event(f"could not listen again: {e}")
                    if now >= next_tick:
                        n = int((now - next_tick) / dt) + 1
                        if n > 5:  # far behind (debugger, suspended process): skip ahead
                            self.tick_overruns += 1
                            next_tick = now
                            n = 1
                        for _ in range(n):
                            core.tick()
                            self._publish()
                        next_tick += n * dt
                    self._release_delayed(time.monotonic())
                    self._flush_idle_scripts(now)
        except Exception:  # pragma: no cover - a bug; keep the traceback visible
            log.exception("emulator loop crashed")
            self.crashed = True
            raise

    def _accept(self, lsock: socket.socket, service: str) -> None:
        assert self._sel is not None
        try:
            sock, addr = lsock.accept()
        except (BlockingIOError, InterruptedError):
            return
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        peer = f"{addr[0]}:{addr[1]}"
        conn: _Conn
        if service == "rtde":
            conn = _RTDEConn(sock, service, peer)
        elif service in ("dashboard", "control"):
            conn = _Conn(sock, service, peer)
        else:
            conn = _ScriptConn(sock, service, peer, last_rx=time.monotonic())
        if service in self._stalls:
            at = self._stalls[service]
            conn.stalled, conn.stall_at = at is None, at or ""
        self._conns.append(conn)
        self._sel.register(sock, selectors.EVENT_READ, ("conn", conn))
        log.debug("%s client %s connected", service, peer)
        if conn.stalled:
            self.core.event(f"{service} client {peer} stalled at accept")
        elif service == "dashboard":
            self._send(conn, b"Connected: Universal Robots Dashboard Server\n")

    def _close(self, conn: _Conn) -> None:
        if conn.closed:
            return
        conn.closed = True
        if self._sel is not None:
            try:
                self._sel.unregister(conn.sock)
            except (KeyError, ValueError):
                pass
        try:
            conn.sock.close()
        except OSError:
            pass
        log.debug("%s client %s closed", conn.service, conn.peer)
        if conn in self._conns:
            self._conns.remove(conn)
        if isinstance(conn, _RTDEConn):
            for name in conn.owned:
                if self._input_owner.get(name) is conn:
                    del self._input_owner[name]
        if isinstance(conn, _ScriptConn) and conn.text.strip():
            text, conn.text = conn.text, ""
            self.core.load_program(text, source=f"port {self.ports[conn.service]}")

    def _do_drop(self, refuse_for: float | None) -> None:
        n = 0
        for c in list(self._conns):
            if c.service == "control":
                continue
            if isinstance(c, _ScriptConn):
                c.text = ""  # a half-received script dies with its connection
            self._close(c)
            n += 1
        self.core.event(
            f"dropped {n} client connection(s)" + (f", refusing new ones for {refuse_for} s" if refuse_for else "")
        )
        if refuse_for:
            self._close_listeners(keep_control=True)
            self._refuse_until = time.monotonic() + refuse_for

    def _read(self, conn: _Conn) -> None:
        try:
            data = conn.sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b""
        if not data:
            self._close(conn)
            return
        if conn.stalled:
            return  # silent: read and dropped
        if isinstance(conn, _RTDEConn):
            conn.inbuf += data
            try:
                packages = P.split_packages(conn.inbuf)
            except ValueError as e:
                self.core.event(f"RTDE client {conn.peer}: {e}; closing")
                self._close(conn)
                return
            for ptype, payload in packages:
                if conn.stall_at == chr(ptype):
                    conn.stalled = True
                    self.core.event(f"RTDE client {conn.peer} stalled at package {chr(ptype)!r}")
                    return
                self._handle_rtde(conn, ptype, payload)
                if conn.closed:
                    return
                if conn.stall_at == "data" and conn.started:
                    conn.stalled = True
                    self.core.event(f"RTDE client {conn.peer} stalled after start: no data")
                    return
        elif isinstance(conn, _ScriptConn):
            conn.last_rx = time.monotonic()
            conn.text += data.decode("utf-8", errors="replace")
            programs, conn.text = split_programs(conn.text)
            for prog in programs:
                self.core.load_program(prog, source=f"port {self.ports[conn.service]}")
        else:
            conn.inbuf += data
            while b"\n" in conn.inbuf:
                line, _, rest = bytes(conn.inbuf).partition(b"\n")
                conn.inbuf = bytearray(rest)
                if conn.service == "control":
                    reply, close = handle_control_request(self, line.decode("utf-8", errors="replace")), False
                    self._send(conn, (reply + "\n").encode())
                    continue
                reply, close = self._dashboard_reply(line.decode("utf-8", errors="replace").strip())
                self._send(conn, (reply + "\n").encode())
                if close:
                    self._flush(conn)
                    self._close(conn)
                    return

    def _flush_idle_scripts(self, now: float) -> None:
        for c in self._conns:
            if isinstance(c, _ScriptConn) and c.text.strip() and now - c.last_rx > 0.1:
                text, c.text = c.text, ""
                self.core.load_program(text, source=f"port {self.ports[c.service]}")

    def _send(self, conn: _Conn, data: bytes) -> None:
        if conn.closed or conn.stalled:
            return
        if len(conn.outbuf) > _MAX_OUTBUF:
            return  # the client does not read; drop rather than grow without bound
        conn.outbuf += data
        self._flush(conn)

    def _flush(self, conn: _Conn) -> None:
        if conn.closed:
            return
        if conn.outbuf:
            try:
                n = conn.sock.send(conn.outbuf)
                del conn.outbuf[:n]
            except (BlockingIOError, InterruptedError):
                pass
            except OSError:
                self._close(conn)
                return
        if self._sel is not None:
            want = selectors.EVENT_READ | (selectors.EVENT_WRITE if conn.outbuf else 0)
            try:
                if self._sel.get_key(conn.sock).events != want:
                    self._sel.modify(conn.sock, want, ("conn", conn))
            except (KeyError, ValueError):
                pass

    # ---------------------------------------------------------------- RTDE

    def _reply(self, conn: _RTDEConn, ptype: int, payload: bytes) -> None:
        self._send(conn, P.pack_package(ptype, payload))

    def _handle_rtde(self, conn: _RTDEConn, ptype: int, payload: bytes) -> None:
        core = self.core
        if ptype == P.REQUEST_PROTOCOL_VERSION:
            version = struct.unpack(">H", payload[:2])[0] if len(payload) >= 2 else 0
            ok = version in P.SUPPORTED_PROTOCOL_VERSIONS
            if ok:
                conn.version = version
            self._reply(conn, ptype, bytes([1 if ok else 0]))
        elif ptype == P.GET_URCONTROL_VERSION:
            self._reply(conn, ptype, struct.pack(">IIII", *core.controller_version))
        elif ptype == P.CONTROL_PACKAGE_SETUP_OUTPUTS:
            if conn.version >= 2:
                freq = struct.unpack(">d", payload[:8])[0] if len(payload) >= 8 else 0.0
                names = P.parse_names(payload[8:])
            else:
                freq, names = core.rate, P.parse_names(payload)
            types = [P.OUTPUT_TYPES.get(n, "NOT_FOUND") for n in names]
            valid = bool(names) and all(t != "NOT_FOUND" for t in types) and freq > 0
            rid = 0
            if valid:
                if freq > core.rate:
                    core.event(f"RTDE output frequency {freq:g} Hz above the controller rate; using {core.rate:g} Hz")
                    freq = core.rate
                rid = len(conn.outputs) + 1
                conn.outputs.append(P.Recipe(rid, names, types, frequency=freq, next_send=core.time))
            else:
                core.event(
                    f"RTDE output setup rejected: {[n for n, t in zip(names, types, strict=False) if t == 'NOT_FOUND']}"
                    f" frequency {freq:g}"
                )
            body = ",".join(types).encode()
            self._reply(conn, ptype, (bytes([rid]) + body) if conn.version >= 2 else body)
        elif ptype == P.CONTROL_PACKAGE_SETUP_INPUTS:
            names = P.parse_names(payload)
            types = []
            for n in names:
                t = P.INPUT_TYPES.get(n, "NOT_FOUND")
                owner = self._input_owner.get(n)
                if t != "NOT_FOUND" and owner is not None and owner is not conn and not owner.closed:
                    t = "IN_USE"
                types.append(t)
            valid = bool(names) and all(t in P.TYPE_CODES for t in types)
            rid = 0
            if valid:
                rid = conn.next_input_id
                conn.next_input_id += 1
                conn.inputs[rid] = P.Recipe(rid, names, types)
                for n in names:
                    self._input_owner[n] = conn
                    conn.owned.add(n)
            else:
                core.event(f"RTDE input setup rejected: {list(zip(names, types, strict=False))}")
            self._reply(conn, ptype, bytes([rid]) + ",".join(types).encode())
        elif ptype == P.CONTROL_PACKAGE_START:
            conn.started = True
            for r in conn.outputs:
                r.next_send = -1.0  # first package at the next tick, the schedule from there
            self._reply(conn, ptype, b"\x01")
        elif ptype == P.CONTROL_PACKAGE_PAUSE:
            conn.started = False
            self._reply(conn, ptype, b"\x01")
        elif ptype == P.DATA_PACKAGE:
            if conn.version >= 2:
                if not payload:
                    return
                rid, data = payload[0], payload[1:]
            else:
                rid, data = 1, payload
            recipe = conn.inputs.get(rid)
            if recipe is None:
                core.event(f"RTDE data package for unknown input recipe {rid} from {conn.peer}")
                return
            values, complete = recipe.unpack(data)
            core.write_inputs(values)
        elif ptype == P.TEXT_MESSAGE:
            msg = payload[1 : 1 + payload[0]].decode(errors="replace") if payload else ""
            self.rtde_messages.append(msg)
            core.event(f"RTDE text message from client: {msg}")
        else:
            core.event(f"RTDE package type {ptype} ignored")

    def _publish(self) -> None:
        """Queue the data packages due this tick."""
        core = self.core
        now = time.monotonic()
        if self._data_suspended_until is not None:
            if now < self._data_suspended_until:
                return
            self._data_suspended_until = None
            core.event("RTDE data resumed")
        base: dict[str, Any] | None = None
        for c in self._conns:
            if not isinstance(c, _RTDEConn) or not c.started or c.closed:
                continue
            for r in c.outputs:
                if r.next_send < 0:
                    r.next_send = core.time
                if core.time + 1e-9 < r.next_send:
                    continue
                period = 1.0 / r.frequency
                r.next_send += period
                if r.next_send < core.time - period:
                    r.next_send = core.time + period
                if base is None:
                    base = core.outputs()
                values = [core.value_of(n, base) for n in r.names]
                body = (bytes([r.recipe_id]) if c.version >= 2 else b"") + r.pack(values)
                pkg = P.pack_package(P.DATA_PACKAGE, body)
                if self._data_delay > 0 or c.delayed:
                    # FIFO: when the delay shrinks, packages still held go first
                    release = now + self._data_delay
                    if c.delayed:
                        release = max(release, c.delayed[-1][0])
                    c.delayed.append((release, pkg))
                else:
                    self._send(c, pkg)

    def _release_delayed(self, now: float) -> None:
        for c in self._conns:
            if isinstance(c, _RTDEConn):
                while c.delayed and c.delayed[0][0] <= now:
                    self._send(c, c.delayed.popleft()[1])

    # ------------------------------------------------------------ dashboard

    def polyscope_version(self) -> str:
        """``major.minor.bugfix.build`` of the emulated PolyScope."""
        return ".".join(str(v) for v in self.core.controller_version)

    def _dashboard_reply(self, cmd: str) -> tuple[str, bool]:
        core = self.core
        self.dashboard_log.append(cmd)
        lc = cmd.lower()
        rs = core.runtime_state
        state_name = {
            RuntimeState.PLAYING: "PLAYING",
            RuntimeState.PAUSED: "PAUSED",
            RuntimeState.PAUSING: "PAUSED",
            RuntimeState.RESUMING: "PLAYING",
        }.get(rs, "STOPPED")
        with core.lock:
            if lc == "polyscopeversion":
                return f"URSoftware {self.polyscope_version()} (Nov 11 2021)", False
            if lc == "version":
                return self.polyscope_version(), False
            if lc == "robotmode":
                return f"Robotmode: {core.robot_mode.name}", False
            if lc == "safetymode":
                return f"Safetymode: {core.safety_mode.name}", False
            if lc == "safetystatus":
                return f"Safetystatus: {core.safety_mode.name}", False
            if lc == "programstate":
                return f"{state_name} {core.program_name if core.program is not None else '<unnamed>'}", False
            if lc == "running":
                return f"Program running: {'true' if rs == RuntimeState.PLAYING else 'false'}", False
            if lc == "play":
                return ("Starting program" if core.play_program() else "Failed to execute: play"), False
            if lc == "stop":
                core.stop_program("dashboard stop")
                return "Stopped", False
            if lc == "pause":
                if rs != RuntimeState.PLAYING:
                    return "Failed to execute: pause", False
                core.pause_program("dashboard pause")
                return "Pausing program", False
            if lc == "unlock protective stop":
                return core.unlock_protective_stop()[1], False
            if lc == "close safety popup":
                return "closing safety popup", False
            if lc == "close popup":
                return "closing popup", False
            if lc.startswith("popup"):
                return "showing popup", False
            if lc == "power on":
                core.power_on()
                return "Powering on", False
            if lc == "power off":
                core.power_off()
                return "Powering off", False
            if lc == "brake release":
                core.brake_release()
                return "Brake releasing", False
            if lc == "restart safety":
                if core.safety_mode in (SafetyMode.PROTECTIVE_STOP, SafetyMode.VIOLATION, SafetyMode.FAULT):
                    core.safety_mode = SafetyMode.NORMAL
                    core.protective_stop_time = None
                    core.stop_program("restart safety")
                    core.robot_mode = RobotMode.POWER_OFF
                    core.event("safety restarted: arm powered off")
                return "Restarting safety", False
            if lc == "is in remote control":
                return ("true" if core.remote_control else "false"), False
            if lc == "get serial number":
                return core.serial_number, False
            if lc == "get robot model":
                return core.robot_model_name, False
            if lc == "get loaded program":
                return ("No program loaded" if core.program is None else f"Loaded program: {core.program_name}"), False
            if lc.startswith("load "):
                return f"File not found: {cmd[5:].strip()}", False
            if lc.startswith("addtolog"):
                core.event(f"dashboard log: {cmd[8:].strip()}")
                return "Added log message", False
            if lc == "isprogramsaved":
                return f"true {core.program_name}", False
            if lc == "get operational mode":
                return "NONE", False
            if lc.startswith("set operational mode"):
                return f"Operational mode '{cmd[20:].strip()}' is set", False
            if lc == "clear operational mode":
                return "No longer controlling the operational mode. Current operational mode: 'automatic'.", False
            if lc.startswith("setuserrole"):
                return f"Setting user role: {cmd[11:].strip()}", False
            if lc == "getuserrole":
                return "PROGRAMMER", False
            if lc == "quit":
                return "Disconnected", True
            if lc == "shutdown":
                return "Shutting down", True
            return f"could not understand: '{cmd}'", False
