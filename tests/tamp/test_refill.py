"""More blocks than pickup pockets: batches, the pocket plan, refills on the sim and UR10 backends."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest

from tamp.backends.sim import SimBackend
from tamp.backends.ur10 import FakeGripper
from tamp.build import ask_refill, main
from tamp.errors import Interrupted, TampError
from tamp.pipeline import BuildOptions, build
from tamp.plan import batched, pickup_plan, plan_structure, report_dict, with_batch
from tamp.scene import STORE_Y
from tamp.sim_scene import build_sim_scene
from tamp.spec import load_spec, parse_spec
from tamp.world import HOME_Q
from tests.backends.test_ur10 import fake_backend
from tests.tamp.conftest import shipped_path

ONE_POCKET = {"pickup_table": {"center": [0.0, -0.75, 0.0], "size": [0.2, 0.2]}}  # one 0.12 m grid slot
TWO_POCKETS = {"pickup_table": {"center": [0.0, -0.75, 0.0], "size": [0.3, 0.2]}}


def _stack_one_pocket():
    return parse_spec(
        {
            "name": "stack_one_pocket",
            "scene": ONE_POCKET,
            "blocks": [
                {"id": "base", "type": "rect", "position": [0.0, 0.0, 0.025]},
                {"id": "top", "type": "rect", "position": [0.0, 0.0, 0.075], "rotation": [0, 0, 90]},
            ],
        },
        source="stack_one_pocket.yaml",
    )


def test_batches_share_the_pockets_in_pickup_order():
    s = parse_spec(
        {
            "scene": TWO_POCKETS,
            "blocks": [{"id": f"b{i}", "type": "rect", "position": [0.0, -0.15 + 0.15 * i, 0.025]} for i in range(3)],
        }
    )
    scene = s.scene
    assert scene.capacity == 2 and scene.batches() == (("b0", "b1"), ("b2",))
    xy = scene.pocket_assignment()
    assert xy["b2"] == xy["b0"] != xy["b1"]  # the second batch reuses the first pocket
    assert [scene.pocket_index(b) for b in s.ids] == [0, 1, 0]
    # Planned: the first batch on the table, the second in the store, far from the arm.
    view = batched(s, ["b0", "b1", "b2"])
    assert view.scene.loaded_batch == 0 and view.scene.stored("b2") and not view.scene.stored("b0")
    assert view.pocket_pose("b2")[1, 3] <= STORE_Y and np.allclose(view.pocket_pose("b0"), s.pocket_pose("b0"))
    loaded = with_batch(view, 1)
    assert np.allclose(loaded.pocket_pose("b2"), s.pocket_pose("b2")) and loaded.scene.stored("b0")


def test_pockets_follow_the_construction_order_when_it_is_not_the_spec_order():
    # rect_cantilever's spec order (pier, arm, tip, weight) fails at tip; with two pockets the
    # batches follow the order that stands.
    s = load_spec(shipped_path("rect_cantilever.yaml"))
    small = parse_spec({**_spec_dict(s), "scene": TWO_POCKETS}, source="cantilever_two_pockets.yaml")
    outcome = plan_structure(small)
    assert [st.block_id for st in outcome.order.order] == ["pier", "arm", "weight", "tip"]
    assert outcome.structure.scene.batches() == (("pier", "arm"), ("weight", "tip"))
    plan = pickup_plan(outcome.structure)
    assert plan["pockets"] == 2
    assert [[(b["block"], b["pocket"]) for b in batch["blocks"]] for batch in plan["batches"]] == [
        [("pier", 0), ("arm", 1)],
        [("weight", 0), ("tip", 1)],
    ]


def _spec_dict(s):
    return {
        "blocks": [
            {"id": b.id, "type": b.type.name, "position": list(b.position), "rotation": list(b.rotation_deg)}
            for b in s.blocks
        ]
    }


def test_the_long_wall_plans_in_batches_and_every_block_has_one_pocket(planned):
    out = planned["running_bond_long.yaml"]
    rep = report_dict(out)
    batches = rep["pickup"]["batches"]
    assert len(out.structure.blocks) > rep["pickup"]["pockets"] == 24 and len(batches) >= 2
    assert [b["block"] for batch in batches for b in batch["blocks"]] == rep["order"]
    for batch in batches:
        pockets = [b["pocket"] for b in batch["blocks"]]
        assert len(set(pockets)) == len(pockets) <= 24  # no pocket twice in one batch


def test_plan_only_accepts_more_blocks_than_pockets(tmp_path, capsys):
    spec = tmp_path / "three.yaml"
    spec.write_text(
        "scene: {pickup_table: {center: [0.0, -0.75, 0.0], size: [0.3, 0.2]}}\nblocks:\n"
        + "".join(f"  - {{id: b{i}, type: rect, position: [0.0, {-0.15 + 0.15 * i:.2f}, 0.025]}}\n" for i in range(3))
    )
    assert main([str(spec), "--plan-only", "--out", str(tmp_path / "out"), "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "2 batches of 2, 1 blocks" in out
    plan = json.loads((tmp_path / "out" / "plan.json").read_text())
    assert [len(b["blocks"]) for b in plan["pickup"]["batches"]] == [2, 1]


def test_a_structure_in_batches_must_say_which_batch_is_loaded():
    s = _stack_one_pocket()
    b, _c, _r = fake_backend(gripper_driver=FakeGripper(), place_force_threshold=None)
    with pytest.raises(TampError, match="does not say which batch is on the table"):
        build(s, b, options=BuildOptions(observe_blocks=False, progress=False))


def test_the_operator_is_asked_to_refill_on_a_backend_that_cannot(monkeypatch):
    s = batched(_stack_one_pocket(), ["base", "top"])
    asked = []
    b, _c, r = fake_backend(gripper_driver=FakeGripper(), place_force_threshold=None)
    r.q = np.array(HOME_Q)
    opts = BuildOptions(observe_blocks=False, progress=False, on_refill=lambda k, p: asked.append((k, p)))
    report = build(s, b, options=opts)
    assert report.success, report.table()
    assert asked == [(1, [("top", 0, s.scene.pocket_assignment()["top"])])]
    assert b.planning_world.structure.scene.loaded_batch == 1  # the UR10 validates against the refilled table
    # Nobody to ask: the build stops before the second batch, naming it.
    b2, _c2, r2 = fake_backend(gripper_driver=FakeGripper(), place_force_threshold=None)
    r2.q = np.array(HOME_Q)
    with pytest.raises(TampError, match="batch 2 of 2 must be put on the pickup table"):
        build(s, b2, options=BuildOptions(observe_blocks=False, progress=False))


def test_the_refill_prompt_names_each_pocket_and_end_of_input_stops(monkeypatch, capsys):
    monkeypatch.setattr("sys.stdin", io.StringIO("\n"))
    ask_refill(1, [("top", 0, (0.0, -0.75))])
    out = capsys.readouterr().out
    assert "batch 2" in out and "top" in out and "pocket 0" in out and "(0.000, -0.750)" in out
    monkeypatch.setattr("sys.stdin", io.StringIO(""))
    with pytest.raises(Interrupted, match="no answer from the operator") as exc:
        ask_refill(1, [("top", 0, (0.0, -0.75))])
    assert exc.value.exit_status == 2


def test_the_sim_backend_refills_the_table_and_builds_more_blocks_than_pockets():
    s = batched(_stack_one_pocket(), ["base", "top"])
    told = []
    with SimBackend(scene_builder=lambda c: build_sim_scene(c, s)) as backend:
        assert backend.block_poses()["top"][1, 3] <= STORE_Y  # waiting in the store
        opts = BuildOptions(progress=False, on_refill=lambda k, p: told.append(k))
        report = build(s, backend, order=None, options=opts)
    assert told == [1]
    assert report.success, report.table()
    assert all(b.pos_err_mm is not None and b.pos_err_mm <= 2.0 for b in report.blocks), report.table()
