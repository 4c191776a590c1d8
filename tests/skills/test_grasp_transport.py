"""Grasp candidates, GraspSkill and TransportSkill in the shipped scenes."""

from __future__ import annotations

import math
import time
import xml.etree.ElementTree as ET
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from robots.kinematics import fk, ik_tcp
from robots.models import RH_P12_RN, UR10, data_path
from skills import GraspSkill, SkillResult, TransportSkill
from skills import transport as transport_module
from skills.base import Failure
from skills.grasp import FINGER_DEPTH, PALM_GAP, Grasp, fingertip_depth, grasp_candidates
from skills.motion import first_collision
from skills.place import descent_check
from tamp.blocks import BUILTIN_TYPES
from tamp.errors import PlanningError
from tamp.geometry import Convex, face_contact, parts_overlap
from tamp.order import construction_order
from tamp.plan import batched, with_batch
from tamp.spec import load_spec, parse_spec
from tamp.world import HOME_Q, Attachment, BuildState, PlanningWorld

SPECS = sorted(p.name for p in resources.files("specs").iterdir() if p.name.endswith(".yaml"))
FINE = 0.002  # m of sweep between re-checked configurations


def spec_path(name: str) -> Path:
    return Path(str(resources.files("specs").joinpath(name)))


# --------------------------------------------------------------------------- candidates


def test_finger_geometry_matches_the_urdf():
    root = ET.parse(data_path("ur10", "ur10_rh_p12_rn.urdf")).getroot()
    finger = root.find("link[@name='rh_p12_rn_finger_left']/collision")
    size = [float(x) for x in finger.find("geometry/box").get("size").split()]
    z = float(finger.find("origin").get("xyz").split()[2])
    assert size[0] == pytest.approx(FINGER_DEPTH)
    assert z - size[2] / 2 == pytest.approx(-PALM_GAP)
    assert z + size[2] / 2 == pytest.approx(fingertip_depth(RH_P12_RN))
    palm = root.find("link[@name='rh_p12_rn_base']/collision/geometry/box")
    assert float(palm.get("size").split()[2]) == pytest.approx(RH_P12_RN.tcp_offset - PALM_GAP)


def _fingers(g: Grasp, width: float) -> list[Convex]:
    """The two finger boxes (block frame) at an opening ``width``."""
    z0, z1 = -PALM_GAP, fingertip_depth(RH_P12_RN)
    out = []
    for s in (1.0, -1.0):
        c = np.array([0.0, s * (width / 2 + 0.006), (z0 + z1) / 2])
        out.append(Convex.box(c, (FINGER_DEPTH / 2, 0.006, (z1 - z0) / 2)).transformed(g.T_block_tcp))
    return out


@pytest.mark.parametrize("name", sorted(BUILTIN_TYPES))
def test_candidates_meet_flat_faces(name):
    bt = BUILTIN_TYPES[name]
    cands = grasp_candidates(bt)
    assert cands and all(cands[i].score >= cands[i + 1].score for i in range(len(cands) - 1))
    parts = list(bt.parts)
    for g in cands:
        assert g.width + 0.008 <= RH_P12_RN.stroke + 1e-9 and g.width < g.opening <= RH_P12_RN.stroke + 1e-9
        R = g.T_block_tcp[:3, :3]
        assert np.allclose(R.T @ R, np.eye(3)) and np.linalg.det(R) == pytest.approx(1.0)
        # At the contact width the fingers touch without penetrating; 2 mm narrower they would.
        fingers = _fingers(g, g.width)
        assert parts_overlap(fingers, parts) < 2.5e-4
        assert parts_overlap(_fingers(g, g.width - 0.002), parts) > 5e-4
        # Each finger meets a flat face, square to the closing axis, over a real patch.
        y = R[:, 1]
        for f in fingers:
            patches = [c for p in parts if (c := face_contact(f, p)) is not None]
            assert patches, f"{name}: a finger touches no face"
            assert max(abs(np.dot(c.normal, y)) for c in patches) > 0.999
            assert sum(c.area for c in patches) > 1.5e-4
        # The palm stays above the block, the fingertips above its far face.
        z = R[:, 2]
        depth = np.array([np.max(p.vertices @ z) for p in parts]).max()
        assert g.T_block_tcp[:3, 3] @ z + fingertip_depth(RH_P12_RN) <= depth - 0.015 + 1e-9
        top = np.array([np.min(p.vertices @ z) for p in parts]).min()
        assert g.T_block_tcp[:3, 3] @ z - PALM_GAP <= top - 0.008 + 1e-9
    # Top grasps come first, both gripper yaws are present.
    assert cands[0].approach == "-z"
    first = cands[0].T_block_tcp
    assert any(np.allclose(c.T_block_tcp[:3, :3], first[:3, :3] @ np.diag([-1, -1, 1])) for c in cands[:4])


