"""Joint-space planning, smoothing, re-checks and time scaling (skills.motion), and the
planning world's collision checks (tamp.world)."""

from __future__ import annotations

import itertools
import math
import time

import numpy as np
import pybullet as p
import pytest

from robots.models import UR10
from skills.base import Failure
from skills.motion import (
    PlannerSettings,
    StarStats,
    Trajectory,
    _ellipsoid_sampler,
    certify_path,
    first_collision,
    make_extend_fn,
    path_length,
    plan_joint_path,
    plan_motion,
    rrt_star,
    smooth_and_check,
    sweep,
    time_parameterize,
)
from tamp.spec import parse_spec
from tamp.world import HOME_Q, Attachment, BuildState, PlanningWorld

LOWER = np.full(6, -math.pi)
UPPER = np.full(6, math.pi)
W = np.ones(6)  # toy problems: 1 m of "sweep" per radian


# --------------------------------------------------------------------------- a toy configuration space


def wall_collision(q, **_) -> bool:
    """A wall at q0 in [-0.3, 0.3] with a gap at q1 in [1.5, 2.5]."""
    return abs(q[0]) < 0.3 and not (1.5 < q[1] < 2.5)


def wall_clearance(q, stop_below: float = -math.inf) -> float:
    """Distance (in the sweep metric, W = 1) from the toy wall, capped at 0.5."""
    dx = abs(q[0]) - 0.3
    if dx >= 0:
        return min(dx, 0.5)
    gap = min(q[1] - 1.5, 2.5 - q[1])
    return min(gap, 0.5) if gap > 0 else -1.0


START = (-1.0, 0.0, 0.0, 0.0, 0.0, 0.0)
GOAL = (1.0, 0.0, 0.0, 0.0, 0.0, 0.0)
FAST = PlannerSettings(step=0.02, fine_step=0.01, time_limit=5.0, smooth_time=5.0)  # limits never hit: deterministic


def test_extend_fn_spacing_and_ends():
    ext = make_extend_fn([2.0, 1.0, 0.5, 0.1, 0.1, 0.1], 0.01)
    a, b = (0.0,) * 6, (0.3, -0.2, 0.1, 0.5, 0.0, 0.0)
    pts = ext(a, b)
    assert pts[-1] == b
    prev = a
    for q in pts:
        assert sweep(prev, q, [2.0, 1.0, 0.5, 0.1, 0.1, 0.1]) <= 0.01 + 1e-12
        prev = q
    assert ext(a, a) == [a]


def test_direct_path_first():
    res = plan_joint_path(
        START, (-0.8,) + (0.2,) * 5, wall_collision, lower=LOWER, upper=UPPER, weights=W, settings=FAST
    )
    assert res.success and res.stats["direct"] and len(res.path) == 2
    assert res.stats["attempts"] == 0


def test_rrt_connect_finds_the_gap_and_path_is_free():
    res = plan_joint_path(START, GOAL, wall_collision, lower=LOWER, upper=UPPER, weights=W, settings=FAST, seed=3)
    assert res.success, res.reason
    assert not res.stats["direct"] and res.stats["attempts"] >= 1
    assert first_collision(res.path, wall_collision, weights=W, step=0.001) is None
    assert np.allclose(res.path[0], START) and np.allclose(res.path[-1], GOAL)


def test_planning_is_deterministic_for_a_seed():
    runs = [
        plan_motion(
            START, GOAL, wall_collision, wall_collision, lower=LOWER, upper=UPPER, weights=W, settings=FAST, seed=7
        )
        for _ in range(2)
    ]
    assert runs[0].success and runs[1].success
    assert np.array_equal(runs[0].path, runs[1].path)


def test_smoothing_shortens_and_the_result_is_rechecked():
    res = plan_joint_path(START, GOAL, wall_collision, lower=LOWER, upper=UPPER, weights=W, settings=FAST, seed=1)
    sm = smooth_and_check(res.path, wall_collision, wall_collision, weights=W, settings=FAST, seed=1)
    assert sm.path is not None and not sm.revalidation_failed
    assert path_length(sm.path) <= path_length(res.path) + 1e-9
    assert first_collision(sm.path, wall_collision, weights=W, step=0.001) is None
    assert sm.stats["recheck_checks"] > 0


