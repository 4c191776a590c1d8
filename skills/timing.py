"""Time-optimal timing through the via points (toppra), re-checked, with rest-to-rest as the fallback.

Today's timing (:func:`skills.motion.time_parameterize`, ``"rest_to_rest"``)
stops at every waypoint of the checked path: each straight segment is a
ruckig rest-to-rest motion, so the executed motion is exactly the checked
polyline.  ``"toppra"`` instead keeps moving through the corners:

1. **Path.**  :class:`BlendedPath` is the checked polyline with each interior
   corner replaced by a quadratic blend (a parabola tangent to both
   segments, C1, constant curvature).  The blend at corner ``P`` starts
   ``l`` (rad, Euclidean) before ``P`` and ends ``l`` after it, with ``l``
   at most half of either neighbouring segment and small enough that the
   blend's midpoint is at most ``blend_tol`` (m of swept displacement,
   the planner's metric, :func:`skills.motion.sweep`) from ``P``.  The rest
   of the path is the checked segments themselves.
2. **Timing.**  toppra (``TOPPRA`` with ``ParametrizeConstAccel``) computes the
   time-optimal speed profile along it, at rest at both ends, within the
   joint velocity and acceleration limits scaled by ``safety`` (0.97); the
   gridpoints include every blend's ends.
3. **Limits.**  The result is sampled every ``dt / 8`` s and refused unless
   every velocity and acceleration is within the full limits
   (:func:`tamp.backends.validation.validate_limits`); the ``dt`` samples the
   backend gets pass :func:`tamp.backends.validation.validate_trajectory`.
4. **Re-check.**  The executed path -- the polyline through the samples the
   backend is sent, which is what it interpolates and what its validator
   checks -- is re-checked with the *same* function, margin and resolution
   as the planned path's fine re-check (``recheck``, built by
   :func:`make_recheck`: :func:`certify_polyline` with the clearance, else
   :func:`skills.motion.first_collision`).  So a toppra trajectory keeps
   the same certified clearance (``margin - fine_step / 2``) as a
   rest-to-rest one; the blend tolerance only decides how often that
   re-check passes.
5. **Fallback.**  If toppra fails, a check or the re-check fails, or the
   result is not faster, the next (smaller) blend tolerance is tried, then
   the rest-to-rest trajectory is returned; :attr:`Trajectory.timing` and
   :attr:`Trajectory.timing_stats` say which and why.

A path with one segment is timed rest to rest either way (that is already
time-optimal without a jerk limit).  Units: radians, seconds, metres of sweep.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from robots.models import UR10, RobotModel
from skills.motion import Config, Trajectory, first_collision, time_parameterize, waypoints
from tamp.backends.validation import validate_limits, validate_trajectory
from tamp.errors import TrajectoryRejected
from tamp.geometry import Vector, Vectors

TIMINGS = ("rest_to_rest", "toppra")
"""The trajectory timings (:attr:`skills.motion.PlannerSettings.timing`)."""

Recheck = Callable[[np.ndarray], "tuple[int, Config] | None"]
"""``recheck(q)``: ``(segment, q)`` of the first unsafe configuration on the polyline ``q`` (N, 6) rad, or ``None``."""

BLEND_TOLS = (0.02, 0.005)
"""Blend tolerances (m of sweep) tried in turn: the blend's midpoint is at most this far from its corner."""


# --------------------------------------------------------------------------- the blended path


