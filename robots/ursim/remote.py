"""Run the emulator in its own process and drive its fault/query API from here.

Why a process: ur_rtde's Python bindings keep the GIL during the
constructors of ``RTDEReceiveInterface``, ``RTDEControlInterface`` and
``RTDEIOInterface`` (their methods release it).  A constructor waits for the
controller's answers, so an emulator *thread* in the same interpreter
cannot answer and the constructor never returns.  Code that creates ur_rtde
interfaces in-process (the UR10 backend, its tests) must therefore run the
emulator elsewhere: :class:`EmulatorProcess` starts ``python -m robots.ursim``
and talks to its control service (JSON lines over TCP on the same loopback
address, port 29900 by default).

Protocol: one JSON object per line, ``{"op": NAME, "args": {...}}``; the
reply is ``{"ok": true, "result": ...}`` or ``{"ok": false, "error": "..."}``.

One-shot use from a shell (a second terminal)::

    python -m robots.ursim.remote --host 127.0.0.1 inject_protective_stop
    python -m robots.ursim.remote --host 127.0.0.1 state
    python -m robots.ursim.remote --host 127.0.0.1 drop_connections '{"refuse_for": 3}'
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from robots.ursim.control_server import DEFAULT_CONTROL_PORT, jsonable
from robots.ursim.controller import CommandRecord, RobotMode, RuntimeState, SafetyMode, poll_until

if TYPE_CHECKING:  # pragma: no cover
    pass


class ControlClient:
    """A connection to an emulator's control service."""

    def __init__(self, host: str = "127.0.0.1", port: int = DEFAULT_CONTROL_PORT, timeout: float = 5.0):
        self.host, self.port, self.timeout = host, port, timeout
        self._sock: socket.socket | None = None
        self._buf = b""

    def connect(self) -> None:
        self._sock = socket.create_connection((self.host, self.port), timeout=self.timeout)
        self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def call(self, op: str, **args: Any) -> Any:
        """Send one request and return its result (raises RuntimeError on failure)."""
        if self._sock is None:
            self.connect()
        assert self._sock is not None
        self._sock.sendall((json.dumps({"op": op, "args": jsonable(args)}) + "\n").encode())
        while b"\n" not in self._buf:
            chunk = self._sock.recv(1 << 20)
            if not chunk:
                raise ConnectionError("emulator control connection closed")
            self._buf += chunk
        line, _, self._buf = self._buf.partition(b"\n")
        reply = json.loads(line)
        if not reply.get("ok"):
            raise RuntimeError(reply.get("error", "control request failed"))
        return reply.get("result")


def _cli_args(kwargs: dict[str, Any]) -> list[str]:
    """Command-line flags of ``python -m robots.ursim`` for emulator keyword arguments."""
    out: list[str] = []
    simple = {
        "rate": "--rate",
        "script_start_delay": "--script-start-delay",
        "protective_stop_unlock_delay": "--unlock-delay",
        "stop_deceleration": "--stop-deceleration",
    }
    for k, v in kwargs.items():
        if k in simple:
            out += [simple[k], str(v)]
        elif k == "q0":
            out += ["--q0", ",".join(repr(float(x)) for x in v)]
        elif k == "tcp_offset":
            out += ["--tcp-offset", ",".join(repr(float(x)) for x in v)]
        elif k == "controller_version":
            out += ["--controller-version", ".".join(str(int(x)) for x in v)]
        elif k == "remote_control":
            if not v:
                out.append("--no-remote-control")
        elif k == "serial_number":
            out += ["--serial-number", str(v)]
        else:
            raise TypeError(f"EmulatorProcess does not take {k!r}")
    return out


def _last_line(f: Any) -> str:
    """The last non-empty line written to the open file ``f`` (the child's stderr), "" if none."""
    try:
        f.flush()
        f.seek(0)
        lines = [ln.strip() for ln in f.read()[-4000:].decode("utf-8", errors="replace").splitlines() if ln.strip()]
    except (OSError, ValueError):
        return ""
    return lines[-1] if lines else ""


