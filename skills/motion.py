"""Joint-space motion: RRT-connect, shortcut smoothing, fine re-check, time scaling.

The planners are functions of callables (sampling, extension, distance,
collision) and know nothing about PyBullet:

* :func:`plan_joint_path` tries the straight line first (pybullet-planning's
  ``direct_path``), then straight lines through given via points (e.g. up out
  of a pocket and across), then pybullet-planning's ``rrt_connect`` with
  explicit iteration, restart and time limits;
* :func:`smooth_and_check` drops detours greedily (:func:`reduce_vertices`),
  shortcuts the path with pybullet-planning's ``smooth_path`` and re-checks
  the result at a fine resolution (:func:`first_collision`, or the
  clearance-adaptive :func:`certify_path` with the same guarantee);
* :func:`plan_motion` chains the two and plans again if a re-check fails;
* :func:`time_parameterize` turns the waypoints into a timed trajectory
  within the joint velocity and acceleration limits (ruckig, rest to rest on
  each straight segment, so the executed motion is the path that was checked).

Resolution.  Configurations along a segment are spaced by a *swept
displacement* bound: ``sum_i weights[i] * |dq_i|`` (m), where ``weights[i]``
(m/rad) bounds how far any point of the robot (and held block) moves per
radian of joint ``i`` (see ``PlanningWorld.sweep_radii``).  Between two
checked configurations ``step`` apart no point moves more than ``step/2``
from the nearer one, so a path checked with margin ``d + step/2`` keeps at
least ``d`` clearance everywhere in between.  The skills plan with that
inflated margin and re-check at ``d``, so a re-check failure means the
bound is wrong, not bad luck.

Determinism: for a given ``seed`` the sampler and the smoother's random
choices are reproducible (the smoother uses the global ``random`` and
``numpy.random`` generators; they are seeded for the call and restored
afterwards).  Time limits still cut a search short on a slow machine.

Units: radians, seconds, metres for margins and steps.
"""

from __future__ import annotations

import contextlib
import itertools
import math
import random
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any, cast

import numpy as np
from pybullet_planning.motion_planners.meta import direct_path
from pybullet_planning.motion_planners.rrt_connect import rrt_connect
from pybullet_planning.motion_planners.smoothing import smooth_path

from robots.kinematics import fk, ik_tcp
from skills.base import Failure
from tamp.geometry import Vector, Vectors

if TYPE_CHECKING:  # pragma: no cover
    from tamp.world import Attachment

Config = tuple[float, ...]
CollisionFn = Callable[..., bool]


# --------------------------------------------------------------------------- trajectory


