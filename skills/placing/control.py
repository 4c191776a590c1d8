"""Cartesian control of the arm: the TCP Jacobian and damped least-squares velocity resolution."""

from __future__ import annotations

from typing import cast

import numpy as np

from robots.kinematics import fk_all
from robots.models import UR10


def tcp_jacobian(q: np.ndarray, tcp_offset: float) -> np.ndarray:
    """Geometric Jacobian (6x6) of the TCP: rows (v, w) in the base frame, per rad/s.

    ``tcp_offset`` (m) is the TCP's distance from the flange along its z axis.
    """
    frames = fk_all(q, UR10)
    p_tcp = frames[-1][:3, 3] + tcp_offset * frames[-1][:3, 2]
    # Joint i turns about the z axis of frame i-1 (the base frame for i = 0), through its origin.
    Z = np.empty((6, 3))
    origins = np.empty((6, 3))
    Z[0], origins[0] = (0.0, 0.0, 1.0), 0.0
    for i in range(5):
        Z[i + 1] = frames[i][:3, 2]
        origins[i + 1] = frames[i][:3, 3]
    J = np.empty((6, 6))
    J[:3] = np.cross(Z, p_tcp - origins).T  # one vectorised cross for all six columns
    J[3:] = Z.T
    return J


def twist_to_joint_velocity(J: np.ndarray, twist: np.ndarray, limits: np.ndarray, damping: float = 0.02) -> np.ndarray:
    """Joint velocities (rad/s) that realize a TCP ``twist`` (v m/s, w rad/s).

    Damped least squares (``damping`` in the twist's units), then scaled down
    uniformly so that no joint exceeds ``limits`` (rad/s).
    """
    JJt = J @ J.T + damping**2 * np.eye(6)
    qd = J.T @ np.linalg.solve(JJt, twist)
    over = float(np.max(np.abs(qd) / limits))
    return cast("np.ndarray", qd / over if over > 1.0 else qd)
