"""Checks a timed trajectory must pass before it is sent to a real arm.

:func:`validate_trajectory` is a pure function of the trajectory, the arm's
measured joint positions and (optionally) a collision callable; it needs no
robot and no simulator, so it is tested on its own.  It raises
:class:`tamp.errors.TrajectoryRejected` naming the first problem found: which
check, which joint, which sample and the value against its limit.

Units: radians, rad/s, seconds.  The collision callable is usually
``functools.partial(world.in_collision, held=...)`` of the planning world
(:class:`tamp.world.PlanningWorld`), called as ``in_collision(q, margin=m)``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from robots.models import UR10, RobotModel
from tamp.errors import TrajectoryRejected

if TYPE_CHECKING:
    from tamp.backends.base import TimedTrajectory

InCollision = Callable[..., bool]
"""``in_collision(q, *, margin) -> bool``: q (6,) rad, margin in metres."""

_REL_TOL = 1e-6  # numerical slack on limits (relative)


def _joint(model: RobotModel, j: int) -> str:
    return f"joint {j} ({model.joint_names[j]})"


def _sample(traj_t: np.ndarray, i: int) -> str:
    return f"sample {i} (t={traj_t[i]:.3f} s)"


def _arrays(traj: TimedTrajectory, model: RobotModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The trajectory's t (N,), q (N, dof), qd (N, dof) as float arrays, shape-checked."""
    try:
        t = np.asarray(traj.t, dtype=float)
        q = np.asarray(traj.q, dtype=float)
        qd = np.asarray(traj.qd, dtype=float)
    except (AttributeError, TypeError, ValueError) as exc:
        raise TrajectoryRejected(f"trajectory rejected: it needs numeric t, q and qd arrays ({exc})") from None
    n, dof = len(t), model.dof
    if t.ndim != 1 or n < 2:
        raise TrajectoryRejected(f"trajectory rejected: t must have shape (N,) with N >= 2, got {t.shape}")
    for name, a in (("q", q), ("qd", qd)):
        if a.shape != (n, dof):
            raise TrajectoryRejected(f"trajectory rejected: {name} must have shape ({n}, {dof}), got {a.shape}")
    for name, a in (("t", t), ("q", q), ("qd", qd)):
        if not np.all(np.isfinite(a)):
            i = int(np.argwhere(~np.isfinite(a.reshape(n, -1)))[0][0])
            raise TrajectoryRejected(f"trajectory rejected: {name} at sample {i} is not finite")
    return t, q, qd


def _check_timing(t: np.ndarray) -> None:
    if abs(t[0]) > 1e-9:
        raise TrajectoryRejected(f"trajectory rejected: it must start at t=0, starts at t={t[0]:.6f} s")
    dt = np.diff(t)
    if np.any(dt <= 0.0):
        i = int(np.argmax(dt <= 0.0))
        raise TrajectoryRejected(
            f"trajectory rejected: time does not increase between samples {i} and {i + 1} "
            f"(t={t[i]:.6f} s, then t={t[i + 1]:.6f} s)"
        )


def _check_positions(t: np.ndarray, q: np.ndarray, model: RobotModel) -> None:
    lo, hi = np.asarray(model.q_lower), np.asarray(model.q_upper)
    slack = _REL_TOL * np.maximum(np.abs(lo), np.abs(hi))
    for bound, bad, word in ((lo, q < lo - slack, "below its lower"), (hi, q > hi + slack, "above its upper")):
        if np.any(bad):
            i, j = (int(v) for v in np.argwhere(bad)[0])
            raise TrajectoryRejected(
                f"trajectory rejected: {_sample(t, i)}: {_joint(model, j)} at {q[i, j]:.4f} rad is "
                f"{word} limit {bound[j]:.4f} rad"
            )


def _check_velocities(t: np.ndarray, q: np.ndarray, qd: np.ndarray, model: RobotModel, tol_rest: float) -> None:
    vmax = np.asarray(model.vel_max)
    limit = vmax * (1.0 + _REL_TOL)
    bad = np.abs(qd) > limit
    if np.any(bad):
        i, j = (int(v) for v in np.argwhere(bad)[0])
        raise TrajectoryRejected(
            f"trajectory rejected: {_sample(t, i)}: {_joint(model, j)} velocity {qd[i, j]:.4f} rad/s "
            f"exceeds its limit {vmax[j]:.4f} rad/s"
        )
    # The arm is driven through the positions, not the declared velocities:
    # the mean velocity between consecutive samples must respect the limit too
    # (this is what catches a jump inside the trajectory).
    mean = np.diff(q, axis=0) / np.diff(t)[:, None]
    bad = np.abs(mean) > limit
    if np.any(bad):
        i, j = (int(v) for v in np.argwhere(bad)[0])
        raise TrajectoryRejected(
            f"trajectory rejected: between samples {i} and {i + 1} (t={t[i]:.3f}..{t[i + 1]:.3f} s) "
            f"{_joint(model, j)} moves {q[i + 1, j] - q[i, j]:+.4f} rad, a mean velocity of "
            f"{mean[i, j]:.4f} rad/s above its limit {vmax[j]:.4f} rad/s (a jump in the trajectory?)"
        )
    for i, where in ((0, "start"), (len(t) - 1, "end")):
        j = int(np.argmax(np.abs(qd[i])))
        if abs(qd[i, j]) > tol_rest:
            raise TrajectoryRejected(
                f"trajectory rejected: it must {where} at rest, but {_joint(model, j)} has velocity "
                f"{qd[i, j]:.4f} rad/s at {_sample(t, i)} (tolerance {tol_rest:.3f} rad/s)"
            )


