"""The build report does not understate a failure (issue 22): errors at placement and at the end,
the movement of every placed block after its placement, failed/disturbed counts, collapse, exit status."""

from __future__ import annotations

import json

import pybullet as p
import pytest

from skills.place import PlaceSkill
from tamp import build as build_cli
from tamp.backends.sim import SimBackend
from tamp.build import resolve_spec
from tamp.pipeline import BuildOptions, _progress, build
from tamp.report import REPORT_VERSION, BlockOutcome, BuildReport
from tamp.sim_scene import build_sim_scene
from tamp.spec import load_spec


def _shift(backend: SimBackend, bid: str, dx: float) -> None:
    body = backend.block_body(bid)
    pos, quat = p.getBasePositionAndOrientation(body, physicsClientId=backend.client)
    p.resetBasePositionAndOrientation(body, (pos[0] + dx, pos[1], pos[2]), quat, physicsClientId=backend.client)


def _land_base_off(monkeypatch, dx: float) -> None:  # noqa: ANN001
    """Every placement of the stack's "base" ends with it shifted ``dx`` (m) in x, as if it landed there."""
    original = PlaceSkill.execute

    def landed_off(self, result, backend):  # noqa: ANN001, ANN202
        out = original(self, result, backend)
        if result.data["placement"].block_id == "base":
            _shift(backend, "base", dx)
        return out

    monkeypatch.setattr(PlaceSkill, "execute", landed_off)


def _shift_base_at_top_grasp(dx: float):  # noqa: ANN202
    """An ``on_step`` hook that shifts the placed "base" ``dx`` (m) in x as the top block is grasped."""

    def shift(bid: str, skill: str) -> None:
        if (bid, skill) == ("top", "grasp"):
            _shift(holder["backend"], "base", dx)

    return shift


def _build(structure, on_step=None, max_repairs=2):  # noqa: ANN001, ANN202
    opts = BuildOptions(place_policy="scripted", progress=False, on_step=on_step, max_repairs=max_repairs)
    with SimBackend(scene_builder=lambda c: build_sim_scene(c, structure)) as backend:
        holder["backend"] = backend
        return build(structure, backend, options=opts)


holder: dict = {}


@pytest.fixture(scope="module")
def stack():
    return load_spec(resolve_spec("rect_stack_2"))


def test_a_block_pushed_off_after_its_placement_is_disturbed_and_fails_the_build(stack) -> None:
    rep = _build(stack, _shift_base_at_top_grasp(0.003))  # 3 mm: inside the 5 mm tolerance, but moved
    base = rep.blocks[0]
    assert base.id == "base" and base.pos_err_mm_at_place is not None and base.pos_err_mm_at_place < 1.0
    assert base.moved_after_place_mm == pytest.approx(3.0, abs=0.5)
    assert base.disturbed and rep.blocks_disturbed >= 1
    assert rep.max_disturbance_mm >= 2.5
    assert not rep.success, rep.table()
    assert "*" in rep.table()  # disturbed blocks are marked
    d = json.loads(json.dumps(rep.to_dict()))
    assert d["report_version"] == REPORT_VERSION and d["blocks_disturbed"] >= 1


def test_a_block_landing_outside_tolerance_fails_and_nothing_is_built_on_it(stack, monkeypatch) -> None:
    _land_base_off(monkeypatch, 0.008)  # it "lands" 8 mm off
    rep = _build(stack, max_repairs=0)  # (tests/test_build_repair.py re-places a block that landed off)
    (base,) = rep.blocks  # the build stopped: the top block is not placed on a failed block (issue 14)
    assert base.pos_err_mm_at_place == pytest.approx(8.0, abs=1.0) and not base.success
    assert rep.check_stop is not None and rep.check_stop["block"] == "base" and "'base'" in rep.message
    assert rep.blocks_failed == 2 and not rep.success
    assert rep.max_pos_err_mm >= 7.0


def test_collapse_and_unreached_blocks_are_counted() -> None:
    rep = BuildReport(spec="s", backend="sim", order=["a", "b", "c"])
    rep.blocks = [BlockOutcome("a", True, pos_err_mm=25.0, rot_err_deg=1.0, pos_err_mm_at_place=0.2,
                               moved_after_place_mm=25.0, disturbed=True),
                  BlockOutcome("b", False, pos_err_mm=3.0, rot_err_deg=1.0)]  # fmt: skip
    rep.finish()
    assert rep.collapsed and rep.blocks_failed == 2 and rep.blocks_disturbed == 1 and not rep.success
    assert rep.max_disturbance_mm == 25.0


def test_the_cli_exits_non_zero_for_a_disturbed_build(monkeypatch, stack, tmp_path) -> None:
    def fake_build(structure, backend, **_):  # noqa: ANN001, ANN202
        rep = BuildReport(spec="s", backend="sim", order=["base"])
        rep.blocks = [BlockOutcome("base", True, pos_err_mm=1.5, rot_err_deg=0.1, pos_err_mm_at_place=0.1,
                                   moved_after_place_mm=1.4, disturbed=True)]  # fmt: skip
        rep.finish()
        return rep

    monkeypatch.setattr(build_cli, "build", fake_build)
    rc = build_cli.main([str(resolve_spec("rect_stack_2")), "--backend", "sim", "--no-progress", "--out",
                         str(tmp_path / "o"), "--report", str(tmp_path / "r.json")])  # fmt: skip
    assert rc == 1
    assert json.loads((tmp_path / "r.json").read_text())["blocks_disturbed"] == 1


def test_a_block_pressed_into_its_seat_by_a_later_block_is_settled_not_disturbed(stack, monkeypatch) -> None:
    # The base lands 2.5 mm off (inside the 5 mm tolerance); as the top block is grasped it is put back on
    # its target: it moved 2.5 mm, but towards where it belongs (as a tilted SL block pressed flat by the
    # next one in mixed_field does), so the build goes on and succeeds.
    _land_base_off(monkeypatch, 0.0025)
    rep = _build(stack, _shift_base_at_top_grasp(-0.0025), max_repairs=0)
    base = rep.blocks[0]
    assert base.pos_err_mm_at_place == pytest.approx(2.5, abs=0.5)
    assert base.moved_after_place_mm == pytest.approx(2.5, abs=0.5) and base.pos_err_mm < 0.5
    assert base.settled and not base.disturbed
    assert rep.blocks_settled == 1 and rep.blocks_disturbed == 0
    assert rep.success, rep.table()
    assert rep.max_disturbance_mm >= 2.0  # the movement is still reported
    assert "~" in rep.table()


def test_a_block_pushed_further_from_its_target_is_disturbed_even_within_tolerance(stack, monkeypatch) -> None:
    # The same 2.5 mm landing, then pushed 2 mm further the same way: 4.5 mm off, still inside 5 mm,
    # but moved away from its target -- disturbed, and the build stops.
    _land_base_off(monkeypatch, 0.0025)
    rep = _build(stack, _shift_base_at_top_grasp(0.002), max_repairs=0)
    base = rep.blocks[0]
    assert base.disturbed and not base.settled
    assert not rep.success and rep.blocks_disturbed == 1


def test_the_progress_bar_counts_a_repaired_block_once() -> None:
    bar = _progress(["a", "b", "c"], enabled=True)
    for bid in ("a", "b", "a", "b", "c"):  # 'a' picked up again by a repair after 'b'
        bar.set(bid, "grasp")
    bar.close()
    assert bar.bar is not None and bar.bar.n == 3 and bar.counted == {"a", "b", "c"}