def test_recheck_falls_back_to_the_raw_path_when_the_smoothed_one_fails():
    # The smoother's check ignores the wall; the re-check does not: the shortcut through
    # the wall must be caught and the unsmoothed path returned.
    raw = np.array([START, (-0.5, 2.0, 0, 0, 0, 0), (0.5, 2.0, 0, 0, 0, 0), GOAL])
    sm = smooth_and_check(raw, lambda q, **_: False, wall_collision, weights=W, settings=FAST, seed=0)
    assert sm.revalidation_failed
    assert np.array_equal(sm.path, raw)


def test_certify_path_catches_a_thin_obstacle_between_coarse_samples():
    def thin(q, stop_below: float = -math.inf) -> float:  # a wall 2 mm thick at q0 = 0
        return abs(q[0]) - 0.001

    path = [(-0.5,) + (0.0,) * 5, (0.52,) + (0.0,) * 5]
    assert first_collision(path, lambda q, **_: thin(q) < 0, weights=W, step=0.05) is None  # coarse sampling misses it
    bad = certify_path(path, thin, weights=W, d_min=0.0005, fine_step=0.001)
    assert bad is not None and abs(bad[1][0]) < 0.002
    assert (
        certify_path([(0.1,) + (0.0,) * 5, (0.5,) + (0.0,) * 5], thin, weights=W, d_min=0.0005, fine_step=0.001) is None
    )
    # Far from obstacles the clearance lets it take long steps.
    calls = []
    certify_path(
        path, lambda q, stop_below=-1: (calls.append(q), wall_clearance(q))[1], weights=W, d_min=0.01, fine_step=0.004
    )
    assert len(calls) < 0.5 * (1.0 / 0.004)


@pytest.mark.parametrize(
    ("start", "goal", "fn", "failure"),
    [
        ((0.0,) * 6, GOAL, wall_collision, Failure.START_IN_COLLISION),
        (START, (0.0,) * 6, wall_collision, Failure.GOAL_IN_COLLISION),
        ((4.0,) + (0.0,) * 5, GOAL, wall_collision, Failure.OUT_OF_LIMITS),
    ],
)
def test_failure_reasons(start, goal, fn, failure):
    res = plan_joint_path(start, goal, fn, lower=LOWER, upper=UPPER, weights=W, settings=FAST)
    assert not res.success and res.failure == failure
    assert res.reason


def test_no_path_within_the_time_limit():
    def closed(q, **_):
        return abs(q[0]) < 0.3

    s = PlannerSettings(step=0.05, time_limit=0.3, max_iterations=10**6, restarts=2)
    t0 = time.perf_counter()
    res = plan_joint_path(START, GOAL, closed, lower=LOWER, upper=UPPER, weights=W, settings=s)
    elapsed = time.perf_counter() - t0
    assert res.failure == Failure.NO_PATH
    assert "time" in res.reason or "iterations" in res.reason
    assert elapsed < 0.3 + 0.5


# --------------------------------------------------------------------------- the planner option: rrt_star


def long_wall(q, margin: float = 0.0, **_) -> bool:
    """A wall at q0 in [-0.3, 0.3] for q1 in (-0.4, 3.0), grown by ``margin``: the short way round is below it."""
    return abs(q[0]) < 0.3 + margin and -0.4 - margin < q[1] < 3.0 + margin


def long_wall_planning(q, **_) -> bool:
    """The wall as the skills plan against it: grown by half the planning step (0.02 here), and a little."""
    return long_wall(q, margin=0.011)


# Around the grown wall's lower corners: the shortest path from (-1, 0) to (1, 0) the planning check allows.
LONG_WALL_OPTIMUM = 2 * math.hypot(0.711, 0.411) + 0.622