def test_rect_is_held_across_its_narrow_side_and_sl_at_its_flat_column():
    rect = [g for g in grasp_candidates(BUILTIN_TYPES["rect"]) if g.approach == "-z"]
    assert {round(g.width, 6) for g in rect} == {0.05}  # the 0.10 m side is too wide for the stroke
    assert np.allclose(rect[0].T_block_tcp[:3, 3], (0.0, 0.0, 0.015))
    sl = [g for g in grasp_candidates(BUILTIN_TYPES["sl"]) if g.approach == "-z"]
    # The best SL grasp is the paper's column: voxels (0,0,*), 0.03 m wide, flat on both sides.
    assert sl[0].width == pytest.approx(0.03)
    assert np.allclose(sl[0].T_block_tcp[:2, 3], (-0.03, -0.015))
    # Where a finger would meet the step (voxel column (2, *)), there is no grasp across y.
    assert not any(g.closing[1] == "y" and g.T_block_tcp[0, 3] > 0.02 for g in sl)


def test_no_candidates_for_a_block_wider_than_the_stroke():
    from tamp.blocks import box_type

    assert grasp_candidates(box_type("huge", (0.2, 0.2, 0.2))) == []


# --------------------------------------------------------------------------- planning


def _assert_traj_ok(traj, model=UR10) -> None:
    vel, acc = np.asarray(model.vel_max), np.asarray(model.acc_max)
    assert np.all(np.abs(traj.qd) <= vel * (1 + 1e-6))
    assert np.all(np.abs(traj.qdd) <= acc * (1 + 1e-6))
    assert np.all(traj.q >= np.asarray(model.q_lower)) and np.all(traj.q <= np.asarray(model.q_upper))
    assert np.all(np.diff(traj.t) > 0)


def _assert_free(
    world: PlanningWorld, path, *, margin: float, held: Attachment | None = None, ignore_fixture: bool = False
) -> None:
    weights = world.sweep_radii(held)
    cf = world.collision_fn(margin=margin, held=held, ignore_fixture=ignore_fixture)
    bad = first_collision(path, cf, weights=weights, step=FINE)
    assert bad is None, world.describe_collisions(bad[1], margin=margin, held=held, ignore_fixture=ignore_fixture)


@pytest.fixture(scope="module")
def stack():
    s = load_spec(spec_path("rect_stack_2.yaml"))
    with PlanningWorld(s) as w:
        yield s, w