def _check_start(q0: np.ndarray, q_actual: np.ndarray, model: RobotModel, tol_start: float) -> None:
    q_actual = np.asarray(q_actual, dtype=float)
    if q_actual.shape != (model.dof,) or not np.all(np.isfinite(q_actual)):
        raise TrajectoryRejected(
            f"trajectory rejected: the actual joint state {q_actual!r} is not {model.dof} finite angles"
        )
    gap = np.abs(q0 - q_actual)
    j = int(np.argmax(gap))
    if gap[j] > tol_start:
        raise TrajectoryRejected(
            f"trajectory rejected: it starts {gap[j]:.4f} rad away from the arm's actual position at "
            f"{_joint(model, j)} (trajectory {q0[j]:.4f} rad, actual {q_actual[j]:.4f} rad, tolerance "
            f"{tol_start:.4f} rad); plan again from the current state"
        )


def densify(t: np.ndarray, q: np.ndarray, resolution: float) -> tuple[np.ndarray, np.ndarray]:
    """Samples of the piecewise-linear path with no joint moving more than ``resolution`` rad per step.

    Returns (times, configurations); the original samples are included.
    """
    ts, qs = [t[:1]], [q[:1]]
    for i in range(len(t) - 1):
        step = float(np.max(np.abs(q[i + 1] - q[i])))
        k = max(1, int(np.ceil(step / resolution)))
        s = np.arange(1, k + 1) / k
        ts.append(t[i] + s * (t[i + 1] - t[i]))
        qs.append(q[i] + s[:, None] * (q[i + 1] - q[i]))
    return np.concatenate(ts), np.concatenate(qs)


def _check_collisions(
    t: np.ndarray,
    q: np.ndarray,
    in_collision: InCollision,
    margin: float,
    resolution: float,
    explain: Callable[..., str] | None,
) -> None:
    times, configs = densify(t, q, resolution)
    for ti, qi in zip(times, configs, strict=False):
        if in_collision(qi, margin=margin):
            k = min(int(np.searchsorted(t, ti - 1e-12)), len(t) - 1)
            where = f"sample {k}" if abs(t[k] - ti) <= 1e-12 else f"between samples {k - 1} and {k}"
            what = f": {explain(qi, margin=margin)}" if explain is not None else ""
            raise TrajectoryRejected(
                f"trajectory rejected: in collision in the planning world (margin {margin * 1000:.1f} mm) "
                f"at t={ti:.3f} s ({where}), q={np.array2string(qi, precision=3)}{what}"
            )


def validate_limits(
    t: np.ndarray,
    qd: np.ndarray,
    qdd: np.ndarray,
    *,
    vel_max: np.ndarray,
    acc_max: np.ndarray,
    rtol: float = _REL_TOL,
) -> None:
    """Refuse samples whose velocity or acceleration exceeds its limit (relative slack ``rtol``).

    ``t`` (N,) s, ``qd`` (N, dof) rad/s, ``qdd`` (N, dof) rad/s^2 -- typically a
    trajectory sampled far more densely than it is sent, to catch what
    happens between the samples; ``vel_max``/``acc_max`` (dof,).  Raises
    :class:`TrajectoryRejected` naming the joint, time and value.
    """
    t = np.asarray(t, dtype=float)
    for name, a, lim, unit in (("velocity", qd, vel_max, "rad/s"), ("acceleration", qdd, acc_max, "rad/s^2")):
        a = np.asarray(a, dtype=float)
        lim = np.asarray(lim, dtype=float)
        bad = ~(np.abs(a) <= lim * (1.0 + rtol))
        if np.any(bad):
            i, j = (int(v) for v in np.argwhere(bad)[0])
            raise TrajectoryRejected(
                f"trajectory rejected: at t={t[i]:.4f} s joint {j} {name} {a[i, j]:.4f} {unit} exceeds its "
                f"limit {lim[j]:.4f} {unit}"
            )


def validate_trajectory(
    traj: TimedTrajectory,
    q_actual: np.ndarray,
    *,
    model: RobotModel = UR10,
    in_collision: InCollision | None = None,
    explain: Callable[..., str] | None = None,
    margin: float = 0.005,
    tol_start: float = 0.01,
    tol_rest: float = 0.05,
    resolution: float = 0.01,
) -> None:
    """Refuse a trajectory that the arm must not be sent; return None if it may.

    ``traj`` has ``t`` (N,) s, ``q`` (N, 6) rad and ``qd`` (N, 6) rad/s
    (:class:`tamp.backends.base.TimedTrajectory`).  Checks, in order:

    1. shapes, finite values, ``t[0] == 0`` and strictly increasing time;
    2. every position within ``model.q_lower``/``q_upper``;
    3. every declared velocity, and the mean velocity between consecutive
       samples, within ``model.vel_max``; rest (|qd| <= ``tol_rest`` rad/s)
       at the first and last sample;
    4. the first sample within ``tol_start`` rad (every joint) of
       ``q_actual``, the arm's measured joint positions;
    5. if ``in_collision`` is given, no collision (with ``margin`` m) along
       the piecewise-linear path, checked every ``resolution`` rad;
       ``explain(q, margin=m) -> str`` (e.g. the world's
       ``describe_collisions``) adds what touches what to the message.

    Raises :class:`TrajectoryRejected` with the reason (check, joint, sample,
    value against limit).
    """
    t, q, qd = _arrays(traj, model)
    _check_timing(t)
    _check_positions(t, q, model)
    _check_velocities(t, q, qd, model, tol_rest)
    _check_start(q[0], q_actual, model, tol_start)
    if in_collision is not None:
        _check_collisions(t, q, in_collision, margin, resolution, explain)
