"""Never build on a failed block (issue 14 item 2): after every placement the build looks at every
placed block; a block knocked out of place is picked up again and re-placed, or the build stops
with the arm at rest and the report naming the block, its deviation and the reason."""

from __future__ import annotations

import re

import numpy as np
import pybullet as p
import pytest

from robots.kinematics import fk
from skills.grasp import GraspSkill
from skills.sequence import REPAIR_LIFT, add_block_skills
from skills.transport import TransportSkill
from tamp.backends.sim import SimBackend
from tamp.pipeline import BuildOptions, _deviation, _resting_on, build
from tamp.sim_scene import build_sim_scene
from tamp.spec import parse_spec
from tamp.world import BuildState, PlanningWorld

KNOCK_M = 0.02  # the injected disturbance: the block slides 20 mm along the place frame's y


class KnockingBackend(SimBackend):
    """The sim backend; once armed, the next look at the blocks first knocks ``victim`` sideways."""

    victim = "a"
    armed = False

    def block_poses(self) -> dict[str, np.ndarray]:
        if self.armed:
            self.armed = False
            body = self.blocks[self.victim]
            pos, orn = p.getBasePositionAndOrientation(body, physicsClientId=self.client)
            p.resetBasePositionAndOrientation(body, [pos[0], pos[1] + KNOCK_M, pos[2]], orn,
                                              physicsClientId=self.client)  # fmt: skip
            self.settle(0.3)
        return super().block_poses()


@pytest.fixture(scope="module")
def one_brick():
    return parse_spec({"name": "one_brick", "blocks": [{"id": "a", "type": "rect", "position": [0.0, 0.0, 0.025]}]})


def _build(structure, **opts):  # noqa: ANN001, ANN003, ANN202
    with KnockingBackend(scene_builder=lambda c: build_sim_scene(c, structure)) as backend:

        def on_step(bid: str, skill: str) -> None:
            # Knocked right after its first placement only (not after the repair).
            if bid == "a" and skill == "place" and not backend.knocked:
                backend.armed, backend.knocked = True, True

        backend.knocked = False  # type: ignore[attr-defined]
        report = build(structure, backend, options=BuildOptions(progress=False, on_step=on_step, **opts))
        qd = np.asarray(backend.joint_velocities())
        T = backend.block_poses()["a"]
    return report, qd, T


def test_a_knocked_block_is_picked_up_again_and_re_placed(one_brick):
    report, _qd, T = _build(one_brick)
    a = report.blocks[0]
    assert a.repairs == 1 and len(a.repair_reasons) == 1
    found = re.match(r"placed (\d+\.\d) mm / ", a.repair_reasons[0])
    assert found and float(found.group(1)) == pytest.approx(KNOCK_M * 1000, abs=3.0), a.repair_reasons
    assert report.check_stop is None and report.success, report.table()
    # It ends at its target again, not where the knock left it.
    target = one_brick.world_pose("a")
    assert np.linalg.norm(T[:3, 3] - target[:3, 3]) < 0.005
    # Placed twice (a planning attempt that runs out of time on a loaded machine may come between).
    assert [s.name for s in a.skills if s.success].count("place") == 2
    assert [(s.name, s.success) for s in a.skills[-3:]] == [("grasp", True), ("transport", True), ("place", True)]
    assert report.to_dict()["blocks"][0]["repairs"] == 1


def test_without_repairs_the_build_stops_naming_the_block(one_brick):
    report, qd, T = _build(one_brick, max_repairs=0)
    stop = report.check_stop
    assert stop is not None and stop["block"] == "a" and stop["placing"] == "a" and stop["repairs"] == 0
    assert stop["pos_err_mm"] == pytest.approx(KNOCK_M * 1000, abs=3.0)
    assert "'a'" in report.message and "tolerance" in report.message and "not repaired" in report.message
    assert not report.success and not report.blocks[0].success
    assert np.max(np.abs(qd)) < 0.01  # the arm at rest
    assert T[1, 3] - one_brick.world_pose("a")[1, 3] == pytest.approx(KNOCK_M, abs=0.003)  # left where it lay


SPEC_TWO = {
    "name": "two",
    "blocks": [
        {"id": "low", "type": "rect", "position": [0.0, 0.0, 0.025]},
        {"id": "up", "type": "rect", "position": [0.0, 0.0, 0.075], "rotation": [0, 0, 90]},
        {"id": "side", "type": "rect", "position": [0.0, 0.2, 0.025]},
    ],
}


def test_the_check_names_a_moved_earlier_block_and_what_rests_on_it():
    s = parse_spec(SPEC_TWO)
    at_place = {k: np.asarray(s.world_pose(k)) for k in ("low", "up")}
    placed = dict(at_place)
    placed["side"] = np.asarray(s.world_pose("side"))
    opt = BuildOptions()
    assert _deviation(s, BuildState(placed), "side", at_place, opt) is None
    moved = np.array(placed["low"])
    moved[1, 3] += 0.003  # 3 mm: more than the 1 mm a placed block may move
    placed["low"] = moved
    dev = _deviation(s, BuildState(placed), "side", at_place, opt)
    assert dev is not None and dev.block == "low" and dev.moved_mm == pytest.approx(3.0, abs=0.01)
    assert "'side' was placed" in dev.reason
    assert _resting_on(s)["low"] == {"up"}  # so 'low' is not picked up: the build stops instead
    # The block just placed comes first when it is outside tolerance itself.
    off = np.array(placed["side"])
    off[0, 3] += 0.006
    placed["side"] = off
    dev = _deviation(s, BuildState(placed), "side", at_place, opt)
    assert dev is not None and dev.block == "side" and dev.moved_mm is None and dev.pos_err_mm == pytest.approx(6.0)


def test_a_brick_between_touching_neighbours_is_lifted_out_for_a_repair():
    # A row of bricks end to end, 0.1 mm apart (as the pyramid's courses stood under `cell`): the
    # repair's lift slides the middle one out along its neighbours' faces, which a pocket's lift
    # (2 mm clearance) refuses.
    row = parse_spec({"name": "row", "blocks": [
        {"id": "l", "type": "rect", "position": [-0.1001, 0.0, 0.025]},
        {"id": "m", "type": "rect", "position": [0.0, 0.0, 0.025]},
        {"id": "r", "type": "rect", "position": [0.1001, 0.0, 0.025]},
    ]})  # fmt: skip
    with PlanningWorld(row) as w:
        placed = {b: row.world_pose(b) for b in ("l", "m", "r")}
        skills = add_block_skills(seed=0, place=None, regrasp=True)  # type: ignore[arg-type]
        assert isinstance(skills.grasp, GraspSkill) and skills.grasp.regrasp
        g = skills.grasp.plan(w, BuildState(placed=placed), "m")
        assert g.success, g.reason
        held = GraspSkill.next_state(g)
        others = {k: v for k, v in placed.items() if k != "m"}
        held_state = BuildState(others, held.held, held.q, held.T_tcp_held)
        pocket_lift = TransportSkill(seed=0).plan(w, held_state, "m", grasp=g)
        assert not pocket_lift.success and "out of its pocket is blocked" in pocket_lift.reason
        assert "'l'" in pocket_lift.reason or "'r'" in pocket_lift.reason
        t = skills.transport.plan(w, held_state, "m", grasp=g)
        assert t.success, t.reason
        lift = t.trajectories[0]
        Tf = w.robot.gripper.T_flange_tcp
        dz = (fk(lift.q[-1]) @ Tf)[2, 3] - (fk(lift.q[0]) @ Tf)[2, 3]
        assert dz == pytest.approx(REPAIR_LIFT, abs=1e-6)