def test_grasp_and_transport_are_collision_free_and_timed(stack):
    s, w = stack
    state = BuildState(placed={"base": s.world_pose("base")})
    gs, ts = GraspSkill(seed=0), TransportSkill(seed=0)
    g = gs.plan(w, state, "top")
    assert g.success, g.reason
    to_pre, approach = g.trajectories
    grasp = g.data["grasp"]
    assert np.allclose(g.data["T_tcp_block"], grasp.T_tcp_block) and g.data["opening"] == grasp.opening
    assert g.data["candidates"] and any(c.outcome == "planned" for c in g.data["candidates"])
    for traj in g.trajectories:
        _assert_traj_ok(traj)
    assert np.allclose(to_pre.q[0], HOME_Q) and np.allclose(to_pre.q[-1], approach.q[0])
    w.sync(state)
    w.set_opening(grasp.opening)
    _assert_free(w, to_pre.waypoints, margin=gs.d_min)
    _assert_free(w, approach.waypoints, margin=gs.d_min_approach)
    # The pre-grasp is directly above the grasp; the grasp holds the block where it waits.
    Tf = w.robot.gripper.T_flange_tcp
    T_pre, T_grasp = fk(approach.q[0]) @ Tf, fk(approach.q[-1]) @ Tf
    assert np.allclose(T_pre[:3, :3], T_grasp[:3, :3], atol=1e-6)
    assert np.allclose(T_pre[:3, 3] - T_grasp[:3, 3], (0, 0, gs.pregrasp_height), atol=1e-6)
    assert np.allclose(T_grasp @ grasp.T_tcp_block, s.pocket_pose("top"), atol=1e-6)

    t = ts.plan(w, g.data["state_after"], "top", grasp=g)
    assert t.success, t.reason
    lift, carry = t.trajectories
    for traj in t.trajectories:
        _assert_traj_ok(traj)
    att = t.data["attachment"]
    w.sync(g.data["state_after"])
    w.set_opening(att.width)
    _assert_free(w, lift.waypoints, margin=ts.d_min_lift, held=att, ignore_fixture=True)
    _assert_free(w, carry.waypoints, margin=ts.d_min, held=att)
    # The lift goes straight up; the pre-place pose is 0.3 m above the target, TCP down.
    T0, T1 = fk(lift.q[0]) @ Tf, fk(lift.q[-1]) @ Tf
    assert np.allclose(T1[:3, 3] - T0[:3, 3], (0, 0, ts.lift), atol=1e-6)
    T_end = fk(carry.q[-1]) @ Tf
    assert T_end[2, 2] < -0.999
    target = s.world_pose("top")
    assert np.allclose((T_end @ grasp.T_tcp_block)[:3, 3], target[:3, 3] + (0, 0, 0.3), atol=1e-6)
    assert np.allclose((T_end @ grasp.T_tcp_block)[:3, :3], target[:3, :3], atol=1e-6)
    assert t.stats["transport"]["revalidation_failures"] == 0


def test_planning_is_repeatable(stack):
    _, w = stack
    state = BuildState(q=tuple(np.asarray(HOME_Q) + 0.1))
    a = GraspSkill(seed=3).plan(w, state, "base")
    b = GraspSkill(seed=3).plan(w, state, "base")
    assert a.success and b.success
    for ta, tb in zip(a.trajectories, b.trajectories, strict=False):
        assert np.array_equal(ta.waypoints, tb.waypoints)


def test_execute_calls_the_backend_in_order(stack):
    _, w = stack
    g = GraspSkill().plan(w, BuildState(), "base")
    t = TransportSkill().plan(w, g.data["state_after"], "base", grasp=g)
    calls = []

    class Backend:
        def execute_trajectory(self, traj):
            calls.append(("traj", traj.duration))

        def set_gripper(self, width, *, force=None, wait=True):
            calls.append(("set", width))

        def close_gripper(self, *, force=None, wait=True):
            calls.append(("close",))

        def open_gripper(self, *, wait=True):
            calls.append(("open",))

        def joint_positions(self):
            return np.asarray(HOME_Q)

    GraspSkill().execute(g, Backend())
    TransportSkill().execute(t, Backend())
    assert [c[0] for c in calls] == ["set", "traj", "traj", "close", "traj", "traj"]
    assert calls[0][1] == g.data["opening"]


def test_next_grasp_backs_off_from_a_just_placed_block(stack):
    from robots.kinematics import ik_tcp

    s, w = stack
    g0 = GraspSkill().plan(w, BuildState(), "base")
    t0 = TransportSkill().plan(w, g0.data["state_after"], "base", grasp=g0)
    # The arm as a place leaves it: fingers around the block at its target pose.
    Tf = w.robot.gripper.T_flange_tcp
    T_tcp = s.world_pose("base") @ g0.data["grasp"].T_block_tcp
    q_place = ik_tcp(T_tcp, Tf, seed=t0.q_goal).nearest(t0.q_goal)
    state = BuildState(placed={"base": s.world_pose("base")}, q=tuple(q_place))
    g = GraspSkill().plan(w, state, "top")
    assert g.success, g.reason
    retreat = g.data["retreat"]
    assert retreat is not None and g.trajectories[0] is retreat and len(g.trajectories) == 3
    T0, T1 = fk(retreat.q[0]) @ Tf, fk(retreat.q[-1]) @ Tf
    assert np.allclose(T1[:3, 3] - T0[:3, 3], (0, 0, 0.08), atol=1e-6)
    w.sync(state)
    w.set_opening(RH_P12_RN.stroke)
    _assert_free(w, retreat.waypoints, margin=GraspSkill().d_min_approach)
    assert np.allclose(g.data["to_pregrasp"].q[0], retreat.q[-1])


# --------------------------------------------------------------------------- failures