def test_rrt_star_path_is_free_and_shorter_than_rrt_connect_around_a_wall():
    # 2-D toy (the planners are functions of callables); the iteration cap, not the time, ends each
    # search, so the lengths are repeatable.
    lo, hi, w = np.full(2, -math.pi), np.full(2, math.pi), np.ones(2)
    lengths: dict[str, list[float]] = {"rrt_connect": [], "rrt_star": []}
    for algorithm in lengths:
        s = PlannerSettings(step=0.02, fine_step=0.01, time_limit=60.0, smooth_time=60.0, max_iterations=200,
                            algorithm=algorithm, optimize_time=60.0)  # fmt: skip
        for seed in range(4):
            m = plan_motion((-1.0, 0.0), (1.0, 0.0), long_wall_planning, long_wall, lower=lo, upper=hi, weights=w,
                            settings=s, seed=seed)  # fmt: skip
            assert m.success, (algorithm, seed, m.reason)
            assert first_collision(m.path, long_wall, weights=w, step=0.001) is None
            assert np.allclose(m.path[0], (-1.0, 0.0)) and np.allclose(m.path[-1], (1.0, 0.0))
            lengths[algorithm].append(path_length(m.path))
            if algorithm == "rrt_star":
                assert m.stats["star_rewires"] > 0 and m.stats["star_cost_rad"] <= m.stats["seed_len_rad"] + 1e-9
    star, connect = np.array(lengths["rrt_star"]), np.array(lengths["rrt_connect"])
    # RRT* starts from RRT-connect's shortcut path and only keeps shorter ones (the final shortcut
    # may trade up to waypoint_cost of length for a corner fewer).
    assert np.all(star <= connect + PlannerSettings().waypoint_cost)
    assert np.all(star <= 1.03 * LONG_WALL_OPTIMUM), star  # within 3 % of the shortest path
    assert np.all(connect >= LONG_WALL_OPTIMUM - 1e-9)
    # Where it shows: RRT-connect's first path, shortcut, keeps its corners off the wall's (5 % and more here).
    assert np.mean(star) < np.mean(connect) - 0.05, (star, connect)


def test_rrt_star_refines_a_via_point_path_and_rrt_connect_keeps_it():
    # Via points over the top of the wall are free but long; rrt_star starts from them and finds the way below.
    lo, hi, w = np.full(2, -math.pi), np.full(2, math.pi), np.ones(2)
    via = [[(-1.0, 3.1), (1.0, 3.1)]]
    out = {}
    for algorithm in ("rrt_connect", "rrt_star"):
        s = PlannerSettings(step=0.02, fine_step=0.01, max_iterations=200, optimize_time=60.0, algorithm=algorithm)
        res = plan_joint_path(
            (-1.0, 0.0), (1.0, 0.0), long_wall_planning, lower=lo, upper=hi, weights=w, settings=s, via=via
        )
        assert res.success and res.stats["via"] == 1, res.reason
        assert first_collision(res.path, long_wall_planning, weights=w, step=0.001) is None
        out[algorithm] = path_length(res.path)
    assert out["rrt_connect"] == pytest.approx(2 + 2 * 3.1)
    assert out["rrt_star"] < 1.1 * LONG_WALL_OPTIMUM, out


def test_rrt_star_alone_and_its_informed_samples():
    rng = np.random.default_rng(0)
    a, b = np.array([-1.0, 0.5, 0.2]), np.array([1.0, -0.5, 0.0])
    sample = _ellipsoid_sampler(a, b, rng)
    c = 1.2 * float(np.linalg.norm(b - a))
    xs = np.array([sample(c) for _ in range(500)])
    sums = np.linalg.norm(xs - a, axis=1) + np.linalg.norm(xs - b, axis=1)
    assert np.all(sums <= c + 1e-9) and np.max(sums) > 0.95 * c  # inside the ellipsoid, and filling it
    # From scratch (no seed path), 2-D, around the wall: a free path, and none when the goal is in the wall.
    lo, hi = np.full(2, -math.pi), np.full(2, math.pi)
    ext = make_extend_fn(np.ones(2), 0.02)
    st = StarStats()
    path = rrt_star((-1.0, 0.0), (1.0, 0.0), ext, long_wall_planning, lower=lo, upper=hi, stats=st,
                    rng=np.random.default_rng(1), max_time=60.0, optimize_time=60.0, max_iterations=400)  # fmt: skip
    assert path is not None and path[0] == (-1.0, 0.0) and path[-1] == (1.0, 0.0)
    assert first_collision(path, long_wall_planning, weights=np.ones(2), step=0.02) is None
    assert st.first_cost is not None and st.cost is not None and st.cost <= st.first_cost
    assert st.cost == pytest.approx(path_length(path))
    goal_in_wall = rrt_star((-1.0, 0.0), (0.0, 0.0), ext, long_wall_planning, lower=lo, upper=hi,
                            rng=rng, max_time=1.0, optimize_time=1.0, max_iterations=10)  # fmt: skip
    assert goal_in_wall is None