class EmulatorProcess:
    """The emulator in a child process (``python -m robots.ursim``), with the
    same fault and query API as :class:`~robots.ursim.URControllerEmulator`.

    ``with EmulatorProcess("127.0.0.3") as emu: ...`` starts it, waits until
    its services accept connections, and on exit shuts it down and waits for
    the process (its sockets are closed when it exits).  Keyword arguments
    are the emulator's (``q0``, ``rate``, ``controller_version``,
    ``tcp_offset``, ``script_start_delay``, ``protective_stop_unlock_delay``,
    ``stop_deceleration``, ``remote_control``, ``serial_number``).
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        *,
        control_port: int = DEFAULT_CONTROL_PORT,
        startup_timeout: float = 15.0,
        log_path: str | os.PathLike[str] | None = None,
        verbose: bool = False,
        **emulator_kwargs: Any,
    ):
        self.host = host
        self.control_port = control_port
        self.startup_timeout = startup_timeout
        self.log_path = log_path
        self.verbose = verbose
        self.kwargs = emulator_kwargs
        self._cli = _cli_args(emulator_kwargs)  # TypeError now for an unknown keyword
        self.proc: subprocess.Popen[bytes] | None = None
        self._ctl: ControlClient | None = None
        self._log_file: Any = None

    # lifecycle
    def __enter__(self) -> EmulatorProcess:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def start(self) -> EmulatorProcess:
        """Start the child and wait until it serves (raises RuntimeError if it does not)."""
        root = Path(__file__).resolve().parents[2]
        env = dict(os.environ)
        env["PYTHONPATH"] = str(root) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        cmd = [
            sys.executable,
            "-m",
            "robots.ursim",
            "--host",
            self.host,
            "--control-port",
            str(self.control_port),
            "--parent-pid",
            str(os.getpid()),
            *self._cli,
        ]
        if self.verbose:
            cmd.append("--verbose")
        out: Any = subprocess.DEVNULL
        if self.log_path is not None:
            self._log_file = open(self.log_path, "wb")
            out = self._log_file
        # Without a log the child's stderr still goes to a file, so a failed start can say why.
        err: Any = out if self.log_path is not None else tempfile.TemporaryFile()
        try:
            self.proc = subprocess.Popen(cmd, cwd=str(root), env=env, stdin=subprocess.DEVNULL, stdout=out, stderr=err)
            self._wait_serving(cmd, err)
        finally:
            if err is not out:
                err.close()
        return self

    def _why(self, err: Any) -> str:
        """What the child said before it exited: the log's path, or the last line of its stderr."""
        if self.log_path is not None:
            return f"see {self.log_path}"
        return _last_line(err) or "it wrote nothing to stderr"

    def _wait_serving(self, cmd: list[str], err: Any) -> None:
        assert self.proc is not None
        end = time.monotonic() + self.startup_timeout
        last_err: Exception | None = None
        while time.monotonic() < end:
            if self.proc.poll() is not None:
                raise RuntimeError(
                    f"emulator process exited with status {self.proc.returncode} "
                    f"({self._why(err)}); command: {' '.join(cmd)}"
                )
            try:
                ctl = ControlClient(self.host, self.control_port, timeout=5.0)
                ctl.connect()
                if ctl.call("pid") == self.proc.pid:
                    self._ctl = ctl
                    return
                # another emulator owns this address: ours cannot bind and will exit
                ctl.close()
            except (OSError, ValueError) as e:  # ValueError: something else answered, not in JSON
                last_err = e
            time.sleep(0.02)
        self.stop()
        raise RuntimeError(f"emulator on {self.host} did not start within {self.startup_timeout} s: {last_err}")

    def stop(self, timeout: float = 5.0) -> None:
        """Shut the child down (terminate, then kill, if it does not exit)."""
        if self.proc is None:
            return
        try:
            if self._ctl is not None and self.proc.poll() is None:
                self._ctl.call("shutdown")
        except (OSError, RuntimeError):
            pass
        if self._ctl is not None:
            self._ctl.close()
            self._ctl = None
        try:
            self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.terminate()
            try:
                self.proc.wait(2.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.proc = None
        if self._log_file is not None:
            self._log_file.close()
            self._log_file = None

    def log_text(self, limit: int = 20000) -> str:
        """The end of the child's log (``log_path``), for a failing test's output ("" without one)."""
        if self.log_path is None:
            return ""
        try:
            if self._log_file is not None:
                self._log_file.flush()
            data = Path(self.log_path).read_bytes()
        except OSError:
            return ""
        return data[-limit:].decode("utf-8", errors="replace")

    def call(self, op: str, **args: Any) -> Any:
        if self._ctl is None:
            raise RuntimeError("emulator process not started")
        return self._ctl.call(op, **args)

    # queries (same names and types as URControllerEmulator)
    def state(self) -> dict[str, Any]:
        """Everything at once: see :func:`_state`."""
        return cast("dict[str, Any]", self.call("state"))

    @property
    def actual_q(self) -> np.ndarray:
        return np.asarray(self.state()["actual_q"])

    @property
    def actual_qd(self) -> np.ndarray:
        return np.asarray(self.state()["actual_qd"])

    @property
    def tcp_pose(self) -> list[float]:
        return cast("list[float]", self.state()["tcp_pose"])

    @property
    def time(self) -> float:
        return float(self.state()["time"])

    @property
    def safety_mode(self) -> SafetyMode:
        return SafetyMode[self.state()["safety_mode"]]

    @property
    def robot_mode(self) -> RobotMode:
        return RobotMode[self.state()["robot_mode"]]

    @property
    def runtime_state(self) -> RuntimeState:
        return RuntimeState[self.state()["runtime_state"]]

    @property
    def program_running(self) -> bool:
        return bool(self.state()["program_running"])

    @property
    def teach_mode(self) -> bool:
        return bool(self.state()["teach_mode"])

    @property
    def moving(self) -> bool:
        return bool(self.state()["moving"])

    @property
    def digital_outputs(self) -> int:
        return int(self.state()["digital_outputs"])

    @property
    def speed_fraction(self) -> float:
        return float(self.state()["speed_fraction"])

    @property
    def commands(self) -> list[CommandRecord]:
        return [CommandRecord(c["t"], c["cmd"], c["name"], c["args"]) for c in self.call("commands")]

    def command_names(self) -> list[str]:
        return [c["name"] for c in self.call("commands")]

    @property
    def events(self) -> list[tuple[float, str]]:
        return [(float(t), str(m)) for t, m in self.call("events")]

    @property
    def scripts(self) -> list[str]:
        return list(self.call("scripts"))

    @property
    def dashboard_log(self) -> list[str]:
        return list(self.call("dashboard_log"))

    def client_count(self, service: str | None = None) -> int:
        clients = self.state()["clients"]
        return sum(clients.values()) if service is None else int(clients.get(service, 0))

    def wait_until(
        self, predicate: Callable[[EmulatorProcess], bool], timeout: float = 5.0, poll: float = 0.01
    ) -> bool:
        """Poll ``predicate(self)`` until true or ``timeout`` s pass; returns its last value."""
        return poll_until(lambda: predicate(self), timeout, poll)

    # faults (same signatures as URControllerEmulator)
    def inject_protective_stop(
        self,
        at_time: float | None = None,
        at_q: Sequence[float] | None = None,
        *,
        after: float | None = None,
        tol: float = 0.02,
        reason: str = "injected protective stop",
    ) -> None:
        self.call("inject_protective_stop", at_time=at_time, at_q=at_q, after=after, tol=tol, reason=reason)

    def emergency_stop(
        self,
        at_time: float | None = None,
        at_q: Sequence[float] | None = None,
        *,
        after: float | None = None,
        tol: float = 0.02,
    ) -> None:
        self.call("emergency_stop", at_time=at_time, at_q=at_q, after=after, tol=tol)

    def release_emergency_stop(self) -> None:
        self.call("release_emergency_stop")

    def power_on(self) -> None:
        self.call("power_on")

    def stop_script(
        self,
        at_time: float | None = None,
        at_q: Sequence[float] | None = None,
        *,
        after: float | None = None,
        tol: float = 0.02,
    ) -> None:
        self.call("stop_script", at_time=at_time, at_q=at_q, after=after, tol=tol)

    def drop_connections(
        self,
        at_time: float | None = None,
        at_q: Sequence[float] | None = None,
        *,
        after: float | None = None,
        tol: float = 0.02,
        refuse_for: float | None = None,
    ) -> None:
        self.call("drop_connections", at_time=at_time, at_q=at_q, after=after, tol=tol, refuse_for=refuse_for)

    def allow_connections(self) -> None:
        self.call("allow_connections")

    def set_data_delay(self, seconds: float) -> None:
        self.call("set_data_delay", seconds=seconds)

    def suspend_data(self, duration: float | None = None) -> None:
        self.call("suspend_data", duration=duration)

    def resume_data(self) -> None:
        self.call("resume_data")

    def stall(self, service: str, at: str | None = None) -> None:
        """New connections of ``service`` go silent at stage ``at`` (see ``URControllerEmulator.stall``)."""
        self.call("stall", service=service, at=at)

    def unstall(self) -> None:
        self.call("unstall")

    def go_silent(self, on_command: str | None = None) -> None:
        """Every open connection goes silent, now or at the next ``on_command`` (``URControllerEmulator.go_silent``)."""
        self.call("go_silent", on_command=on_command)

    def move_by_hand(self, q: Sequence[float]) -> None:
        self.call("move_by_hand", q=list(q))

    def load_script(self, text: str) -> None:
        self.call("load_script", text=text)

    # contact model (robots.ursim.contact)
    def set_contact_surfaces(self, surfaces: Sequence[dict[str, Any]], surface_offset: float | None = None) -> None:
        """Replace the contact surfaces (base-frame boxes, ``min``/``max`` m) and optionally their z offset (m)."""
        self.call("set_contact_surfaces", surfaces=list(surfaces), surface_offset=surface_offset)

    def set_tool_box(
        self,
        min: Sequence[float] | None = None,
        max: Sequence[float] | None = None,  # noqa: A002
        held_mass: float | None = None,
    ) -> None:
        """Set the tool box (offsets from the TCP, base axes, m) and the held mass (kg)."""
        self.call("set_tool_box", min=min, max=max, held_mass=held_mass)

    def reset_contact_peak(self) -> None:
        self.call("reset_contact_peak")

    def contact_state(self) -> dict[str, Any]:
        """``force``/``peak_force`` (N), ``penetration`` (m), ``reading`` (actual_TCP_force), ... (see the emulator)."""
        return cast("dict[str, Any]", self.call("contact_state"))


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m robots.ursim.remote [--host H] [--port P] OP [JSON-ARGS]``: one control request."""
    p = argparse.ArgumentParser(
        prog="python -m robots.ursim.remote",
        description="Send one request to a running emulator's control service and print the JSON result.",
    )
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=DEFAULT_CONTROL_PORT)
    p.add_argument(
        "op",
        help="state, commands, events, inject_protective_stop, emergency_stop, "
        "release_emergency_stop, power_on, stop_script, drop_connections, allow_connections, "
        "set_data_delay, suspend_data, resume_data, shutdown, ...",
    )
    p.add_argument("args", nargs="?", default="{}", help="keyword arguments as a JSON object")
    a = p.parse_args(argv)
    try:
        c = ControlClient(a.host, a.port)
        result = c.call(a.op, **json.loads(a.args))
        c.close()
    except (OSError, RuntimeError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