@dataclass(frozen=True, eq=False)
class Trajectory:
    """A timed joint trajectory, ready for a backend.

    ``t`` (N,) s from 0, strictly increasing; ``q`` (N, 6) rad; ``qd`` (N, 6)
    rad/s; ``qdd`` (N, 6) rad/s^2.  ``waypoints`` (M, 6) rad are the corners
    of the checked path it follows.  ``timing`` says how it was timed:
    ``"rest_to_rest"`` (the motion stops at each waypoint and stays on the
    checked segments) or ``"toppra"`` (it moves through blends near the
    corners; the polyline through its samples ``q`` was re-checked, see
    :mod:`skills.timing`); ``timing_stats``: durations (s) of both timings,
    the seconds they took and why toppra was not used, where known.

    How it was checked, for a backend that validates it again before sending
    it (the UR10 backend, :mod:`tamp.backends.ur10`): ``margin`` (m), the
    collision margin the path is certified free at (``None``: not stated, the
    backend uses its own strict default); ``held``, the
    :class:`tamp.world.Attachment` carried (block id, block pose in the TCP
    frame, finger opening), ``None`` for nothing held -- taken literally
    only when ``margin`` is set, otherwise the backend uses its planning
    world's attachment; ``ignore_fixture``: the held block's checks against
    the pickup table and floor were off (the lift out of a pocket).  Set
    them with :meth:`checked_with`.
    """

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    waypoints: np.ndarray | None = None
    margin: float | None = None
    held: Attachment | None = None
    ignore_fixture: bool = False
    timing: str = "rest_to_rest"
    timing_stats: dict[str, Any] = field(default_factory=dict)

    def checked_with(
        self, *, margin: float, held: Attachment | None = None, ignore_fixture: bool = False
    ) -> Trajectory:
        """The same trajectory, saying it was checked at ``margin`` (m) carrying ``held``."""
        return replace(self, margin=float(margin), held=held, ignore_fixture=bool(ignore_fixture))

    def backwards(self) -> Trajectory:
        """The same path backwards in time (rest to rest), with the same check metadata."""
        T = self.t[-1]
        wp = None if self.waypoints is None else self.waypoints[::-1].copy()
        return replace(
            self, t=(T - self.t)[::-1].copy(), q=self.q[::-1].copy(), qd=-self.qd[::-1].copy(),
            qdd=self.qdd[::-1].copy(), waypoints=wp,
        )  # fmt: skip

    @property
    def duration(self) -> float:
        """Length in time (s)."""
        return float(self.t[-1])

    @property
    def start(self) -> np.ndarray:
        """First configuration (rad)."""
        return cast(np.ndarray, self.q[0])

    @property
    def end(self) -> np.ndarray:
        """Last configuration (rad)."""
        return cast(np.ndarray, self.q[-1])

    def sample(self, t: float) -> np.ndarray:
        """Joint positions (rad) at time ``t`` (s), clamped to [0, duration].

        Cubic Hermite interpolation between samples, using the stored velocities.
        """
        q, _ = self.sample_state(t)
        return q

    def sample_state(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Joint positions (rad) and velocities (rad/s) at time ``t`` (s)."""
        t = float(min(max(t, 0.0), self.duration))
        i = int(np.searchsorted(self.t, t, side="right")) - 1
        i = min(max(i, 0), len(self.t) - 2)
        h = float(self.t[i + 1] - self.t[i])
        s = (t - float(self.t[i])) / h
        p0, p1, v0, v1 = self.q[i], self.q[i + 1], self.qd[i] * h, self.qd[i + 1] * h
        s2, s3 = s * s, s * s * s
        q = (2 * s3 - 3 * s2 + 1) * p0 + (s3 - 2 * s2 + s) * v0 + (-2 * s3 + 3 * s2) * p1 + (s3 - s2) * v1
        dq = ((6 * s2 - 6 * s) * p0 + (3 * s2 - 4 * s + 1) * v0 + (-6 * s2 + 6 * s) * p1 + (3 * s2 - 2 * s) * v1) / h
        return q, dq


def certified(margin: float, step: float) -> float:
    """Clearance (m) a path checked at ``margin`` every ``step`` (m of sweep) keeps everywhere.

    Between two checked configurations no point moves more than ``step / 2``
    from the nearer one, so the guarantee is ``margin - step / 2`` (at least 0).
    It is what a skill writes into :attr:`Trajectory.margin`.
    """
    return max(0.0, float(margin) - float(step) / 2.0)


# --------------------------------------------------------------------------- primitives


def path_length(path: Vectors) -> float:
    """Length (rad) of a piecewise-linear joint path: sum of Euclidean segment lengths."""
    return float(sum(math.dist(a, b) for a, b in itertools.pairwise(path)))


def distance_fn(q1: Vector, q2: Vector) -> float:
    """Euclidean joint-space distance (rad): the planner's metric and the smoother's cost."""
    return math.dist(q1, q2)


def make_sample_fn(lower: Vector, upper: Vector, rng: np.random.Generator) -> Callable[[], Config]:
    """Uniform samples (rad) in the box ``[lower, upper]`` from ``rng``."""
    lo = np.asarray(lower, dtype=float)
    span = np.asarray(upper, dtype=float) - lo

    def sample() -> Config:
        return tuple((lo + span * rng.random(len(lo))).tolist())

    return sample


def sweep(q1: Vector, q2: Vector, weights: Vector) -> float:
    """Bound (m) on how far any robot point moves along the straight segment ``q1 -> q2``."""
    return float(sum(w * abs(b - a) for w, a, b in zip(weights, q1, q2, strict=False)))


def make_extend_fn(weights: Vector, step: float) -> Callable[[Vector, Vector], list[Config]]:
    """``extend(q1, q2)``: configurations from ``q1`` (excluded) to ``q2`` (included), ``step`` (m) of sweep apart."""
    w = np.asarray(weights, dtype=float)

    def extend(q1: Vector, q2: Vector) -> list[Config]:
        a = np.asarray(q1, dtype=float)
        d = np.asarray(q2, dtype=float) - a
        n = max(1, math.ceil(float(w @ np.abs(d)) / step))
        out = list(map(tuple, (a + np.outer(np.arange(1, n) / n, d)).tolist())) if n > 1 else []
        out.append(tuple(float(x) for x in q2))
        return out

    return extend


def waypoints(path: Vectors, *, tol: float = 1e-9) -> list[Config]:
    """The corners of a piecewise-linear path: drops repeated and collinear configurations."""
    pts = np.asarray(path, dtype=float)
    if len(pts) <= 2:
        return [tuple(q) for q in pts.tolist()]
    keep = [0]
    for i in range(1, len(pts) - 1):
        a, b, c = pts[keep[-1]], pts[i], pts[i + 1]
        u, v = b - a, c - b
        nu, nv = float(np.linalg.norm(u)), float(np.linalg.norm(v))
        if nu < tol:
            continue
        if nv < tol or float(np.linalg.norm(u / nu - v / nv)) > 1e-7:
            keep.append(i)
    keep.append(len(pts) - 1)
    return [tuple(q) for q in pts[keep].tolist()]


def _bisect_order(n: int) -> Iterator[int]:
    """Indices 0..n-1, middle first, then the middles of the halves (finds collisions early)."""
    todo = [(0, n - 1)]
    while todo:
        lo, hi = todo.pop(0)
        if lo > hi:
            continue
        mid = (lo + hi) // 2
        yield mid
        todo.append((lo, mid - 1))
        todo.append((mid + 1, hi))


def first_collision(
    path: Vectors, collision_fn: CollisionFn, *, weights: Vector, step: float
) -> tuple[int, Config] | None:
    """Check a piecewise-linear path at ``step`` (m of sweep); ``(segment, q)`` of a collision, or ``None``.

    Every waypoint and every interpolated configuration is checked.
    """
    extend = make_extend_fn(weights, step)
    if collision_fn(tuple(path[0])):
        return 0, tuple(path[0])
    for i, (a, b) in enumerate(itertools.pairwise(path)):
        qs = extend(a, b)
        for k in _bisect_order(len(qs)):
            if collision_fn(qs[k]):
                return i, qs[k]
    return None


def certify_path(
    path: Vectors,
    clearance_fn: Callable[..., float],
    *,
    weights: Vector,
    d_min: float,
    fine_step: float,
) -> tuple[int, Config] | None:
    """Re-check a path with its clearance: ``(segment, q)`` of a configuration closer than ``d_min``, or ``None``.

    ``clearance_fn(q, stop_below=...) -> float`` (m) is the smallest distance
    at ``q`` (capped).  Along each segment the next configuration is at most
    ``fine_step`` (m of sweep) on, or farther where the measured clearance
    ``c`` allows: no point moves more than ``c - d_min + fine_step / 2``
    before the next check, so every configuration in between keeps at least
    ``d_min - fine_step / 2``, the guarantee of checking every ``fine_step``.
    """
    w = [float(x) for x in weights]
    for i, (a, b) in enumerate(itertools.pairwise(path)):
        a = [float(x) for x in a]
        b = [float(x) for x in b]
        total = sweep(a, b, w)
        s = 0.0
        while True:
            f = min(s / total, 1.0) if total > 0 else 1.0
            q = tuple(x + f * (y - x) for x, y in zip(a, b, strict=False))
            c = clearance_fn(q, stop_below=d_min)
            if c < d_min:
                return i, q
            if f >= 1.0:
                break
            s = min(s + max(fine_step, c - d_min + fine_step / 2), total)
    if len(path) == 1:
        q = tuple(float(x) for x in path[0])
        return (0, q) if clearance_fn(q, stop_below=d_min) < d_min else None
    return None


@contextlib.contextmanager
def seeded_global_rngs(seed: int) -> Iterator[None]:
    """Seed ``random`` and ``numpy.random`` for a block, then restore their states."""
    py_state, np_state = random.getstate(), np.random.get_state()
    random.seed(seed)
    np.random.seed(seed % (2**32))
    try:
        yield
    finally:
        random.setstate(py_state)
        np.random.set_state(np_state)


class _Counter:
    """Wraps a collision function and counts its calls."""

    def __init__(self, fn: CollisionFn) -> None:
        self.fn = fn
        self.n = 0

    def __call__(self, q: Vector, **_: object) -> bool:
        self.n += 1
        return self.fn(q)


# --------------------------------------------------------------------------- planning


@dataclass(frozen=True)
class PlannerSettings:
    """Limits and resolutions of one motion query.

    ``step`` (m): swept displacement between configurations checked while
    planning and smoothing.  ``fine_step`` (m): the re-check's resolution.
    ``max_iterations``: RRT-connect iterations per attempt; ``restarts``:
    further attempts (new random seed) after the first; ``time_limit`` (s):
    for planning, all attempts together.  ``tree_frequency``: keep every
    n-th configuration of an extension as a tree node (the others lie on the
    same checked straight line).  ``smooth_iterations`` and ``smooth_time``
    (s) bound the shortcut smoother; ``waypoint_cost`` (rad) is what it
    charges per segment on top of the length (the motion stops at each
    corner, so fewer corners make it faster).  ``span_pad`` (rad): the sampling box is
    the joint limits cut to [min(start, goal) - pad, max(start, goal) + pad].
    ``rrt=False`` stops after the straight line and the via points (a cheap
    first pass over many goals); ``direct=False`` skips the straight line
    (to benchmark RRT-connect itself).

    ``algorithm`` (a key of :data:`PLANNERS`) is what runs when the straight
    line is blocked: ``"rrt_connect"`` (the default: the via points, else
    RRT-connect's first path) or ``"rrt_star"`` (the same first path, via
    points' or RRT-connect's, then :func:`rrt_star` from it, also with
    ``rrt=False``: anytime, it spends ``optimize_time`` s, or
    ``max_iterations`` iterations, looking for a shorter path, on top of
    ``time_limit``; ``star_range`` (rad) is the longest edge it grows toward
    a sample).  Every algorithm plans with the same collision function, and
    its path is smoothed, re-checked and timed the same way.

    ``timing``: how the skills time a free-space motion with several
    segments, ``"rest_to_rest"`` (ruckig, stopping at each waypoint) or
    ``"toppra"`` (time-optimal through the via points, re-checked, rest to
    rest where that fails; :mod:`skills.timing`).
    """

    step: float = 0.01
    fine_step: float = 0.004
    max_iterations: int = 1500
    restarts: int = 3
    time_limit: float = 2.0
    tree_frequency: int = 4
    smooth_iterations: int = 40
    smooth_time: float = 0.2
    waypoint_cost: float = 0.1
    span_pad: float = math.pi
    rrt: bool = True
    direct: bool = True
    algorithm: str = "rrt_connect"
    optimize_time: float = 1.0
    star_range: float = 0.5
    timing: str = "rest_to_rest"

    def __post_init__(self) -> None:
        if self.algorithm not in PLANNERS:
            raise ValueError(f"unknown planner {self.algorithm!r}; choose one of {', '.join(PLANNERS)}")
        if self.timing not in ("rest_to_rest", "toppra"):
            raise ValueError(f"unknown timing {self.timing!r}; use rest_to_rest or toppra")


PLANNERS: dict[str, str] = {
    "rrt_connect": "pybullet-planning's RRT-connect: the first path it finds (feasible, not optimal), then shortcuts",
    "rrt_star": "the same first path, then RRT* from it for optimize_time s (k-nearest, informed sampling; "
    "asymptotically optimal in path length), then shortcuts",
}
"""The search stages :func:`plan_joint_path` can run after the straight line and the via points fail."""

DEFAULT_SETTINGS = PlannerSettings()
"""The planner settings the skills use unless given others."""


@dataclass(frozen=True, eq=False)
class PathResult:
    """A planned joint path, or why there is none.

    ``path``: waypoints (K, 6) rad (start first, goal last) or ``None``;
    ``failure``/``reason`` when ``path`` is ``None``; ``stats``: seconds,
    collision checks, lengths (rad), whether the straight line worked, ...
    """

    path: np.ndarray | None
    failure: Failure | None = None
    reason: str = ""
    stats: dict[str, Any] = field(default_factory=dict)

    @property
    def success(self) -> bool:
        return self.path is not None


def sampling_bounds(
    q_start: Vector, q_goal: Vector, lower: Vector, upper: Vector, pad: float
) -> tuple[np.ndarray, np.ndarray]:
    """The box (rad) RRT-connect samples in: the joint limits cut to the start-goal span plus ``pad``."""
    qs, qg = np.asarray(q_start, dtype=float), np.asarray(q_goal, dtype=float)
    lo = np.maximum(np.asarray(lower, dtype=float), np.minimum(qs, qg) - pad)
    hi = np.minimum(np.asarray(upper, dtype=float), np.maximum(qs, qg) + pad)
    return lo, hi


@dataclass
class StarStats:
    """What one :func:`rrt_star` run did: iterations, tree nodes, rewires, when it first had a path and at what cost."""

    iterations: int = 0
    nodes: int = 1
    rewires: int = 0
    first_solution_s: float | None = None
    first_cost: float | None = None
    cost: float | None = None


def _ellipsoid_sampler(start: np.ndarray, goal: np.ndarray, rng: np.random.Generator) -> Callable[[float], np.ndarray]:
    """``sample(c_best)``: uniform in the prolate hyperspheroid of points ``x`` with ``|x-start|+|x-goal| <= c_best``.

    Informed RRT* (Gammell et al. 2014): only those points can shorten a path
    of length ``c_best`` (rad).
    """
    d = len(start)
    c_min = float(np.linalg.norm(goal - start))
    centre = (start + goal) / 2
    if c_min < 1e-12:
        rot = np.eye(d)
    else:
        a1 = (goal - start) / c_min
        u, _, vt = np.linalg.svd(np.outer(a1, np.eye(d)[0]))
        fix = np.ones(d)
        fix[-1] = np.linalg.det(u) * np.linalg.det(vt)
        rot = u @ np.diag(fix) @ vt

    def sample(c_best: float) -> np.ndarray:
        r_other = math.sqrt(max(c_best**2 - c_min**2, 0.0)) / 2
        radii = np.full(d, r_other)
        radii[0] = c_best / 2
        g = rng.standard_normal(d)
        ball = g / max(float(np.linalg.norm(g)), 1e-12) * rng.random() ** (1.0 / d)
        return cast(np.ndarray, rot @ (radii * ball) + centre)

    return sample


def rrt_star(
    start: Vector,
    goal: Vector,
    extend_fn: Callable[[Vector, Vector], list[Config]],
    collision_fn: CollisionFn,
    *,
    lower: Vector,
    upper: Vector,
    rng: np.random.Generator,
    max_time: float,
    optimize_time: float,
    max_iterations: int,
    step: float = 0.5,
    goal_bias: float = 0.05,
    informed: bool = True,
    init_path: Sequence[Vector] | None = None,
    stats: StarStats | None = None,
) -> list[Config] | None:
    """RRT* (Karaman and Frazzoli 2011, k-nearest form) from ``start`` to ``goal`` (rad); the tree's path or ``None``.

    A function of callables like pybullet-planning's planners (``extend_fn``
    gives the configurations of a straight edge, ``collision_fn`` the
    planning check).  Distance and cost are Euclidean joint-space length
    (rad), the metric of :func:`distance_fn` and the smoother.  Each
    iteration samples in the box ``[lower, upper]`` (the goal with
    probability ``goal_bias`` until it is in the tree; once a path exists,
    with ``informed``, only in the ellipsoid of points that can shorten it),
    grows the nearest node at most ``step`` rad toward the sample, gives the
    new node the cheapest free parent among its ``k = ceil(e (1 + 1/d) ln n)``
    nearest nodes and re-parents those of them it makes cheaper (at any
    distance: capping the neighbours at ``step`` made each iteration cheaper
    but, on the transport benchmark's 6-DoF queries, left the seed path
    unimproved in all four blocked queries).  A new
    node within ``step`` of the goal tries the goal directly.  ``init_path``
    (a free path from ``start`` to ``goal``, e.g. RRT-connect's, checked
    with ``collision_fn``) starts the tree as a chain of nodes at most
    ``step`` apart, so the search begins with that path's length and only
    looks for shorter ones; the result is never longer.  Anytime:
    it stops ``optimize_time`` s after the start once it has a path, at
    ``max_time`` s in any case, or after ``max_iterations`` iterations.

    pybullet-planning 0.6.1's own ``rrt_star`` is not used: its neighbours
    are a one-shot ``filter`` iterator, so its rewiring loop never runs
    and it is not asymptotically optimal.
    """
    t0 = time.perf_counter()
    st = stats if stats is not None else StarStats()
    qs, qg = np.asarray(start, dtype=float), np.asarray(goal, dtype=float)
    lo, hi = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
    d = len(qs)
    if collision_fn(tuple(qs.tolist())) or collision_fn(tuple(qg.tolist())):
        return None
    k_rrg = math.e * (1.0 + 1.0 / d)
    cap = 1024
    X = np.empty((cap, d))
    cost = np.empty(cap)
    parent = np.full(cap, -1, dtype=int)
    children: list[set[int]] = [set()]
    X[0], cost[0], n = qs, 0.0, 1
    goal_i = -1
    ellipse = _ellipsoid_sampler(qs, qg, rng)

    def free(a: np.ndarray, b: np.ndarray) -> bool:
        qs_ = extend_fn(tuple(a.tolist()), tuple(b.tolist()))
        return not any(collision_fn(qs_[k]) for k in _bisect_order(len(qs_)))

    def add(x: np.ndarray, par: int, c: float) -> int:
        nonlocal X, cost, parent, n
        if n == len(X):
            X = np.vstack([X, np.empty_like(X)])
            cost = np.concatenate([cost, np.empty_like(cost)])
            parent = np.concatenate([parent, np.full(len(parent), -1, dtype=int)])
        X[n], cost[n], parent[n] = x, c, par
        children.append(set())
        children[par].add(n)
        n += 1
        return n - 1

    def reparent(j: int, new_par: int, c: float) -> None:
        children[int(parent[j])].discard(j)
        parent[j] = new_par
        children[new_par].add(j)
        delta = c - cost[j]
        todo = [j]
        while todo:
            i = todo.pop()
            cost[i] += delta
            todo.extend(children[i])

    def sample() -> np.ndarray:
        if goal_i >= 0 and informed:
            for _ in range(20):
                x = ellipse(float(cost[goal_i]))
                if np.all(x >= lo) and np.all(x <= hi):
                    return x
        return cast(np.ndarray, lo + (hi - lo) * rng.random(d))

    if init_path is not None:
        pts = np.asarray(init_path, dtype=float)
        pts[0], pts[-1] = qs, qg
        last = 0
        for a, b in itertools.pairwise(pts):
            m = max(1, math.ceil(float(np.linalg.norm(b - a)) / step))
            for f in np.arange(1, m + 1) / m:
                x = b.copy() if f == 1.0 else a + f * (b - a)
                last = add(x, last, float(cost[last]) + float(np.linalg.norm(x - X[last])))
        goal_i = last
        st.first_solution_s, st.first_cost = 0.0, float(cost[goal_i])

    while st.iterations < max_iterations:
        elapsed = time.perf_counter() - t0
        if elapsed >= max_time or (goal_i >= 0 and elapsed >= optimize_time):
            break
        st.iterations += 1
        to_goal = goal_i < 0 and rng.random() < goal_bias
        s = qg if to_goal else sample()
        dist = np.linalg.norm(X[:n] - s, axis=1)
        i_near = int(np.argmin(dist))
        if dist[i_near] < 1e-9:
            continue
        x_new = s if dist[i_near] <= step else X[i_near] + (s - X[i_near]) * (step / dist[i_near])
        is_goal = goal_i < 0 and bool(np.allclose(x_new, qg, atol=1e-12))
        if not free(X[i_near], x_new):
            continue
        d_new = np.linalg.norm(X[:n] - x_new, axis=1)
        k = min(n, math.ceil(k_rrg * math.log(n + 1)))
        near = np.argpartition(d_new, k - 1)[:k] if k < n else np.arange(n)
        best_j, best_c = i_near, float(cost[i_near] + d_new[i_near])
        for j in sorted((int(j) for j in near), key=lambda j: float(cost[j] + d_new[j])):
            c = float(cost[j] + d_new[j])
            if c >= best_c - 1e-12:
                break
            if free(X[j], x_new):
                best_j, best_c = j, c
                break
        new = add(x_new, best_j, best_c)
        if is_goal:
            goal_i = new
        for j in (int(j) for j in near):
            if j in (best_j, 0):
                continue
            c = best_c + float(d_new[j])
            if c < cost[j] - 1e-12 and free(x_new, X[j]):
                reparent(j, new, c)
                st.rewires += 1
        if goal_i < 0 and not is_goal:
            dg = float(np.linalg.norm(qg - x_new))
            if dg <= step and free(x_new, qg):
                goal_i = add(qg.copy(), new, best_c + dg)
        if goal_i >= 0 and st.first_solution_s is None:
            st.first_solution_s = time.perf_counter() - t0
            st.first_cost = float(cost[goal_i])
    st.nodes = n
    if goal_i < 0:
        return None
    st.cost = float(cost[goal_i])
    out = []
    i = goal_i
    while i >= 0:
        out.append(tuple(float(x) for x in X[i]))
        i = int(parent[i])
    out.reverse()
    out[0], out[-1] = tuple(float(x) for x in qs), tuple(float(x) for x in qg)
    return out


def _limits_problem(q: Vector, lower: Vector, upper: Vector) -> str:
    for j, (x, lo, hi) in enumerate(zip(q, lower, upper, strict=False)):
        if not lo - 1e-9 <= x <= hi + 1e-9:
            return f"joint {j} at {x:.3f} rad is outside [{lo:.3f}, {hi:.3f}]"
    return ""


def plan_joint_path(
    q_start: Vector,
    q_goal: Vector,
    collision_fn: CollisionFn,
    *,
    lower: Vector,
    upper: Vector,
    weights: Vector,
    settings: PlannerSettings = DEFAULT_SETTINGS,
    seed: int = 0,
    describe: Callable[[Vector], str] | None = None,
    via: Sequence[Vectors] = (),
) -> PathResult:
    """A collision-free joint path from ``q_start`` to ``q_goal`` (rad), unsmoothed.

    Tries the straight line first (pybullet-planning's ``direct_path``), then
    each of the ``via`` waypoint lists as straight lines through them (e.g.
    up out of a pocket, across, down), then
    pybullet-planning's ``rrt_connect`` with ``settings.max_iterations`` per
    attempt and ``1 + settings.restarts`` attempts, all within
    ``settings.time_limit`` seconds.  ``collision_fn(q) -> bool`` is the
    planning check (with its margin); ``describe(q)`` may explain a
    collision for the failure reason.  Failure codes: ``OUT_OF_LIMITS``,
    ``START_IN_COLLISION``, ``GOAL_IN_COLLISION``, ``NO_PATH``.
    """
    t0 = time.perf_counter()
    qs = tuple(float(x) for x in q_start)
    qg = tuple(float(x) for x in q_goal)
    cf = _Counter(collision_fn)
    stats: dict[str, Any] = {"direct": False, "via": 0, "attempts": 0, "checks": 0}

    def done(path: list | None, failure: Failure | None = None, reason: str = "") -> PathResult:
        stats["checks"] = cf.n
        stats["plan_s"] = time.perf_counter() - t0
        arr = None if path is None else np.array(path, dtype=float)
        if arr is not None:
            stats["raw_len_rad"] = path_length(arr)
        return PathResult(arr, failure, reason, stats)

    for name, q in (("start", qs), ("goal", qg)):
        why = _limits_problem(q, lower, upper)
        if why:
            return done(None, Failure.OUT_OF_LIMITS, f"{name} configuration breaks the joint limits: {why}")
    if cf(qs):
        extra = f": {describe(qs)}" if describe else ""
        return done(None, Failure.START_IN_COLLISION, f"start configuration is in collision{extra}")
    if cf(qg):
        extra = f": {describe(qg)}" if describe else ""
        return done(None, Failure.GOAL_IN_COLLISION, f"goal configuration is in collision{extra}")
    extend = make_extend_fn(weights, settings.step)
    path = direct_path(qs, qg, extend, cf) if settings.direct else None
    if path is not None:
        stats["direct"] = True
        return done([qs, qg])
    for i, pts in enumerate(via):
        wps = [qs, *[tuple(float(x) for x in v) for v in pts], qg]
        if any(_limits_problem(v, lower, upper) for v in wps[1:-1]):
            continue
        if all(direct_path(a, b, extend, cf) is not None for a, b in itertools.pairwise(wps)):
            stats["via"] = i + 1
            if settings.algorithm == "rrt_star":
                lo, hi = sampling_bounds(qs, qg, lower, upper, settings.span_pad)
                stats["seed_len_rad"] = path_length(wps)
                return done(_refine_rrt_star(wps, cf, extend, lo, hi, settings, seed, stats))
            return done(wps)
    if not settings.rrt:
        return done(
            None, Failure.NO_PATH, "neither the straight line nor the via points are free (RRT-connect not run)"
        )
    lo, hi = sampling_bounds(qs, qg, lower, upper, settings.span_pad)
    for attempt in range(settings.restarts + 1):
        remaining = settings.time_limit - (time.perf_counter() - t0)
        if remaining <= 0:
            break
        stats["attempts"] = attempt + 1
        sample = make_sample_fn(lo, hi, np.random.default_rng([seed, attempt]))
        path = rrt_connect(
            qs,
            qg,
            distance_fn,
            sample,
            extend,
            cf,
            max_iterations=settings.max_iterations,
            max_time=remaining,
            tree_frequency=settings.tree_frequency,
        )
        if path is not None:
            found = waypoints([qs, *[tuple(q) for q in path[1:-1]], qg])
            if settings.algorithm == "rrt_star":
                stats["seed_len_rad"] = path_length(found)
                found = _refine_rrt_star(found, cf, extend, lo, hi, settings, seed, stats)
            return done(found)
    elapsed = time.perf_counter() - t0
    return done(
        None,
        Failure.NO_PATH,
        f"no collision-free path within {stats['attempts']} attempt(s) of {settings.max_iterations} "
        f"RRT-connect iterations ({elapsed:.2f} s of a {settings.time_limit:.2f} s limit)",
    )


def _refine_rrt_star(
    found: list[Config],
    cf: CollisionFn,
    extend: Callable[[Vector, Vector], list[Config]],
    lo: np.ndarray,
    hi: np.ndarray,
    settings: PlannerSettings,
    seed: int,
    stats: dict[str, Any],
) -> list[Config]:
    """The ``rrt_star`` stage after a first path (the via points' or RRT-connect's): shortcut it, then RRT* from it.

    The shortcut path (checked with ``cf``) is the tree's first path, so the
    informed sampling starts at its length; :func:`rrt_star` improves on it
    for ``settings.optimize_time`` s (on top of the time the first path
    took) and returns the tree's best path, never a longer one than the seed.
    """
    memo = _memoized(extend)
    seed_path = _shortcut(found, memo, cf, settings, seed)
    st = StarStats()
    path = rrt_star(
        found[0], found[-1], memo, cf, lower=lo, upper=hi, rng=np.random.default_rng([seed, 1]),
        max_time=settings.optimize_time, optimize_time=settings.optimize_time,
        max_iterations=settings.max_iterations, step=settings.star_range, init_path=seed_path, stats=st,
    )  # fmt: skip
    stats.update(
        star_iterations=st.iterations, star_nodes=st.nodes, star_rewires=st.rewires,
        star_seed_cost_rad=st.first_cost, star_cost_rad=st.cost,
    )  # fmt: skip
    return waypoints(path) if path is not None else seed_path


def _shortcut(
    raw: list[Config], extend: Callable[..., list[Config]], cf: CollisionFn, settings: PlannerSettings, seed: int
) -> list[Config]:
    """Greedy vertex reduction, then pybullet-planning's random shortcuts, all checked with ``cf``."""
    if len(raw) <= 2 or settings.smooth_iterations <= 0:
        return list(raw)
    reduced = reduce_vertices(raw, extend, cf)
    with seeded_global_rngs(seed):
        smoothed = smooth_path(
            reduced,
            extend,
            cf,
            distance_fn=distance_fn,
            cost_fn=_segment_cost(settings.waypoint_cost),
            max_smooth_iterations=settings.smooth_iterations,
            max_time=settings.smooth_time,
        )
    out = [tuple(float(x) for x in q) for q in smoothed]
    return [raw[0], *out[1:-1], raw[-1]]  # smooth_path keeps the ends; make sure


@dataclass(frozen=True, eq=False)
class SmoothResult:
    """A smoothed, re-checked path; ``revalidation_failed`` when the smoothed one failed the re-check."""

    path: np.ndarray | None
    revalidation_failed: bool
    stats: dict[str, Any]


def smooth_and_check(
    path: np.ndarray,
    collision_fn: CollisionFn,
    check_fn: CollisionFn,
    *,
    weights: Vector,
    settings: PlannerSettings = DEFAULT_SETTINGS,
    seed: int = 0,
    clearance_fn: Callable[..., float] | None = None,
    d_min: float | None = None,
) -> SmoothResult:
    """Shortcut-smooth ``path`` and re-check it at ``settings.fine_step``.

    ``collision_fn`` (the planning check) guards the shortcuts, which are
    checked at ``settings.step``; ``check_fn`` (the check at the real margin)
    re-checks every configuration of the smoothed path at the fine
    resolution.  With ``clearance_fn`` and ``d_min`` the re-check is
    :func:`certify_path` instead: the same guarantee, with fewer checks far
    from obstacles.  If the smoothed path fails, the unsmoothed ``path`` is
    re-checked the same way and returned instead; if that fails too,
    ``path`` is ``None``.
    """
    t0 = time.perf_counter()
    cf = _Counter(collision_fn)
    extend = _memoized(make_extend_fn(weights, settings.step))
    raw = [tuple(float(x) for x in q) for q in path]
    stats: dict[str, Any] = {}
    smoothed = _shortcut(raw, extend, cf, settings, seed)
    t1 = time.perf_counter()
    ck = _Counter(check_fn)
    n_clear = [0]
    if clearance_fn is not None and d_min is not None:

        def counted(q: Config, stop_below: float = -math.inf) -> float:
            n_clear[0] += 1
            return clearance_fn(q, stop_below=stop_below)

        def bad_at(p_: list[Config]) -> object:
            return certify_path(p_, counted, weights=weights, d_min=d_min, fine_step=settings.fine_step)
    else:

        def bad_at(p_: list[Config]) -> object:
            return first_collision(p_, ck, weights=weights, step=settings.fine_step)

    failed = bad_at(smoothed) is not None
    out: list[Config] | None = smoothed
    if failed:
        out = raw if bad_at(raw) is None else None
    t2 = time.perf_counter()
    stats.update(
        smooth_s=t1 - t0,
        recheck_s=t2 - t1,
        smooth_checks=cf.n,
        recheck_checks=ck.n + n_clear[0],
        smoothed_len_rad=path_length(smoothed),
        waypoints=len(smoothed),
    )
    return SmoothResult(None if out is None else np.array(out, dtype=float), failed, stats)


@dataclass(frozen=True, eq=False)
class MotionResult:
    """A planned, smoothed and re-checked motion; see :func:`plan_motion`."""

    path: np.ndarray | None
    failure: Failure | None
    reason: str
    stats: dict[str, Any]

    @property
    def success(self) -> bool:
        return self.path is not None


def plan_motion(
    q_start: Vector,
    q_goal: Vector,
    collision_fn: CollisionFn,
    check_fn: CollisionFn,
    *,
    lower: Vector,
    upper: Vector,
    weights: Vector,
    settings: PlannerSettings = DEFAULT_SETTINGS,
    seed: int = 0,
    describe: Callable[[Vector], str] | None = None,
    clearance_fn: Callable[..., float] | None = None,
    d_min: float | None = None,
    via: Sequence[Vectors] = (),
) -> MotionResult:
    """Plan (:func:`plan_joint_path`), smooth and re-check (:func:`smooth_and_check`).

    ``clearance_fn`` and ``d_min`` switch the re-check to :func:`certify_path`.

    A path whose re-check fails is planned again with the next seed while
    time is left.  ``stats`` adds up both stages; ``total_s`` is the whole
    query (planning, smoothing and re-check).
    """
    t0 = time.perf_counter()
    stats: dict[str, Any] = {"revalidation_failures": 0}
    for k in range(settings.restarts + 1):
        left = settings.time_limit - (time.perf_counter() - t0)
        s = settings if k == 0 else _with_time(settings, max(left, 0.0))
        pr = plan_joint_path(
            q_start,
            q_goal,
            collision_fn,
            lower=lower,
            upper=upper,
            weights=weights,
            settings=s,
            seed=seed + 7919 * k,
            describe=describe,
            via=via,
        )
        _add(stats, pr.stats)
        if pr.path is None:
            stats["total_s"] = time.perf_counter() - t0
            return MotionResult(None, pr.failure, pr.reason, stats)
        sr = smooth_and_check(
            pr.path,
            collision_fn,
            check_fn,
            weights=weights,
            settings=settings,
            seed=seed + k,
            clearance_fn=clearance_fn,
            d_min=d_min,
        )
        _add(stats, sr.stats)
        stats["revalidation_failures"] += int(sr.revalidation_failed)
        if sr.path is not None:
            stats["total_s"] = time.perf_counter() - t0
            stats["len_rad"] = path_length(sr.path)
            return MotionResult(sr.path, None, "", stats)
        if time.perf_counter() - t0 >= settings.time_limit:
            break
    stats["total_s"] = time.perf_counter() - t0
    return MotionResult(
        None,
        Failure.REVALIDATION,
        "every planned path failed the fine-resolution re-check; the sweep bound (weights) is too small",
        stats,
    )


def reduce_vertices(
    path: Sequence[Config],
    extend: Callable[[Vector, Vector], list[Config]],
    collision_fn: CollisionFn,
) -> list[Config]:
    """Greedy shortcut through waypoints: from each kept waypoint, straight to the farthest one that is free.

    A deterministic first pass before pybullet-planning's random shortcuts
    (``smooth_path`` picks points inside segments, so it rarely lands on
    the one line that drops a whole detour).  Segments are checked with
    ``collision_fn`` at ``extend``'s resolution.
    """
    pts = list(path)
    out = [pts[0]]
    i = 0
    while i < len(pts) - 1:
        j = len(pts) - 1
        while j > i + 1 and direct_path(pts[i], pts[j], extend, collision_fn) is None:
            j -= 1
        out.append(pts[j])
        i = j
    return out


def _memoized(extend: Callable[[Vector, Vector], list[Config]]) -> Callable[..., list[Config]]:
    """``extend`` with a cache: the smoother re-extends every unchanged segment on each iteration."""
    cache: dict[tuple[Config, Config], list[Config]] = {}

    def cached(q1: Vector, q2: Vector) -> list[Config]:
        key = (tuple(q1), tuple(q2))
        out = cache.get(key)
        if out is None:
            out = cache[key] = extend(q1, q2)
        return out

    return cached


def _segment_cost(per_segment: float) -> Callable[[Vector, Vector], float]:
    """Smoother cost of a segment: its length (rad) plus ``per_segment`` (rad).

    The timed motion stops at every waypoint, so a shortcut that saves a
    little length but adds corners makes the motion slower; the constant
    charges each corner.
    """

    def cost(q1: Vector, q2: Vector) -> float:
        return math.dist(q1, q2) + per_segment

    return cost


def _with_time(s: PlannerSettings, t: float) -> PlannerSettings:
    from dataclasses import replace

    return replace(s, time_limit=t)


def _add(acc: dict[str, Any], new: dict[str, Any]) -> None:
    for k, v in new.items():
        if isinstance(v, bool):
            acc[k] = acc.get(k, False) or v
        elif isinstance(v, (int, float)) and k in acc and k not in ("raw_len_rad", "smoothed_len_rad", "waypoints"):
            acc[k] = acc[k] + v
        else:
            acc[k] = v


def raised(q: Vector, dz: float, T_flange_tcp: np.ndarray, *, max_joint_step: float = 1.0) -> np.ndarray | None:
    """The configuration (rad) with the TCP ``dz`` (m) higher in the world, same orientation,
    on the IK branch nearest ``q``; ``None`` if out of reach or only on a far branch.

    A candidate via point for :func:`plan_joint_path`: up out of a pocket or
    away from a structure before moving across.
    """
    q = np.asarray(q, dtype=float)
    T = fk(q) @ T_flange_tcp
    T[2, 3] += dz
    sol = ik_tcp(T, T_flange_tcp, seed=q).nearest(q)
    if sol is None or float(np.max(np.abs(sol - q))) > max_joint_step:
        return None
    return sol


def via_candidates(q_start: Vector, q_goal: Vector, dz: float, T_flange_tcp: np.ndarray) -> list[list[np.ndarray]]:
    """Via-point lists to try before RRT-connect: up from the start, up over the goal, both."""
    a = raised(q_start, dz, T_flange_tcp)
    b = raised(q_goal, dz, T_flange_tcp)
    out: list[list[np.ndarray]] = []
    if a is not None:
        out.append([a])
    if b is not None:
        out.append([b])
    if a is not None and b is not None:
        out.append([a, b])
    return out


# --------------------------------------------------------------------------- timing


def time_parameterize(
    path: Vectors,
    vel_max: Vector,
    acc_max: Vector,
    *,
    dt: float = 0.008,
    jerk_max: Vector | None = None,
) -> Trajectory:
    """Time a piecewise-linear joint path within velocity and acceleration limits.

    Each straight segment is a time-optimal rest-to-rest motion computed by
    ruckig with phase synchronization, so every joint moves in proportion
    and the robot stays on the checked segment; the motion stops at each
    waypoint (smoothed paths have few).  ``vel_max`` (rad/s), ``acc_max``
    (rad/s^2), ``jerk_max`` (rad/s^3, ``None``: unlimited); samples every
    ``dt`` s plus the exact end.  Raises ``ValueError`` for a bad path.
    """
    from ruckig import InputParameter, Result, Ruckig, Synchronization
    from ruckig import Trajectory as RuckigTrajectory

    pts = np.asarray(path, dtype=float)
    if pts.ndim != 2 or len(pts) < 1:
        raise ValueError(f"path must be (K, dof) with K >= 1, got shape {pts.shape}")
    dof = pts.shape[1]
    keep = [pts[0]]
    for q in pts[1:]:
        if np.max(np.abs(q - keep[-1])) > 1e-12:
            keep.append(q)
    pts = np.array(keep)
    segments: list[tuple[float, Any]] = []
    otg = Ruckig(dof)
    t_start = 0.0
    for a, b in itertools.pairwise(pts):
        inp = InputParameter(dof)
        inp.current_position = a.tolist()
        inp.target_position = b.tolist()
        inp.current_velocity = [0.0] * dof
        inp.current_acceleration = [0.0] * dof
        inp.target_velocity = [0.0] * dof
        inp.target_acceleration = [0.0] * dof
        inp.max_velocity = [float(v) for v in vel_max]
        inp.max_acceleration = [float(v) for v in acc_max]
        inp.max_jerk = [math.inf] * dof if jerk_max is None else [float(v) for v in jerk_max]
        inp.synchronization = Synchronization.Phase
        traj = RuckigTrajectory(dof)
        res = otg.calculate(inp, traj)
        if res not in (Result.Working, Result.Finished):
            raise ValueError(f"ruckig could not time the segment {a.round(3)} -> {b.round(3)}: {res}")
        segments.append((t_start, traj))
        t_start += traj.duration
    total = t_start
    if not segments:
        q = np.vstack([pts[0], pts[0]])
        z = np.zeros_like(q)
        return Trajectory(np.array([0.0, dt]), q, z, z.copy(), pts.copy())
    n = math.floor(total / dt + 1e-9)
    times = [k * dt for k in range(n + 1)]
    if total - times[-1] > 1e-9:
        times.append(total)
    else:
        times[-1] = total
    T, Q, QD, QDD = [], [], [], []
    si = 0
    for t in times:
        while si + 1 < len(segments) and t >= segments[si + 1][0]:
            si += 1
        t0, traj = segments[si]
        q, qd, qdd = traj.at_time(min(t - t0, traj.duration))
        T.append(t)
        Q.append(q)
        QD.append(qd)
        QDD.append(qdd)
    Q_arr = np.array(Q)
    Q_arr[-1] = pts[-1]
    return Trajectory(np.array(T), Q_arr, np.array(QD), np.array(QDD), pts.copy())