def test_unknown_planner_is_refused():
    with pytest.raises(ValueError, match="rrt_connect"):
        PlannerSettings(algorithm="bit_star")


# --------------------------------------------------------------------------- time scaling


def _check_limits(traj: Trajectory, vel, acc) -> None:
    vel, acc = np.asarray(vel), np.asarray(acc)
    assert traj.t[0] == 0.0 and np.all(np.diff(traj.t) > 0)
    assert np.all(np.diff(traj.t) <= 0.008 + 1e-9)
    assert np.all(np.abs(traj.qd) <= vel * (1 + 1e-6) + 1e-9)
    assert np.all(np.abs(traj.qdd) <= acc * (1 + 1e-6) + 1e-9)
    # The samples themselves agree with the stored velocities and stay within the limits.
    dq = np.diff(traj.q, axis=0) / np.diff(traj.t)[:, None]
    assert np.all(np.abs(dq) <= vel * (1 + 1e-3) + 1e-6)
    assert np.allclose(traj.qd[0], 0) and np.allclose(traj.qd[-1], 0)


def test_time_parameterize_respects_limits_and_follows_the_path():
    rng = np.random.default_rng(0)
    path = np.cumsum(rng.uniform(-1, 1, (5, 6)), axis=0)
    vel, acc = UR10.vel_max, UR10.acc_max
    traj = time_parameterize(path, vel, acc)
    _check_limits(traj, vel, acc)
    assert np.allclose(traj.q[0], path[0]) and np.allclose(traj.q[-1], path[-1])
    # Every sample lies on the polyline (rest-to-rest, phase-synchronized segments).
    for q in traj.q[:: max(1, len(traj.q) // 50)]:
        d = min(_dist_to_segment(q, a, b) for a, b in itertools.pairwise(path))
        assert d < 1e-6
    # Sampling reproduces the stored samples and interpolates smoothly in between.
    assert np.allclose(traj.sample(traj.t[7]), traj.q[7])
    mid = 0.5 * (traj.t[7] + traj.t[8])
    assert np.max(np.abs(traj.sample(mid) - 0.5 * (traj.q[7] + traj.q[8]))) < 1e-3
    with_jerk = time_parameterize(path, vel, acc, jerk_max=[20.0] * 6)
    _check_limits(with_jerk, vel, acc)
    assert with_jerk.duration >= traj.duration


def test_time_parameterize_degenerate_path():
    traj = time_parameterize([HOME_Q, HOME_Q], UR10.vel_max, UR10.acc_max)
    assert len(traj.t) == 2 and np.allclose(traj.q, HOME_Q)


def _dist_to_segment(q, a, b) -> float:
    d = b - a
    s = float(np.clip((q - a) @ d / max(d @ d, 1e-18), 0, 1))
    return float(np.linalg.norm(q - (a + s * d)))


# --------------------------------------------------------------------------- the planning world


@pytest.fixture(scope="module")
def world():
    s = parse_spec(
        {
            "name": "w",
            "blocks": [
                {"id": "a", "type": "rect", "position": [0, 0, 0.025]},
                {"id": "b", "type": "rect", "position": [0, 0, 0.075], "rotation": [0, 0, 90]},
                {"id": "c", "type": "sl", "position": [0.15, 0, 0.03]},
            ],
        }
    )
    with PlanningWorld(s) as w:
        w.sync(BuildState(placed={"a": s.world_pose("a")}))
        yield w


def _brute_force(w: PlanningWorld, q, margin: float) -> bool:
    """Every moving link vs each obstacle body and the robot's other links, no shortcuts."""
    w.set_q(q)
    c, b = w.client, w._body
    moving = [k for k in range(p.getNumJoints(b, physicsClientId=c)) if k not in w.static_links]
    for k in moving:
        if p.getClosestPoints(b, w._env_obs, margin, k, physicsClientId=c):
            return True
    for la, lb in w.pairs:
        if p.getClosestPoints(b, b, margin, la, lb, physicsClientId=c):
            return True
    return False


def test_fast_check_agrees_with_brute_force(world):
    rng = np.random.default_rng(1)
    qs = list(rng.uniform(-math.pi, math.pi, (150, 6))) + list(np.asarray(HOME_Q) + rng.normal(0, 0.5, (150, 6)))
    for q in qs:
        assert world.in_collision(q, margin=0.005) == _brute_force(world, q, 0.005)


def test_fast_check_with_a_held_block_agrees_with_brute_force(world):
    g = _grasp()
    att = Attachment("b", g.T_tcp_block, width=g.width)
    world.set_opening(g.width)
    rng = np.random.default_rng(4)
    c, b = world.client, world._body
    disagree = 0
    for q in list(rng.uniform(-math.pi, math.pi, (100, 6))) + list(np.asarray(HOME_Q) + rng.normal(0, 0.6, (100, 6))):
        expect = _brute_force(world, q, 0.005)
        if not expect:
            hb = world.place_held(att)
            expect = bool(p.getClosestPoints(hb, world._env_obs, 0.005, physicsClientId=c)) or any(
                pt[4] not in world.robot.finger_joints for pt in p.getClosestPoints(hb, b, 0.005, physicsClientId=c)
            )
        disagree += world.in_collision(q, margin=0.005, held=att) != expect
    assert disagree == 0


def test_margin_counts_as_collision(world):
    q = _top_down(world, (0.5, 0.25, 0.035))  # fingertips 10 mm above the place table
    d = world.clearance(q, cap=0.05)
    assert 0.004 < d < 0.011
    assert not world.in_collision(q, margin=d - 0.002)
    assert world.in_collision(q, margin=min(d + 0.002, world.max_margin))


def _top_down(w: PlanningWorld, xyz) -> np.ndarray:
    from robots.kinematics import ik_tcp

    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = xyz
    return ik_tcp(T, w.robot.gripper.T_flange_tcp, seed=np.asarray(HOME_Q)).nearest(np.asarray(HOME_Q))


def test_held_block_is_checked_and_fingers_are_not(world):
    w = world
    g = _grasp()
    att = Attachment("b", g.T_tcp_block, width=g.width)
    w.set_opening(g.width)
    assert not w.in_collision(HOME_Q, margin=0.005, held=att)  # the block touches the fingers: allowed
    # TCP 30 mm above the place table: the fingertips clear it by 5 mm, the held
    # block hangs 10 mm into it.
    q = _top_down(w, (0.55, 0.25, 0.03))
    assert not w.in_collision(q, margin=0.002)
    assert w.in_collision(q, margin=0.002, held=att)
    assert w.in_collision(q, margin=0.002, held=att, ignore_fixture=True)  # the place table is no fixture
    assert "place table" in w.describe_collisions(q, margin=0.002, held=att)


def _grasp():
    from skills.grasp import grasp_candidates
    from tamp.blocks import BUILTIN_TYPES

    return grasp_candidates(BUILTIN_TYPES["rect"])[0]


def test_sweep_radii_bound_the_motion_of_every_point(world):
    w = world
    rng = np.random.default_rng(2)
    R = w.sweep_radii()
    c, b = w.client, w._body
    for _ in range(40):
        q0 = rng.uniform(-math.pi, math.pi, 6)
        q1 = q0 + rng.normal(0, 0.05, 6)
        pts = []
        for q in (q0, q1):
            w.set_q(q)
            corners = []
            for k in range(p.getNumJoints(b, physicsClientId=c)):
                st = p.getLinkState(b, k, physicsClientId=c)
                corners.append(np.array(st[4]))
            pts.append(np.array(corners))
        moved = np.max(np.linalg.norm(pts[1] - pts[0], axis=1))
        assert moved <= sweep(q0, q1, R) + 1e-9


def test_collision_check_is_fast(world, capsys):
    rng = np.random.default_rng(3)
    qs = [tuple(q) for q in np.asarray(HOME_Q) + rng.normal(0, 0.3, (400, 6))]
    t0 = time.perf_counter()
    for q in qs:
        world.in_collision(q, margin=0.005)
    us = (time.perf_counter() - t0) / len(qs) * 1e6
    with capsys.disabled():
        print(f"\n  collision check: {us:.0f} us")
    assert us < 1000  # a regression guard (hull cylinders, all pairs...), not the benchmark


def test_margin_above_max_is_refused(world):
    with pytest.raises(ValueError, match="max_margin"):
        world.collision_fn(margin=world.max_margin * 2)
