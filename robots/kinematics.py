"""Forward and closed-form inverse kinematics of the UR arms.

Frames: ``base`` is DH frame 0, the frame the UR controller reports
``actual_TCP_pose`` in; ``flange`` (``tool0``) is DH frame 6.  Joint zeros and
signs are the controller's, so a ``q`` read from the robot gives the same pose
here.  Poses are 4x4 homogeneous matrices in metres.

The inverse follows the standard decomposition for arms with three parallel
middle axes (shoulder left/right x wrist up/down x elbow up/down): up to 8
solutions, each wrapped into [-pi, pi) and then, where a seed is given, moved
by multiples of 2*pi to the equivalent nearest the seed inside the joint limits.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, TypeAlias, cast

import numpy as np

from robots.models import UR10, RobotModel

Vector: TypeAlias = "Sequence[float] | np.ndarray"
"""A vector of floats (joints, a pose): a sequence or a NumPy array."""

_EPS = 1e-10


def _dh(theta: float, d: float, a: float, alpha: float) -> np.ndarray:
    ct, st = math.cos(theta), math.sin(theta)
    ca, sa = math.cos(alpha), math.sin(alpha)
    return np.array(
        [
            [ct, -st * ca, st * sa, a * ct],
            [st, ct * ca, -ct * sa, a * st],
            [0.0, sa, ca, d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def fk_all(q: np.ndarray, model: RobotModel = UR10) -> list[np.ndarray]:
    """DH frames 1..6 in the base frame for joint angles ``q`` (radians)."""
    dh = model.dh
    T = np.eye(4)
    frames = []
    for i in range(6):
        T = T @ _dh(float(q[i]), dh.d[i], dh.a[i], dh.alpha[i])
        frames.append(T)
    return frames


def fk(q: np.ndarray, model: RobotModel = UR10) -> np.ndarray:
    """Pose of the flange (tool0) in the base frame."""
    return fk_all(q, model)[-1]


def wrap(q: np.ndarray) -> np.ndarray:
    """Wrap angles into [-pi, pi)."""
    return np.asarray((np.asarray(q, dtype=float) + math.pi) % (2 * math.pi) - math.pi, dtype=float)


@dataclass(frozen=True)
class IKResult:
    """Outcome of an inverse-kinematics query.

    ``solutions`` holds every branch that reproduces the pose and lies within
    the joint limits (possibly empty); ``reason`` says why it is empty.
    """

    solutions: list[np.ndarray] = field(default_factory=list)
    reason: str = ""

    @property
    def reachable(self) -> bool:
        return bool(self.solutions)

    def nearest(self, seed: np.ndarray) -> np.ndarray | None:
        """The solution with the smallest max-joint distance to ``seed``."""
        if not self.solutions:
            return None
        seed = np.asarray(seed, dtype=float)
        return min(self.solutions, key=lambda s: float(np.max(np.abs(s - seed))))


def _branches(T: np.ndarray, model: RobotModel) -> tuple[list[np.ndarray], str]:
    dh = model.dh
    d1, d4, d5, d6 = dh.d[0], dh.d[3], dh.d[4], dh.d[5]
    a2, a3 = dh.a[1], dh.a[2]
    R = T[:3, :3]
    p = T[:3, 3]
    p05 = p - d6 * R[:, 2]
    r_xy = math.hypot(p05[0], p05[1])
    if r_xy < abs(d4) - 1e-12:
        return [], "wrist centre too close to the base axis"
    psi = math.atan2(p05[1], p05[0])
    phi = math.acos(min(1.0, abs(d4) / max(r_xy, _EPS)))
    sols: list[np.ndarray] = []
    why = "pose out of reach"
    for t1 in (psi + phi + math.pi / 2, psi - phi + math.pi / 2):
        s1, c1 = math.sin(t1), math.cos(t1)
        c5 = (p[0] * s1 - p[1] * c1 - d4) / d6
        if abs(c5) > 1.0 + 1e-9:
            why = "wrist cannot reach the orientation"
            continue
        c5 = max(-1.0, min(1.0, c5))
        for t5 in (math.acos(c5), -math.acos(c5)):
            s5 = math.sin(t5)
            if abs(s5) < 1e-9:
                # Wrist singularity: joints 4 and 6 are aligned; any split of
                # their sum is a solution.  Put it all on joint 6.
                t6 = 0.0
            else:
                t6 = math.atan2((-R[0, 1] * s1 + R[1, 1] * c1) / s5, (R[0, 0] * s1 - R[1, 0] * c1) / s5)
            A1 = _dh(t1, d1, 0.0, dh.alpha[0])
            A5 = _dh(t5, d5, 0.0, dh.alpha[4])
            A6 = _dh(t6, d6, 0.0, dh.alpha[5])
            T14 = np.linalg.inv(A1) @ T @ np.linalg.inv(A5 @ A6)
            # Frame 3's origin: T14's origin moved back along frame 3's z (d4).
            p13 = T14[:3, 3] - d4 * T14[:3, 1]
            r2 = p13[0] ** 2 + p13[1] ** 2
            c3 = (r2 - a2 * a2 - a3 * a3) / (2 * a2 * a3)
            if abs(c3) > 1.0 + 1e-9:
                why = "pose out of reach"
                continue
            c3 = max(-1.0, min(1.0, c3))
            for t3 in (math.acos(c3), -math.acos(c3)):
                s3 = math.sin(t3)
                t2 = math.atan2(p13[1], p13[0]) - math.atan2(a3 * s3, a2 + a3 * c3)
                A2 = _dh(t2, 0.0, a2, 0.0)
                A3 = _dh(t3, 0.0, a3, 0.0)
                T34 = np.linalg.inv(A2 @ A3) @ T14
                t4 = math.atan2(T34[1, 0], T34[0, 0])
                sols.append(wrap(np.array([t1, t2, t3, t4, t5, t6])))
    return sols, why


def ik(
    T: np.ndarray,
    model: RobotModel = UR10,
    *,
    seed: np.ndarray | None = None,
    tol: float = 1e-6,
) -> IKResult:
    """All joint solutions that put the flange at pose ``T`` (base frame).

    Each branch is wrapped into [-pi, pi); with ``seed`` it is shifted by
    multiples of 2*pi to the equivalent closest to the seed within the limits.
    Solutions that break the joint limits or do not reproduce ``T`` within
    ``tol`` (metres and radians) are dropped.  Never raises for an unreachable
    pose: the result is empty and ``reason`` says why.
    """
    T = np.asarray(T, dtype=float)
    raw, why = _branches(T, model)
    lo, hi = np.asarray(model.q_lower), np.asarray(model.q_upper)
    out: list[np.ndarray] = []
    for q in raw:
        if seed is not None:
            q = _nearest_equivalent(q, np.asarray(seed, dtype=float), lo, hi)
        if np.any(q < lo - 1e-12) or np.any(q > hi + 1e-12):
            continue
        err_p, err_r = pose_error(fk(q, model), T)
        if err_p > tol or err_r > tol:
            continue
        if any(np.max(np.abs(q - o)) < 1e-7 for o in out):
            continue
        out.append(q)
    if not out and raw:
        why = "solutions exist but break the joint limits or the tolerance"
    return IKResult(out, "" if out else why)


def ik_tcp(T_tcp: np.ndarray, T_flange_tcp: np.ndarray, model: RobotModel = UR10, **kw: Any) -> IKResult:
    """IK for a TCP pose, given the TCP in the flange frame."""
    return ik(np.asarray(T_tcp) @ np.linalg.inv(T_flange_tcp), model, **kw)


def _nearest_equivalent(q: np.ndarray, seed: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    out = q.copy()
    for i in range(len(q)):
        k = round((seed[i] - q[i]) / (2 * math.pi))
        cand = q[i] + 2 * math.pi * k
        if lo[i] <= cand <= hi[i]:
            out[i] = cand
    return cast(np.ndarray, out)


def pose_error(A: np.ndarray, B: np.ndarray) -> tuple[float, float]:
    """Position error (m) and rotation angle error (rad) between two poses."""
    dp = float(np.linalg.norm(A[:3, 3] - B[:3, 3]))
    Rr = A[:3, :3].T @ B[:3, :3]
    c = max(-1.0, min(1.0, (np.trace(Rr) - 1.0) / 2.0))
    # acos is ill-conditioned near 0; use the skew part for small angles.
    s = 0.5 * np.linalg.norm([Rr[2, 1] - Rr[1, 2], Rr[0, 2] - Rr[2, 0], Rr[1, 0] - Rr[0, 1]])
    return dp, float(math.atan2(s, c))
