"""Connecting to a UR controller with ur_rtde: reachability probe, the three RTDE interfaces, the
speed slider, and the controller's safety and robot modes.
"""

from __future__ import annotations

import contextlib
import math
import socket
import struct
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from tamp.backends.ur10_config import (  # re-exported (see __all__): the CLI imports them from here
    UR10Config,
)

if TYPE_CHECKING:  # a type only (the planning world is built on the scene, not on backends)
    pass
from tamp.errors import (
    ConnectionFailed,
    TampError,
)

RTDE_PORT = 30004


DASHBOARD_PORT = 29999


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


def probe_controller(host: str, *, timeout: float, hint: str) -> None:
    """Check within ``timeout`` s that ``host`` answers RTDE on port 30004 and the dashboard on 29999.

    Opens the RTDE port and negotiates the protocol version (RTDE package
    ``V``, version 2), because ur_rtde's constructors block without a
    timeout (and hold the GIL) on a port that accepts but does not speak
    RTDE.  Raises ``ConnectionFailed`` naming the host and what to check.
    """
    deadline = time.monotonic() + timeout
    what = f"cannot reach UR controller at {host}:{RTDE_PORT}"
    check = f"check the robot is on, the network cable and {hint}"
    try:
        with socket.create_connection((host, RTDE_PORT), timeout=timeout) as s:
            s.settimeout(max(0.05, deadline - time.monotonic()))
            s.sendall(struct.pack(">HBH", 5, ord("V"), 2))
            reply = b""
            while len(reply) < 4:
                chunk = s.recv(4 - len(reply))
                if not chunk:
                    raise ConnectionFailed(f"{what}: the connection closed during the RTDE handshake — {check}")
                reply += chunk
    except TimeoutError:
        raise ConnectionFailed(f"{what}: no answer within {timeout:g} s — {check}") from None
    except OSError as exc:
        raise ConnectionFailed(f"{what} ({exc.strerror or exc}) — {check}") from None
    _size, kind, accepted = struct.unpack(">HBB", reply)
    if kind != ord("V") or not accepted:
        raise ConnectionFailed(f"{what}: port {RTDE_PORT} does not speak RTDE protocol 2 — {check}")
    try:
        socket.create_connection((host, DASHBOARD_PORT), timeout=max(0.05, deadline - time.monotonic())).close()
    except OSError as exc:
        raise ConnectionFailed(
            f"UR controller at {host} answers RTDE but not the dashboard server on port {DASHBOARD_PORT} "
            f"({exc.strerror or exc}) — is this a UR controller? check {hint}"
        ) from None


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
    try:
        made.receive = rtde_receive.RTDEReceiveInterface(host, config.frequency)
        made.control = rtde_control.RTDEControlInterface(host, config.frequency)
        if config.speed_scaling is not None:
            set_speed_slider(rtde_io.RTDEIOInterface(host), config)
    except RuntimeError as exc:
        made.disconnect()
        raise ConnectionFailed(
            f"UR controller at {host}: ur_rtde could not connect ({str(exc).strip() or type(exc).__name__}) — "
            "check the robot is powered on with brakes released, in remote control, and that no other "
            f"program holds it; {config.host_hint}"
        ) from None
    return made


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
