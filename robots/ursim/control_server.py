"""The emulator's control service, server side: one JSON request a line, one JSON reply a line.

The emulator's loop thread calls :func:`handle_control_request` for every
line that arrives on the control port; the clients
(:class:`robots.ursim.remote.ControlClient`, ``python -m robots.ursim.remote``)
live in :mod:`robots.ursim.remote`.
"""

from __future__ import annotations

import json
import math
import os
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # pragma: no cover - the emulator calls in; a type only
    from robots.ursim.emulator import URControllerEmulator

DEFAULT_CONTROL_PORT = 29900

# ops that call an emulator method with keyword arguments
_METHOD_OPS = {
    "inject_protective_stop",
    "emergency_stop",
    "release_emergency_stop",
    "power_on",
    "stop_script",
    "drop_connections",
    "allow_connections",
    "set_data_delay",
    "suspend_data",
    "resume_data",
    "stall",
    "unstall",
    "go_silent",
    "move_by_hand",
    "load_script",
    "set_contact_surfaces",
    "set_tool_box",
    "reset_contact_peak",
    "contact_state",
}


def jsonable(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return [float(x) for x in v]
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    if isinstance(v, float) and math.isinf(v):
        return "inf"
    if isinstance(v, (list, tuple)):
        return [jsonable(x) for x in v]
    if isinstance(v, dict):
        return {str(k): jsonable(x) for k, x in v.items()}
    return v


def _state(emu: URControllerEmulator) -> dict[str, Any]:
    core = emu.core
    with core.lock:
        return {
            "time": core.time,
            "actual_q": [float(x) for x in core.arm.q],
            "actual_qd": [float(x) for x in core.arm.qd],
            "tcp_pose": emu.tcp_pose,
            "safety_mode": core.safety_mode.name,
            "robot_mode": core.robot_mode.name,
            "runtime_state": core.runtime_state.name,
            "program_running": emu.program_running,
            "program_name": core.program_name,
            "teach_mode": core.teach_mode,
            "moving": core.arm.moving,
            "digital_outputs": core.digital_out,
            "speed_fraction": core.speed_fraction,
            "tcp_offset": list(core.tcp_offset),
            "payload": [core.payload_mass, list(core.payload_cog)],
            "clients": {s: emu.client_count(s) for s in ("rtde", "dashboard", "primary", "secondary", "realtime")},
            "command_count": len(core.commands),
        }


def handle_control_request(emu: URControllerEmulator, line: str) -> str:
    """Execute one control request (runs on the emulator's loop thread)."""
    try:
        req = json.loads(line)
        op = req.get("op")
        args = req.get("args") or {}
        for k, v in list(args.items()):
            if v == "inf":
                args[k] = math.inf
        if op in _METHOD_OPS:
            result = getattr(emu, op)(**args)
        elif op == "state":
            result = _state(emu)
        elif op == "commands":
            since = int(args.get("since", 0))
            result = [{"t": c.t, "cmd": c.cmd, "name": c.name, "args": c.args} for c in emu.commands[since:]]
        elif op == "events":
            result = emu.events
        elif op == "scripts":
            result = emu.scripts
        elif op == "dashboard_log":
            result = list(emu.dashboard_log)
        elif op == "ping":
            result = "pong"
        elif op == "pid":
            result = os.getpid()
        elif op == "shutdown":
            emu.shutdown_requested.set()
            result = None
        else:
            raise ValueError(f"unknown op {op!r}")
        return json.dumps({"ok": True, "result": jsonable(result)})
    except Exception as e:  # noqa: BLE001 - every failure goes back to the caller
        return json.dumps({"ok": False, "error": f"{type(e).__name__}: {e}"})