def test_start_in_collision(stack):
    _, w = stack
    q = np.array(HOME_Q)
    q[1] += 1.2  # the arm swung down into the tables
    w.sync(BuildState(q=tuple(q)))
    assert w.in_collision(q, margin=0.005)
    t0 = time.perf_counter()
    r = GraspSkill(time_limit=1.0).plan(w, BuildState(q=tuple(q)), "base")
    assert not r.success and r.failure == Failure.START_IN_COLLISION
    assert "start configuration is in collision" in r.reason and " vs " in r.reason
    assert time.perf_counter() - t0 < 1.0 + 1.0


def test_unreachable_grasp():
    far = parse_spec(
        {
            "name": "far",
            "blocks": [{"id": "a", "type": "rect", "position": [0, 0, 0.025]}],
            "scene": {"pickup_table": {"center": [2.5, 0.0, 0.0]}},
        },
        check_reach=False,
    )
    with PlanningWorld(far) as w:
        t0 = time.perf_counter()
        r = GraspSkill(time_limit=1.0).plan(w, BuildState(), "a")
        assert time.perf_counter() - t0 < 2.0
    assert not r.success and r.failure == Failure.NO_IK
    assert "no IK solution" in r.reason and "'a'" in r.reason
    assert r.data["candidates"] and all(c.outcome.startswith("no IK") for c in r.data["candidates"])


def test_impossible_goal(stack):
    s, w = stack
    state = BuildState(placed={"base": s.world_pose("base")})
    g = GraspSkill().plan(w, state, "top")
    # Pre-place 40 mm below the target: the block would sit inside the base block.
    t0 = time.perf_counter()
    r = TransportSkill(preplace_offset=(0, 0, -0.04), time_limit=1.0).plan(w, g.data["state_after"], "top", grasp=g)
    assert time.perf_counter() - t0 < 2.0
    assert not r.success and r.failure == Failure.GOAL_IN_COLLISION
    assert "pre-place" in r.reason and "block 'base'" in r.reason


def test_bad_requests(stack):
    s, w = stack
    placed = BuildState(placed={"base": s.world_pose("base")})
    r = GraspSkill().plan(w, placed, "base")
    assert r.failure == Failure.BAD_REQUEST and "already placed" in r.reason
    r = GraspSkill().plan(w, BuildState(), "bsae")
    assert r.failure == Failure.BAD_REQUEST and "did you mean 'base'" in r.reason
    assert isinstance(r, SkillResult) and not r
    with pytest.raises(PlanningError, match="already placed"):
        GraspSkill().plan(w, placed, "base").raise_for_failure()


# --------------------------------------------------------------------------- every shipped spec


@pytest.mark.parametrize("name", SPECS)
def test_every_block_of_every_shipped_spec_plans(name):
    # Picked in the build order, batch after batch (running_bond_long: 45 blocks in two batches that
    # share the pockets), each batch planned in a world that shows it, as the build refills the table.
    s0 = load_spec(spec_path(name))
    order = [step.block_id for step in construction_order(s0)]
    s = batched(s0, order)
    gs, ts = GraspSkill(seed=0), TransportSkill(seed=0)
    worlds: dict[int, PlanningWorld] = {}
    state = BuildState()
    try:
        for bid in order:
            batch = s.scene.batch_of(bid)
            if batch not in worlds:
                worlds[batch] = PlanningWorld(with_batch(s, batch) if len(s.scene.batches()) > 1 else s)
            w = worlds[batch]
            g = gs.plan(w, state, bid)
            assert g.success, f"{name}: grasp {bid}: {g.reason}"
            t = ts.plan(w, g.data["state_after"], bid, grasp=g)
            assert t.success, f"{name}: transport {bid}: {t.reason}"
            for traj in (*g.trajectories, *t.trajectories):
                _assert_traj_ok(traj)
            assert g.stats["stage1"]["revalidation_failures"] == 0
            # Down to the grasp and up out of the pocket are joint-space lines: the TCP
            # stays within a few mm of the vertical (the fingers clear the faces by 8 mm).
            assert g.stats["approach_tcp_deviation_m"] < 3e-3 and t.stats["lift_tcp_deviation_m"] < 3e-3
            assert t.stats["transport"]["revalidation_failures"] == 0
            # Placed where planned; the next grasp starts at this pre-place configuration.
            state = BuildState(placed={**state.placed, bid: s.world_pose(bid)}, q=tuple(t.q_goal))
    finally:
        for w in worlds.values():
            w.close()
    assert math.isfinite(t.duration)


