"""The shipped paper-formulation policy (``--policy paper``, rect; issue 13 item 4) loads, gives the
actions recorded when it was shipped, and on the first 20 held-out episodes places about as accurately as
recorded: within a tolerance that its behaviour clone alone (35 mm), an untrained actor (hundreds of mm)
or a missing file cannot meet."""

from __future__ import annotations

import json

import numpy as np

from skills.placing.evaluate import evaluate
from skills.placing.goal import LatchedPolicy
from skills.placing.policies import POLICY_DIR, load_policy, shipped_files, shipped_policy
from skills.placing.policy_file import read_sha256sums


def _record() -> dict:
    return json.loads(shipped_policy("rect", name="paper").with_name("place_rect_paper.train.json").read_text())


def test_the_paper_policy_ships_with_its_record_and_checksums():
    recorded = read_sha256sums(POLICY_DIR / "SHA256SUMS")
    for name in shipped_files("rect", "paper"):
        assert (POLICY_DIR / name).is_file() and name in recorded
    meta = _record()
    assert meta["config"]["env_kwargs"] == {"action_space": "joint", "residual": False}  # the paper's actions
    assert meta["uncertainty"] == "none" and meta["eval"]["episodes"] >= 1000
    assert meta["steps"] + meta["demonstrations"]["steps"] <= 2_000_000  # the budget
    assert meta["eval"]["mean_pos_err_mm"] <= 8.0  # the paper's 8 mm, on 1,000 held-out episodes


def test_the_paper_policy_gives_its_recorded_actions():
    from skills.placing.ship import actions_on, reference_actions

    predictor, env_kwargs, name = load_policy("paper", "rect")
    assert isinstance(predictor, LatchedPolicy) and name == "place_rect_paper.pt"
    meta = _record()
    recorded = np.array(meta["reference_actions"])
    assert recorded.shape == (5, 7) and np.abs(recorded[:, :6]).max() > 0.05  # joint velocities, not zeros
    assert np.allclose(actions_on(predictor, meta["reference_observations"]), recorded, atol=1e-4)
    assert np.allclose(reference_actions(predictor, env_kwargs), recorded, atol=0.02)


def test_the_paper_policy_reaches_its_recorded_accuracy_on_20_held_out_episodes():
    predictor, env_kwargs, _ = load_policy("paper", "rect")
    stated = _record()["eval_first_20"]
    res = evaluate(predictor, block="rect", episodes=20, env_kwargs=env_kwargs, progress=False)
    assert res["mean_pos_err_mm"] <= 1.5 * stated["mean_pos_err_mm"] + 1.0
    assert res["success_rate"] >= stated["success_rate"] - 0.2