class BlendedPath:
    """A polyline through ``points`` (K, dof) rad with each interior corner blended by a parabola.

    Parameterised by ``s`` in [0, L] (rad), ``L`` the polyline's Euclidean
    length: unit speed on the segments, and each blend spans the ``2 l`` of
    path it replaces, so ``q'`` is continuous (C1) and ``|q'| <= 1``.
    ``weights`` (m/rad) and ``blend_tol`` (m) bound each blend's ``l`` (see
    the module docstring).  It is a toppra geometric path (``__call__(s,
    order)``, ``dof``, ``path_interval``) without subclassing toppra.
    """

    def __init__(self, points: Vectors, *, weights: Vector, blend_tol: float) -> None:
        pts = np.asarray(waypoints(points), dtype=float)
        if pts.ndim != 2 or len(pts) < 2:
            raise ValueError(f"a blended path needs at least two distinct configurations, got {len(pts)}")
        w = np.asarray(weights, dtype=float)
        d = np.diff(pts, axis=0)
        lengths = np.linalg.norm(d, axis=1)
        u = d / lengths[:, None]
        k = len(pts)
        ell = np.zeros(k)
        for i in range(1, k - 1):
            bend = float(w @ np.abs(u[i] - u[i - 1]))  # sweep of (v - u); the midpoint is l * bend / 4 from P
            cap = 4.0 * blend_tol / bend if bend > 0 else math.inf
            ell[i] = min(0.5 * lengths[i - 1], 0.5 * lengths[i], cap)
        # Pieces: ("line", start, direction) or ("blend", A, P, C, l); breaks[j]..breaks[j+1] in s.
        self._kind: list[str] = []
        self._data: list[tuple[np.ndarray, ...]] = []
        breaks = [0.0]
        for i in range(k - 1):
            if i > 0 and ell[i] > 0:
                a, p, c = pts[i] - ell[i] * u[i - 1], pts[i], pts[i] + ell[i] * u[i]
                self._kind.append("blend")
                self._data.append((a, p, c, np.array([ell[i]]), u[i - 1], u[i]))
                breaks.append(breaks[-1] + 2 * ell[i])
            seg = lengths[i] - ell[i] - ell[i + 1]
            if seg > 1e-12:
                self._kind.append("line")
                self._data.append((pts[i] + ell[i] * u[i], u[i]))
                breaks.append(breaks[-1] + seg)
        self.points = pts
        self.blend_lengths = ell
        self.breaks = np.array(breaks)
        self._dof = int(pts.shape[1])

    @property
    def dof(self) -> int:
        return self._dof

    @property
    def path_interval(self) -> np.ndarray:
        return np.array([0.0, float(self.breaks[-1])])

    @property
    def waypoints(self) -> None:  # toppra's interface: no spline knots
        return None

    def __call__(self, s: float | np.ndarray, order: int = 0) -> np.ndarray:
        scalar = np.ndim(s) == 0
        ss = np.clip(np.atleast_1d(np.asarray(s, dtype=float)), 0.0, self.breaks[-1])
        idx = np.clip(np.searchsorted(self.breaks, ss, side="right") - 1, 0, len(self._kind) - 1)
        out = np.empty((len(ss), self._dof))
        for j in np.unique(idx):
            m = idx == j
            x = ss[m] - self.breaks[j]
            if self._kind[j] == "line":
                q0, u = self._data[j]
                if order == 0:
                    out[m] = q0 + np.outer(x, u)
                elif order == 1:
                    out[m] = u
                else:
                    out[m] = 0.0
            else:
                a, p, c, ell_arr, u, v = self._data[j]
                ell = float(ell_arr[0])
                tau = (x / (2 * ell))[:, None]
                if order == 0:
                    out[m] = (1 - tau) ** 2 * a + 2 * tau * (1 - tau) * p + tau**2 * c
                elif order == 1:
                    out[m] = (1 - tau) * u + tau * v
                else:
                    out[m] = (v - u) / (2 * ell)
        if order == 2:
            # At a break the curvature jumps: give it the blend's (the larger), so that toppra's
            # constraint at a gridpoint on a blend's end holds for the blend, not the line after it.
            left = np.clip(np.searchsorted(self.breaks, ss, side="left") - 1, 0, len(self._kind) - 1)
            for k in np.flatnonzero((left != idx) & (np.asarray(self._kind, dtype=object)[left] == "blend")):
                a, p, c, ell_arr, u, v = self._data[int(left[k])]
                val = (v - u) / (2 * float(ell_arr[0]))
                if float(np.linalg.norm(val)) > float(np.linalg.norm(out[k])):
                    out[k] = val
        return out[0] if scalar else out

    def eval(self, s: float | np.ndarray) -> np.ndarray:
        return self(s, 0)

    def evald(self, s: float | np.ndarray) -> np.ndarray:
        return self(s, 1)

    def evaldd(self, s: float | np.ndarray) -> np.ndarray:
        return self(s, 2)

    def gridpoints(self, n: int = 200, per_blend: int = 8) -> np.ndarray:
        """toppra's gridpoints (s): about ``n`` spread over the path, ``per_blend`` at least in each blend,
        and every piece's ends (where the curvature jumps)."""
        total = float(self.breaks[-1])
        pts: list[np.ndarray] = []
        for j in range(len(self._kind)):
            a, b = float(self.breaks[j]), float(self.breaks[j + 1])
            k = max(per_blend if self._kind[j] == "blend" else 2, math.ceil(n * (b - a) / total))
            pts.append(np.linspace(a, b, k + 1)[:-1])
        pts.append(np.array([total]))
        return np.concatenate(pts)