def test_descent_check_turns_down_an_arm_branch_that_meets_the_table_on_the_way_down():
    # A column 0.23 m beside the arm's base: half the pre-place IK branches that are free up there run
    # the upper arm into the place table on the way down (a random structure, seed 11, tipped its
    # second brick over from 0.25 m when the placing controller could not descend).
    spec = {"name": "near_base", "blocks": [
        {"id": "c0", "type": "rect", "position": [0.02925, -0.23009, 0.025], "rotation": [0, 0, 53.253]},
        {"id": "c1", "type": "rect", "position": [0.02925, -0.23009, 0.075], "rotation": [0, 0, 53.253]}]}  # fmt: skip
    s = parse_spec(spec, source="<near_base>")
    with PlanningWorld(s) as w:
        g = GraspSkill(seed=0).plan(w, BuildState(placed={"c0": s.world_pose("c0")}), "c1")
        assert g.success, g.reason
        grasp, after = g.data["grasp"], g.data["state_after"]
        w.sync(after)
        ts = TransportSkill(seed=0)
        Tf = w.robot.gripper.T_flange_tcp
        sols = ik_tcp(ts.preplace_tcp(w, "c1", grasp), Tf, UR10, seed=np.asarray(after.q)).solutions
        att = Attachment("c1", grasp.T_tcp_block, width=float(grasp.width))
        free = [q for q in sols if not w.collision_fn(margin=ts.d_min, held=att)(q)]
        check = descent_check(w, "c1", grasp)
        whys = [check(q) for q in free]
        assert any(y == "" for y in whys)
        assert any("on the way down" in y and "upper_arm_link vs place table" in y for y in whys), whys
        t = ts.plan(w, after, "c1", grasp=g, goal_check=check)
        assert t.success, t.reason
        assert check(t.trajectories[-1].q[-1]) == ""  # the pre-place configuration it chose


def test_a_brick_beside_a_taller_block_is_lifted_higher_out_of_its_pocket(monkeypatch):
    # A random structure (seed 37): a brick turned 162 deg, held across its length with the fingers
    # open 10 cm, waits beside an SL block (60 mm tall, 10 mm higher than the brick) in the next
    # pocket.  Lifted the usual 5 cm, a finger is still 9.5 mm from the SL block's top edge, inside
    # the transport's planning margin: the transport could not start.
    spec = {"name": "seed37", "blocks": [
        {"id": "b0", "type": "rect", "position": [0.06015, -0.05924, 0.025], "rotation": [0, 0, 162.034]},
        {"id": "b1", "type": "rect", "position": [0.04473, -0.1068, 0.025], "rotation": [0, 0, 162.034]},
        {"id": "s2", "type": "sl", "position": [0.05707, -0.06875, 0.08], "rotation": [0, 0, 162.034]}]}  # fmt: skip
    s = parse_spec(spec, source="<seed37>")
    with PlanningWorld(s) as w:
        ts = TransportSkill(seed=0)
        g0 = GraspSkill(seed=0).plan(w, BuildState(), "b0")
        t0 = ts.plan(w, g0.data["state_after"], "b0", grasp=g0)
        assert t0.success, t0.reason
        # b1's grasp planned among the placed blocks (b0 leaves room for the fingers only at b1's ends),
        # from b0's pre-place configuration, as the build does
        gs = GraspSkill(seed=0, among_placed=True)
        g = gs.plan(w, BuildState(placed={"b0": s.world_pose("b0")}, q=tuple(t0.q_goal)), "b1")
        assert g.success, g.reason
        assert g.data["grasp"].width > 0.09  # across the brick's length
        t = ts.plan(w, g.data["state_after"], "b1", grasp=g)
        assert t.success, t.reason
        assert t.stats["lift_m"] > ts.lift + 1e-9  # lifted higher than the usual 5 cm
        _assert_traj_ok(t.trajectories[0])
        monkeypatch.setattr(transport_module, "LIFT_TRIES", 1)  # the one 5 cm lift of before
        t1 = ts.plan(w, g.data["state_after"], "b1", grasp=g)
        assert not t1.success and t1.failure is Failure.START_IN_COLLISION, t1.reason
