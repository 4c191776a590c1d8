"""Command line: ``python -m robots.ursim [--host 127.0.0.1] [fault options]``.

Runs the emulator in the foreground until Ctrl-C (or ``--duration``).
Times of the fault options are controller time: seconds since the
emulator started (the RTDE ``timestamp``).
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

from robots.ursim.controller import Trigger
from robots.ursim.emulator import DEFAULT_PORTS, DEFAULT_Q0, URControllerEmulator


def _floats(text: str, n: int | None = None) -> list[float]:
    vals = [float(v) for v in text.replace(" ", "").split(",") if v]
    if n is not None and len(vals) != n:
        raise argparse.ArgumentTypeError(f"expected {n} comma-separated numbers, got {text!r}")
    return vals


def _q(text: str) -> list[float]:
    return _floats(text, 6)


def _version(text: str) -> tuple[int, int, int, int]:
    parts = [int(v) for v in text.split(".")]
    parts += [0] * (4 - len(parts))
    return tuple(parts[:4])  # type: ignore[return-value]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m robots.ursim",
        description="UR10 controller emulator (RTDE 30004, script 30001-30003, dashboard 29999) on a loopback "
        "address, for the real ur_rtde client. Not URSim: see robots/ursim/README.md.",
    )
    p.add_argument("--host", default="127.0.0.1", help="loopback address to bind (default 127.0.0.1; any 127.x.y.z)")
    p.add_argument(
        "--rate",
        type=float,
        default=None,
        help="controller cycle in Hz, also the highest RTDE output frequency "
        "(default 125 for a CB3 version, 500 otherwise)",
    )
    p.add_argument("--q0", type=_q, default=list(DEFAULT_Q0), help="initial joint angles, rad, 6 comma-separated")
    p.add_argument(
        "--controller-version",
        type=_version,
        default=(3, 15, 7, 106331),
        help="reported controller/PolyScope version major.minor.bugfix.build (default 3.15.7.106331)",
    )
    p.add_argument("--tcp-offset", type=_q, default=[0.0] * 6, help="TCP in the flange frame, x,y,z,rx,ry,rz (m, rad)")
    p.add_argument(
        "--port-offset",
        type=int,
        default=0,
        help="add this to every port (for non-ur_rtde clients only: ur_rtde uses the fixed ports)",
    )
    p.add_argument(
        "--duration", type=float, default=None, help="exit after this many seconds (default: run until Ctrl-C)"
    )
    p.add_argument("--script-start-delay", type=float, default=0.05, help="seconds from script arrival to running")
    p.add_argument(
        "--unlock-delay",
        type=float,
        default=0.0,
        help="seconds before a protective stop may be unlocked (the real controller: 5)",
    )
    p.add_argument(
        "--stop-deceleration",
        type=float,
        default=15.0,
        help="joint deceleration of protective/emergency/program stops, rad/s^2",
    )
    p.add_argument("--serial-number", default="2018300001", help="dashboard 'get serial number' reply")
    p.add_argument(
        "--no-remote-control",
        action="store_true",
        help="dashboard 'is in remote control' answers false (ur_rtde then refuses on PolyScope >= 5.6)",
    )
    p.add_argument(
        "--control-port",
        type=int,
        default=29900,
        help="port of the JSON-lines control service (robots.ursim.remote); 0: off",
    )
    p.add_argument(
        "--parent-pid",
        type=int,
        default=None,
        metavar="PID",
        help="stop when process PID is gone (robots.ursim.remote.EmulatorProcess passes its own: an emulator "
        "left by a crashed test would hold its address and ports)",
    )
    p.add_argument("-v", "--verbose", action="store_true", help="log every event")
    f = p.add_argument_group("fault injection (times: seconds since start)")
    f.add_argument("--protective-stop-at", type=float, metavar="T", help="protective stop at controller time T")
    f.add_argument("--protective-stop-at-q", type=_q, metavar="Q", help="protective stop when the arm passes Q (rad)")
    f.add_argument("--q-tolerance", type=float, default=0.02, help="tolerance of the *-at-q options (rad)")
    f.add_argument("--estop-at", type=float, metavar="T", help="emergency stop at time T")
    f.add_argument("--estop-at-q", type=_q, metavar="Q", help="emergency stop when the arm passes Q")
    f.add_argument("--drop-at", type=float, metavar="T", help="drop every client connection at time T")
    f.add_argument("--drop-at-q", type=_q, metavar="Q", help="drop every client connection when the arm passes Q")
    f.add_argument(
        "--refuse-for",
        type=float,
        default=None,
        metavar="S",
        help="after a drop, refuse connections for S seconds (inf: for good)",
    )
    f.add_argument("--stop-script-at", type=float, metavar="T", help="stop the running program at time T")
    f.add_argument("--stop-script-at-q", type=_q, metavar="Q", help="stop the running program when the arm passes Q")
    f.add_argument("--data-delay", type=float, default=0.0, metavar="S", help="deliver RTDE data packages S s late")
    f.add_argument("--suspend-data-at", type=float, metavar="T", help="stop sending RTDE data at time T ...")
    f.add_argument(
        "--suspend-data-for", type=float, default=None, metavar="S", help="... for S seconds (default: for good)"
    )
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Run the emulator; returns the process exit status."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(asctime)s ursim %(message)s")
    ports = None
    if args.port_offset:
        ports = {k: v + args.port_offset for k, v in DEFAULT_PORTS.items()}
    try:
        emu = URControllerEmulator(
            args.host,
            q0=args.q0,
            rate=args.rate,
            controller_version=args.controller_version,
            tcp_offset=args.tcp_offset,
            ports=ports,
            script_start_delay=args.script_start_delay,
            protective_stop_unlock_delay=args.unlock_delay,
            stop_deceleration=args.stop_deceleration,
            serial_number=args.serial_number,
            remote_control=not args.no_remote_control,
            control_port=args.control_port or None,
        )
        emu.start()
    except (OSError, ValueError) as e:
        print(f"ursim: cannot start on {args.host}: {e}", file=sys.stderr)
        return 2
    tol = args.q_tolerance
    if args.protective_stop_at is not None or args.protective_stop_at_q is not None:
        emu.inject_protective_stop(at_time=args.protective_stop_at, at_q=args.protective_stop_at_q, tol=tol)
    if args.estop_at is not None or args.estop_at_q is not None:
        emu.emergency_stop(at_time=args.estop_at, at_q=args.estop_at_q, tol=tol)
    if args.drop_at is not None or args.drop_at_q is not None:
        emu.drop_connections(at_time=args.drop_at, at_q=args.drop_at_q, tol=tol, refuse_for=args.refuse_for)
    if args.stop_script_at is not None or args.stop_script_at_q is not None:
        emu.stop_script(at_time=args.stop_script_at, at_q=args.stop_script_at_q, tol=tol)
    if args.data_delay:
        emu.set_data_delay(args.data_delay)
    if args.suspend_data_at is not None:
        emu.core.add_trigger(_suspend_trigger(emu, args.suspend_data_at, args.suspend_data_for))
    control = f", control {args.control_port}" if args.control_port else ""
    print(
        f"ursim: UR10 controller emulator on {args.host} (RTDE {emu.ports['rtde']}, dashboard "
        f"{emu.ports['dashboard']}, scripts {emu.ports['primary']}/{emu.ports['secondary']}/"
        f"{emu.ports['realtime']}{control}), {emu.core.rate:g} Hz, PolyScope {emu.polyscope_version()}; "
        "Ctrl-C to stop",
        flush=True,
    )
    done = threading.Event()
    old: dict[signal.Signals, Any] = {}  # what signal.signal() returned: the handler to put back
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            old[sig] = signal.signal(sig, lambda *_: done.set())
    end = None if args.duration is None else time.monotonic() + args.duration
    parent_alive = None if args.parent_pid is None else _watcher(args.parent_pid)
    try:
        while not done.is_set() and not emu.shutdown_requested.is_set() and not emu.crashed:
            if end is not None and time.monotonic() >= end:
                break
            if parent_alive is not None and not parent_alive():
                print(f"ursim: process {args.parent_pid} is gone; stopping", file=sys.stderr, flush=True)
                break
            done.wait(0.05)
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)
        emu.stop()
    if emu.crashed:
        print("ursim: the emulator loop crashed (traceback above); stopped", file=sys.stderr, flush=True)
        return 3
    print("ursim: stopped", flush=True)
    return 0


def _watcher(pid: int) -> Callable[[], bool]:
    """A check whether process ``pid`` still runs.  Where it is this process's parent, the check is
    that it still is (a child whose parent died is handed to another process, and the dead parent's
    pid may be reused); otherwise that a process ``pid`` exists."""
    if os.getppid() == pid:
        return lambda: os.getppid() == pid

    def exists() -> bool:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        except PermissionError:  # it runs, as another user
            return True
        return True

    return exists


def _suspend_trigger(emu: URControllerEmulator, at: float, duration: float | None) -> Trigger:
    return Trigger("suspend_data", lambda: emu.suspend_data(duration), at_time=at)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
