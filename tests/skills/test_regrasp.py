"""Re-orienting blocks by regrasping (issue 18): stable rests from a block's shape, the regrasp planner, the
extra steps in the plan, and the failure for a block with no regrasp sequence.  Planning only (a second or
less each), but for one sim build of a single brick (about 10 s)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from robots.models import RH_P12_RN
from skills.regrasp import TABLE_CLEARANCE, _gripper_low, _top_down, plan_regrasps
from skills.sequence import step_skill_names
from tamp.blocks import RECT, voxel_type
from tamp.build import main, resolve_spec
from tamp.errors import PlanningError, RegraspError, SpecError
from tamp.graph import to_dot
from tamp.plan import plan_structure, report_dict
from tamp.rests import rest_of, stable_rests
from tamp.spec import parse_spec

SOLDIER = {"id": "soldier", "type": "rect", "position": [0.0, 0.0, 0.05], "rotation": [0, 90, 0],
           "pickup_rotation": [0, 0, 0]}  # fmt: skip
AREA = {"regrasp_area": {"center": [0.0, 0.25], "size": [0.12, 0.12]}}


@pytest.fixture(scope="module")
def gate():
    return plan_structure(resolve_spec("regrasp_gate"))


def test_a_box_rests_on_each_of_its_six_faces():
    rests = stable_rests(RECT)
    assert sorted(r.name() for r in rests) == ["+x", "+y", "+z", "-x", "-y", "-z"]
    for r in rests:
        assert np.allclose(r.R @ np.asarray(r.down), [0, 0, -1])  # the face it stands on points down
        assert r.margin == pytest.approx(0.025)  # half the 0.05 m side: the centre of mass over the face
    assert {r.name(): round(r.height, 4) for r in rests}["-x"] == 0.05  # on its end: centre 0.05 m up


def test_a_face_the_centre_of_mass_overhangs_is_no_rest():
    # A hook: a column of three cubes with two more to the side at the top; standing on the column's foot
    # the centre of mass (0.6 cubes to the side) lies outside the foot (half a cube).
    hook = voxel_type("hook", [(0, 0, 0), (0, 0, 1), (0, 0, 2), (1, 0, 2), (2, 0, 2)], 0.03)
    names = [r.name() for r in stable_rests(hook)]
    assert "-z" not in names and "+z" in names
    assert rest_of(hook, np.eye(3)) is None


def test_a_block_that_waits_flat_and_stands_at_its_target_needs_one_regrasp(gate):
    plan = gate.regrasps["left"]
    assert len(plan) == 1 and plan.pickup is not None and plan.pickup.name() == "-z"
    put = plan.put_downs[0]
    assert put.rest.name() in ("+x", "-x")  # put down on an end, as it stands at its target
    down = np.asarray(put.rest.down)
    for g, T in put.options:
        assert _top_down(g, np.array([0.0, 0.0, -1.0]))  # held from above while it lies flat
        T_tcp = T @ g.T_block_tcp
        assert abs(T_tcp[2, 2]) < 0.2  # the TCP is (nearly) horizontal at the put-down
        assert _gripper_low(T_tcp, g, RH_P12_RN) - (T[2, 3] - 0.05) >= TABLE_CLEARANCE  # clear of the table
        assert np.allclose(T[:3, :3].T @ [0, 0, -1], down)  # it stands on that face
        assert T[2, 3] == pytest.approx(0.05)  # on the place table, its centre half a brick up
    steps = {s["block"]: s for s in report_dict(gate)["steps"]}
    assert steps["left"]["skills"] == ["grasp", "transport", "put_down", "grasp", "transport", "place"]
    assert steps["left"]["regrasps"][0]["rest"] == put.rest.name()


def test_a_block_that_waits_as_at_its_target_gets_no_extra_steps(gate, tmp_path):
    assert "lintel" not in gate.regrasps
    steps = {s["block"]: s for s in report_dict(gate)["steps"]}
    assert steps["lintel"]["skills"] == ["grasp", "transport", "place"] and steps["lintel"]["regrasps"] == []
    assert len(plan_regrasps(gate.structure, "lintel")) == 0
    dot = to_dot(gate.graph, tmp_path / "g.dot").read_text()
    assert '"0: left\\nrect\\nregrasp x1"' in dot and 'lintel\\nrect"' in dot


def test_step_skill_names():
    assert step_skill_names(0) == ("grasp", "transport", "place")
    assert step_skill_names(2)[:6] == ("grasp", "transport", "put_down") * 2
    with pytest.raises(ValueError):
        step_skill_names(-1)


def test_a_block_with_no_regrasp_sequence_fails_naming_it():
    doc = {"block_types": {"slab": {"box": [0.12, 0.12, 0.03]}},
           "blocks": [{"id": "wide", "type": "slab", "position": [0.0, 0.0, 0.06], "rotation": [0, 90, 0],
                       "pickup_rotation": [0, 0, 0]}], "scene": AREA}  # fmt: skip
    s = parse_spec(doc, source="wide.yaml")
    with pytest.raises(RegraspError) as exc:
        plan_regrasps(s, "wide")
    msg = str(exc.value)
    assert isinstance(exc.value, PlanningError) and isinstance(exc.value, SpecError)
    assert msg.startswith("wide.yaml") and "block 'wide': no regrasp sequence" in msg and "\n" not in msg


def test_a_block_that_must_be_regrasped_needs_a_regrasp_area():
    s = parse_spec({"blocks": [SOLDIER]}, source="s.yaml")
    with pytest.raises(RegraspError, match="block 'soldier' waits in its pocket on another face.*regrasp_area"):
        plan_regrasps(s, "soldier")


def test_pickup_rotation_turns_the_block_in_its_pocket():
    s = parse_spec({"blocks": [SOLDIER], "scene": AREA})
    T = s.pocket_pose("soldier")
    assert np.allclose(T[:3, :3], np.eye(3))  # lying flat, as pickup_rotation says
    assert T[2, 3] == pytest.approx(0.025 - 0.01)  # its lowest point pocket_depth below the table top
    assert not np.allclose(s.world_pose("soldier")[:3, :3], np.eye(3))


def test_a_brick_that_waits_flat_is_stood_on_its_end_in_sim(tmp_path):
    # The one full build here (about 10 s): pick flat, put down on its end, grasp again, place standing.
    spec = tmp_path / "soldier.yaml"
    spec.write_text(json.dumps({"blocks": [SOLDIER], "scene": AREA}))
    report = tmp_path / "r.json"
    rc = main([str(spec), "--backend", "sim", "--no-progress", "-q", "--out", str(tmp_path / "o"),
               "--report", str(report)])  # fmt: skip
    rep = json.loads(report.read_text())
    (b,) = rep["blocks"]
    assert rc == 0 and rep["success"], rep["message"]
    assert b["pos_err_mm"] <= 2.0 and b["rot_err_deg"] <= 1.0, b
    assert [s["name"] for s in b["skills"][:6]] == ["grasp", "transport", "put_down", "grasp", "transport", "place"]
    (turn,) = b["regrasps"]
    assert turn["rest"] in ("+x", "-x")
    assert np.linalg.norm(np.subtract(turn["observed_at"], turn["at"])) < 0.005  # it stood where it was put
