"""The shipped placing policies (``td3``: residuals over the guarded controller, trained under the
``cell`` model) load, give the actions recorded when they were shipped, and on the first 20 held-out
episodes under ``cell`` reach the accuracy recorded next to them within a tolerance that a missing
policy, or one that steers the arm off (a wrong or rescaled residual), cannot meet."""

from __future__ import annotations

import json

import numpy as np
import pytest

from skills.place import PolicyMissing, load_policy, shipped_policy
from skills.placing.evaluate import evaluate
from skills.placing.structure import STRUCTURE_GATE_MARGIN, residual_gate_for, support_block

BLOCKS = ["rect", "sl"]


@pytest.mark.parametrize("block", BLOCKS)
def test_shipped_policy_is_there_with_its_record(block):
    zip_path = shipped_policy(block)
    assert zip_path.is_file(), f"{zip_path} missing"
    env = json.loads(zip_path.with_name(f"place_{block}.env.json").read_text())
    assert env["block"] == block
    meta = json.loads(zip_path.with_name(f"place_{block}.train.json").read_text())
    for key in ("command", "seed", "steps", "steps_trained", "wall_s", "eval", "eval_by_uncertainty"):
        assert key in meta
    assert meta["steps_trained"] > 0 and meta["wall_s"] > 0 and meta["eval"]["episodes"] >= 1000
    assert meta["uncertainty"] == "cell" and set(meta["eval_by_uncertainty"]) == {"cell", "none"}
    assert "uncertainty" not in env  # the backend's cell decides where it places, not the policy file
    assert env["residual_base"] == "guarded" and env["wrench_obs"] and env["prev_action_obs"]


@pytest.mark.parametrize("block", BLOCKS)
def test_shipped_policy_reaches_its_recorded_accuracy(block):
    predictor, env_kwargs, name = load_policy("td3", block)
    assert name == f"place_{block}.pt"
    meta = json.loads(shipped_policy(block).with_name(f"place_{block}.train.json").read_text())
    stated = meta["eval_first_20"]
    assert stated["uncertainty"] == "cell" and stated["episodes"] == 20
    res = evaluate(predictor, block=block, episodes=20, env_kwargs={**env_kwargs, "uncertainty": "cell"},
                   progress=False)  # fmt: skip
    assert res["mean_pos_err_mm"] <= max(1.5 * stated["mean_pos_err_mm"], stated["mean_pos_err_mm"] + 0.5)
    assert res["success_rate"] >= stated["success_rate"] - 0.1


@pytest.mark.parametrize("block", BLOCKS)
def test_shipped_policy_gives_its_recorded_actions(block):
    # The residual is small (0.005 of the TCP speed limits) on top of the guarded controller, so
    # the accuracy check alone cannot tell the shipped weights from others: the
    # actions recorded when it was shipped can.  On the recorded observations the
    # weights must give the recorded actions on any machine; from the env's own
    # first observations, which differ across CPUs in PyBullet's last digits, about
    # those actions (a different policy is off by tenths).
    from skills.placing.ship import actions_on, reference_actions

    predictor, env_kwargs, _ = load_policy("td3", block)
    meta = json.loads(shipped_policy(block).with_name(f"place_{block}.train.json").read_text())
    recorded = np.array(meta["reference_actions"])
    assert recorded.shape == (5, 7)
    assert np.abs(recorded[:, :6]).max() > 1e-3  # a learned residual, not the zero-initialised start
    assert np.allclose(actions_on(predictor, meta["reference_observations"]), recorded, atol=1e-4)
    assert np.allclose(reference_actions(predictor, env_kwargs), recorded, atol=0.02)


def test_missing_policy_is_a_clear_error(tmp_path):
    with pytest.raises(PolicyMissing, match="train_place"):
        load_policy(str(tmp_path / "nope.zip"), "rect")
    # asked-for fallback to the script
    predictor, _, name = load_policy(str(tmp_path / "nope.zip"), "rect", fallback="scripted")
    assert name == "scripted"


def test_support_block_takes_the_block_below_or_a_virtual_one():
    from tamp.build import resolve_spec
    from tamp.spec import load_spec

    s = load_spec(resolve_spec("rect_stack_2"))
    base, T = support_block(s, "base", {})
    assert base is None
    assert T[2, 3] == pytest.approx(s.world_pose("base")[2, 3] - 0.05)  # virtual block right under it
    placed = {"base": s.world_pose("base")}
    base, T = support_block(s, "top", placed)
    assert base == "base"
    assert np.allclose(T, s.world_pose("base"))


def test_residual_gate_moves_out_with_the_hover_point_among_placed_blocks():

    # the placing env's own task: the trained gate unchanged
    assert residual_gate_for((0.02, 0.06), {"width": 0.05}) == pytest.approx((0.02, 0.06))
    # a neighbour 5 cm tall beside the target: hover 5.5 cm up, then the margin
    g = residual_gate_for((0.02, 0.06), {"approach_height": 0.055, "near_speed": 0.05})
    assert g == pytest.approx((0.055 + STRUCTURE_GATE_MARGIN, 0.095 + STRUCTURE_GATE_MARGIN))
    # sideways approach with an offset off a flush face
    g = residual_gate_for((0.02, 0.06), {"approach_height": 0.03, "approach": (1.0, 0.0, 0.0), "offset": (0.001, 0, 0)})
    assert g[0] == pytest.approx(0.02 + 0.01 + 0.001 + STRUCTURE_GATE_MARGIN) and g[1] - g[0] == pytest.approx(0.04)