# --------------------------------------------------------------------------- re-check


def certify_polyline(
    path: Vectors,
    clearance_fn: Callable[..., float],
    *,
    weights: Vector,
    d_min: float,
    fine_step: float,
) -> tuple[int, Config] | None:
    """:func:`skills.motion.certify_path` along a polyline of many short segments, as one path.

    Walks the cumulative swept displacement (m) of the whole polyline: from a
    configuration with clearance ``c`` the next check is ``max(fine_step, c -
    d_min + fine_step / 2)`` (m of sweep) further along, wherever in the
    polyline that falls, so every configuration keeps at least ``d_min -
    fine_step / 2`` -- the guarantee of checking every ``fine_step`` --
    without checking every sample.  ``(segment, q)`` of a configuration
    closer than ``d_min``, or ``None``.
    """
    pts = np.asarray(path, dtype=float)
    w = np.asarray(weights, dtype=float)
    seg = np.abs(np.diff(pts, axis=0)) @ w if len(pts) > 1 else np.zeros(0)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    total = float(cum[-1])
    s = 0.0
    while True:
        i = int(min(max(np.searchsorted(cum, s, side="right") - 1, 0), max(len(pts) - 2, 0)))
        if len(pts) == 1:
            q = pts[0]
        else:
            f = 0.0 if seg[i] <= 0 else min(max((s - cum[i]) / seg[i], 0.0), 1.0)
            q = pts[i] + f * (pts[i + 1] - pts[i])
        qt = tuple(float(x) for x in q)
        c = clearance_fn(qt, stop_below=d_min)
        if c < d_min:
            return i, qt
        if s >= total:
            return None
        s = min(s + max(fine_step, c - d_min + fine_step / 2), total)


def make_recheck(
    *,
    weights: Vector,
    fine_step: float,
    check_fn: Callable[..., bool] | None = None,
    clearance_fn: Callable[..., float] | None = None,
    d_min: float | None = None,
) -> Recheck:
    """The fine re-check of :func:`skills.motion.smooth_and_check`, for any polyline.

    With ``clearance_fn`` and ``d_min``: :func:`certify_polyline`; else
    ``check_fn`` (the check at the real margin) every ``fine_step`` (m of
    sweep) with :func:`skills.motion.first_collision`.  Both certify
    ``d_min - fine_step / 2`` everywhere on the polyline.
    """
    if clearance_fn is not None and d_min is not None:
        cfn, dm = clearance_fn, float(d_min)
        return lambda q: certify_polyline(q, cfn, weights=weights, d_min=dm, fine_step=fine_step)
    if check_fn is None:
        raise ValueError("make_recheck needs check_fn, or clearance_fn and d_min")
    ck = check_fn
    return lambda q: first_collision(q, ck, weights=weights, step=fine_step)


# --------------------------------------------------------------------------- timing


def toppra_trajectory(
    path: Vectors,
    vel_max: Vector,
    acc_max: Vector,
    *,
    weights: Vector,
    blend_tol: float,
    dt: float = 0.008,
    safety: float = 0.97,
    grid: int = 200,
    model: RobotModel = UR10,
) -> Trajectory:
    """The time-optimal trajectory along :class:`BlendedPath` (rest at both ends), sampled every ``dt`` s.

    toppra plans within ``safety`` times the limits; the result is checked
    against the full limits every ``dt / 8`` s (velocity, acceleration) and
    its samples with :func:`tamp.backends.validation.validate_trajectory`
    (``model``'s position limits, the given velocity limits).
    Raises ``ValueError`` when toppra finds no profile and
    :class:`tamp.errors.TrajectoryRejected` when a check fails.  Not yet
    collision-checked: :func:`time_path` does that.
    """
    import toppra
    import toppra.algorithm as algo
    import toppra.constraint as constraint

    toppra.setup_logging("WARNING")
    geo = BlendedPath(path, weights=weights, blend_tol=blend_tol)
    vmax = np.asarray(vel_max, dtype=float)
    amax = np.asarray(acc_max, dtype=float)
    pc_vel = constraint.JointVelocityConstraint(np.column_stack([-vmax, vmax]) * safety)
    pc_acc = constraint.JointAccelerationConstraint(np.column_stack([-amax, amax]) * safety)
    inst = algo.TOPPRA([pc_vel, pc_acc], geo, gridpoints=geo.gridpoints(grid), parametrizer="ParametrizeConstAccel")
    jt = inst.compute_trajectory(0.0, 0.0)
    if jt is None:
        raise ValueError("toppra found no feasible speed profile along the blended path")
    total = float(jt.duration)
    n = math.floor(total / dt + 1e-9)
    times = np.arange(n + 1) * dt
    if total - times[-1] > 1e-9:
        times = np.append(times, total)
    else:
        times[-1] = total
    q = np.asarray(jt(times), dtype=float)
    qd = np.asarray(jt(times, 1), dtype=float)
    qdd = np.asarray(jt(times, 2), dtype=float)
    q[0], q[-1] = geo.points[0], geo.points[-1]
    qd[0] = qd[-1] = 0.0
    dense = np.linspace(0.0, total, max(2, 8 * len(times)))
    validate_limits(dense, np.asarray(jt(dense, 1)), np.asarray(jt(dense, 2)), vel_max=vmax, acc_max=amax)
    validate_limits(times, qd, qdd, vel_max=vmax, acc_max=amax)
    tr = Trajectory(times, q, qd, qdd, geo.points.copy(), timing="toppra")
    validate_trajectory(tr, q[0], model=replace(model, vel_max=tuple(float(v) for v in vmax)))
    return tr


