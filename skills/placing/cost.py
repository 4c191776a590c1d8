"""The paper's cost (section III-B, III-E): the pose, relative-velocity, acceleration and time terms."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CostParams:
    """Weights and scales of the paper's cost (section III-B, III-E).

    ``alpha_*`` weight the terms; ``phi_*_max`` clip/scale them; ``log_eps``
    and ``log_weight`` are the epsilon and the 0.01 of delta_log.
    """

    alpha_pose: float = 0.6
    alpha_rel: float = 0.39
    alpha_acc: float = 0.005
    alpha_time: float = 0.005
    phi_pose_max: float = 0.2
    phi_vel_max: float = 0.1 + math.pi / 4
    phi_acc_max: float = 100.0
    log_eps: float = 1e-5
    log_weight: float = 0.01


def delta_log(d2: float, params: CostParams = CostParams()) -> float:
    """delta_log(d^2) = d^2 + 0.01 (ln(d^2 + eps) - ln eps), d^2 in m^2."""
    return d2 + params.log_weight * (math.log(d2 + params.log_eps) - math.log(params.log_eps))


def bbox_sq_error(vertices: np.ndarray, T_actual: np.ndarray, T_target: np.ndarray) -> float:
    """d_k^2 (m^2): mean squared distance of the 8 bounding-box vertices (block frame, 8x3)."""
    R = T_actual[:3, :3] - T_target[:3, :3]
    diff = vertices @ R.T + (T_actual[:3, 3] - T_target[:3, 3])
    return float(np.mean(np.sum(diff * diff, axis=1)))


def phi_pose(d2s: Sequence[float], params: CostParams = CostParams()) -> float:
    """phi_pose = min(mean_k delta_log(d_k^2) / phi_pose_max, 1)."""
    return min(sum(delta_log(d, params) for d in d2s) / len(d2s) / params.phi_pose_max, 1.0)


def phi_vel(v_lin: np.ndarray, v_ang: np.ndarray, params: CostParams = CostParams()) -> float:
    """phi_vel = min((|v|^2 + |w|^2) / phi_vel_max, 1), v in m/s and w in rad/s."""
    return min((float(v_lin @ v_lin) + float(v_ang @ v_ang)) / params.phi_vel_max, 1.0)


def phi_acc(dv_lin: np.ndarray, dv_ang: np.ndarray, params: CostParams = CostParams()) -> float:
    """phi_acc = (|dv|^2 + |dw|^2) / phi_acc_max: change of the TCP velocity over one step."""
    return (float(dv_lin @ dv_lin) + float(dv_ang @ dv_ang)) / params.phi_acc_max
