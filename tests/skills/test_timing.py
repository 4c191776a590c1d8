"""Time-optimal timing through the via points (skills.timing): limits, ends at rest, tolerance to the
waypoints, faster than rest to rest, the re-check of the executed path and the fallback."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robots.models import UR10
from skills.motion import PlannerSettings, first_collision, time_parameterize
from skills.sequence import add_block_skills
from skills.timing import BlendedPath, certify_polyline, make_recheck, time_path, toppra_trajectory
from tamp import build as build_cli
from tamp.backends.validation import validate_limits, validate_trajectory
from tamp.errors import TrajectoryRejected
from tamp.spec import parse_spec
from tamp.world import HOME_Q, BuildState, PlanningWorld

VEL, ACC = np.asarray(UR10.vel_max), np.asarray(UR10.acc_max)
W = np.ones(6)  # toy problems: 1 m of "sweep" per radian
Q0 = np.array([0.0, -1.5, 1.5, -1.5, -1.5, 0.0])
# Five segments, each turning a little from the last (collinear-ish): rest to rest stops four times.
ZIGZAG = Q0 + np.array(
    [[0, 0, 0, 0, 0, 0], [0.4, 0.05, 0, 0, 0, 0], [0.8, 0.0, 0.05, 0, 0, 0], [1.2, 0.05, 0.05, 0, 0, 0],
     [1.6, 0.0, 0.1, 0, 0, 0.05], [2.0, 0.05, 0.1, 0, 0, 0.05]]
)  # fmt: skip


def _free(q):
    return None


def _dense_check(traj, vel=VEL, acc=ACC):
    validate_trajectory(traj, traj.q[0], model=UR10)
    validate_limits(traj.t, traj.qd, traj.qdd, vel_max=vel, acc_max=acc)
    # The samples agree with the declared velocities (no jump between them).
    mean = np.diff(traj.q, axis=0) / np.diff(traj.t)[:, None]
    mid = 0.5 * (traj.qd[1:] + traj.qd[:-1])
    assert np.max(np.abs(mean - mid)) < 0.05


def test_toppra_through_several_segments_is_within_limits_at_rest_at_the_ends_and_faster():
    rr = time_parameterize(ZIGZAG, VEL, ACC)
    tr = time_path(ZIGZAG, VEL, ACC, timing="toppra", recheck=_free, weights=W)
    assert tr.timing == "toppra", tr.timing_stats
    _dense_check(tr)
    assert np.array_equal(tr.q[0], ZIGZAG[0]) and np.array_equal(tr.q[-1], ZIGZAG[-1])
    assert np.all(tr.qd[0] == 0) and np.all(tr.qd[-1] == 0)
    # Near the ends it moves slowly (it starts and stops smoothly, within the acceleration limit).
    k = 3
    assert np.all(np.abs(tr.qd[k]) <= ACC * tr.t[k] * (1 + 1e-6) + 1e-9)
    assert tr.duration < 0.7 * rr.duration
    assert tr.timing_stats["rest_to_rest_s"] == pytest.approx(rr.duration)
    assert tr.timing_stats["toppra_s"] == pytest.approx(tr.duration)


def test_toppra_trajectory_passes_within_the_blend_tolerance_of_every_waypoint():
    tol = 0.02
    geo = BlendedPath(ZIGZAG, weights=W, blend_tol=tol)
    s = np.linspace(0.0, geo.path_interval[1], 20001)
    q = geo(s)
    for p in ZIGZAG[1:-1]:
        nearest = float(np.min(np.abs(q - p) @ W))
        assert 0.0 < nearest <= tol + 1e-6  # near the corner, not through it
    # Unit speed along the path and C1: the derivative is the finite difference of the positions.
    fd = np.diff(q, axis=0) / np.diff(s)[:, None]
    assert np.max(np.abs(fd - geo(s[:-1] + np.diff(s) / 2, 1))) < 1e-3
    assert np.allclose(np.linalg.norm(geo(s, 1), axis=1)[::500], 1.0, atol=0.3)
    # The timed samples lie on that path.
    tr = toppra_trajectory(ZIGZAG, VEL, ACC, weights=W, blend_tol=tol)
    for x in tr.q[:: max(1, len(tr.q) // 40)]:
        assert np.min(np.abs(q - x).sum(axis=1)) < 1e-3


def _quadrant_clearance(delta):
    """A toy clearance (m, L1 = sweep with W): the obstacle fills q0 < Q0[0] + 1 - delta, q1 > Q0[1] + delta."""

    def clearance(q, stop_below=-math.inf):
        return max((q[0] - Q0[0]) - (1 - delta), delta - (q[1] - Q0[1]))

    return clearance


L_PATH = np.array([Q0, Q0 + [1, 0, 0, 0, 0, 0], Q0 + [1, 1, 0, 0, 0, 0]])  # around the obstacle's corner


def test_the_fallback_triggers_when_the_executed_path_fails_the_recheck():
    # The polyline keeps 6 mm; every blend cuts the corner below d_min = 5 mm.
    recheck = make_recheck(weights=W, fine_step=0.004, clearance_fn=_quadrant_clearance(0.006), d_min=0.005)
    assert recheck(L_PATH) is None
    tr = time_path(L_PATH, VEL, ACC, timing="toppra", recheck=recheck, weights=W)
    rr = time_parameterize(L_PATH, VEL, ACC)
    assert tr.timing == "rest_to_rest"
    assert "re-check failed" in tr.timing_stats["fallback"]
    assert tr.duration == pytest.approx(rr.duration) and np.allclose(tr.q, rr.q)
    # With room at the corner the same path is timed by toppra and its executed path certified.
    roomy = make_recheck(weights=W, fine_step=0.004, clearance_fn=_quadrant_clearance(0.02), d_min=0.005)
    tr2 = time_path(L_PATH, VEL, ACC, timing="toppra", recheck=roomy, weights=W)
    assert tr2.timing == "toppra" and tr2.duration < rr.duration
    assert roomy(tr2.q) is None
    assert certify_polyline(tr2.q, _quadrant_clearance(0.02), weights=W, d_min=0.005, fine_step=0.004) is None


def test_certify_polyline_finds_what_the_fine_check_finds():
    # A thin wall at q0 = 0.5 between two samples of a coarse polyline.
    def clearance(q, stop_below=-math.inf):
        return abs(q[0] - 0.5) - 0.001

    path = np.array([np.zeros(6), np.r_[0.3, np.zeros(5)], np.r_[0.7, np.zeros(5)], np.r_[1.0, np.zeros(5)]])
    bad = certify_polyline(path, clearance, weights=W, d_min=0.002, fine_step=0.002)
    assert bad is not None and bad[0] == 1 and abs(bad[1][0] - 0.5) < 0.004
    hit = first_collision(path, lambda q: clearance(q) < 0.002, weights=W, step=0.002)
    assert hit is not None and hit[0] == bad[0]
    assert certify_polyline(path[:2], clearance, weights=W, d_min=0.002, fine_step=0.002) is None


def test_one_segment_and_rest_to_rest_are_timed_by_ruckig():
    rr = time_parameterize(ZIGZAG[:2], VEL, ACC)
    tr = time_path(ZIGZAG[:2], VEL, ACC, timing="toppra", recheck=_free, weights=W)
    assert tr.timing == "rest_to_rest" and tr.duration == pytest.approx(rr.duration)
    assert time_path(ZIGZAG, VEL, ACC).timing == "rest_to_rest"
    with pytest.raises(ValueError, match="re-check"):
        time_path(ZIGZAG, VEL, ACC, timing="toppra")
    with pytest.raises(ValueError, match="unknown timing"):
        time_path(ZIGZAG, VEL, ACC, timing="fast")
    with pytest.raises(ValueError, match="unknown timing"):
        PlannerSettings(timing="fast")


def test_validate_limits_names_the_joint_over_its_acceleration_limit():
    t = np.array([0.0, 0.1, 0.2])
    qd = np.zeros((3, 6))
    qdd = np.zeros((3, 6))
    qdd[1, 2] = 3.1
    with pytest.raises(TrajectoryRejected, match=r"joint 2 acceleration 3\.1000"):
        validate_limits(t, qd, qdd, vel_max=VEL, acc_max=ACC)
    qdd[1, 2] = 3.0
    validate_limits(t, qd, qdd, vel_max=VEL, acc_max=ACC)


def test_the_build_passes_its_timing_to_grasp_and_transport():
    skills = add_block_skills(seed=0, place=None, timing="toppra")  # type: ignore[arg-type]
    assert skills.grasp.settings.timing == "toppra" and skills.transport.settings.timing == "toppra"
    assert add_block_skills(seed=0, place=None).transport.settings.timing == "rest_to_rest"  # type: ignore[arg-type]


def test_in_a_planning_world_the_executed_toppra_path_keeps_the_certified_clearance():
    s = parse_spec({"name": "w", "blocks": [{"id": "a", "type": "rect", "position": [0, 0, 0.025]}]})
    with PlanningWorld(s) as w:
        w.sync(BuildState(placed={"a": s.world_pose("a")}))
        weights = w.sweep_radii()
        home = np.asarray(HOME_Q)
        path = np.array([home, home + [0.6, 0.1, 0, 0, 0, 0], home + [1.2, 0.1, -0.1, 0, 0, 0.2]])
        d_min, fine = 0.005, 0.004
        recheck = make_recheck(weights=weights, fine_step=fine, clearance_fn=w.clearance_fn(cap=0.05), d_min=d_min)
        assert recheck(path) is None
        tr = time_path(path, VEL, ACC, timing="toppra", recheck=recheck, weights=weights)
        assert tr.timing == "toppra", tr.timing_stats
        _dense_check(tr)
        # An independent check of the samples' polyline at the certified clearance, every 2 mm of sweep.
        assert first_collision(tr.q, w.collision_fn(margin=d_min - fine / 2), weights=weights, step=0.002) is None


def test_the_cli_takes_a_timing():
    assert build_cli.make_parser().parse_args(["rect_stack_2"]).timing == "rest_to_rest"
    assert build_cli.make_parser().parse_args(["rect_stack_2", "--timing", "toppra"]).timing == "toppra"
    with pytest.raises(SystemExit) as exc:
        build_cli.make_parser().parse_args(["rect_stack_2", "--timing", "fast"])
    assert exc.value.code == 2