def time_path(
    path: Vectors,
    vel_max: Vector,
    acc_max: Vector,
    *,
    timing: str = "rest_to_rest",
    recheck: Recheck | None = None,
    weights: Vector | None = None,
    blend_tols: Sequence[float] = BLEND_TOLS,
    dt: float = 0.008,
) -> Trajectory:
    """Time a checked piecewise-linear path with ``timing`` (``"rest_to_rest"`` or ``"toppra"``).

    ``"rest_to_rest"`` is :func:`skills.motion.time_parameterize`.
    ``"toppra"`` (see the module docstring) needs ``recheck`` (the path's
    fine re-check, :func:`make_recheck`) and ``weights`` (m/rad, the sweep
    radii); it returns the first toppra trajectory over ``blend_tols``
    that is within the limits, passes the re-check and is faster than rest
    to rest, else the rest-to-rest one.  ``timing_stats`` of the result:
    both durations (s), the seconds each took, and why toppra was not used.
    Raises ``ValueError`` for a bad path or timing.
    """
    if timing not in TIMINGS:
        raise ValueError(f"unknown timing {timing!r}; use one of {', '.join(TIMINGS)}")
    t0 = time.perf_counter()
    rr = time_parameterize(path, vel_max, acc_max, dt=dt)
    stats: dict[str, Any] = {"rest_to_rest_s": rr.duration, "rest_to_rest_time_s": time.perf_counter() - t0}
    if timing == "rest_to_rest":
        return replace(rr, timing_stats=stats)
    if len(waypoints(path)) <= 2:
        stats["fallback"] = "one straight segment (rest to rest is time-optimal)"
        return replace(rr, timing_stats=stats)
    if recheck is None or weights is None:
        raise ValueError("toppra timing needs the path's re-check and sweep weights (recheck=, weights=)")
    why: list[str] = []
    t1 = time.perf_counter()
    for tol in blend_tols:
        try:
            tr = toppra_trajectory(path, vel_max, acc_max, weights=weights, blend_tol=tol, dt=dt)
        except (ValueError, TrajectoryRejected) as exc:
            why.append(f"blend {tol * 1000:.0f} mm: {exc}")
            continue
        if tr.duration >= rr.duration:
            why.append(f"blend {tol * 1000:.0f} mm: not faster ({tr.duration:.3f} s vs {rr.duration:.3f} s)")
            continue
        t2 = time.perf_counter()
        bad = recheck(tr.q)
        stats["recheck_time_s"] = stats.get("recheck_time_s", 0.0) + time.perf_counter() - t2
        if bad is not None:
            why.append(f"blend {tol * 1000:.0f} mm: re-check failed between samples {bad[0]} and {bad[0] + 1}")
            continue
        stats.update(toppra_s=tr.duration, toppra_time_s=time.perf_counter() - t1, blend_tol_m=tol)
        return replace(tr, timing_stats=stats)
    stats.update(toppra_time_s=time.perf_counter() - t1, fallback="; ".join(why))
    return replace(rr, timing_stats=stats)
