"""The hooked SL target (the second block of every SL column of a build) in the placing env: the
geometric check that admits it, its raised grasp, the structure-aware options its episodes give a
hand-written controller, and that with them the controller places it where without them it cannot."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from skills.grasp import grasps_for_target, place_grasp_candidates
from skills.placing import PlaceBlockEnv, PlaceEnvConfig, train
from skills.placing import evaluate as evaluate_place
from skills.placing.evaluate import evaluate
from skills.placing.guarded import CONTACT_FORCE, LEAN_CONTACT_FORCE, GuardedPlacer
from skills.placing.scripted import LIMIT_RELEASE_STEPS, ScriptedPlacer
from skills.placing.structure import LEAN_RELEASE_TOL, release_opening
from skills.placing.targets import SL_COLUMN_HOOK, SL_HOOK_GRASP, check_target, target_configs
from tamp.spec import load_spec

HOOK_KW = {"block": "sl", "wrench_obs": True, "targets": "hooked"}


def test_the_hooked_family_is_the_column_hook_of_the_shipped_specs():
    (hook,) = target_configs("sl", "hooked")
    assert hook.name == SL_COLUMN_HOOK
    # s1 of sl_tower, in the frame of s0 (both upright): turned 180 degrees, 30 mm over, one cube up.
    spec = load_spec("specs/sl_tower.yaml")
    T0, T1 = (np.asarray(spec.block(b).T_place_block, dtype=float) for b in ("s0", "s1"))
    np.testing.assert_allclose(np.linalg.inv(T0) @ T1, hook.T_base_held, atol=1e-9)
    # The resting check rejects it (its centre of mass is beyond what it rests on), the hooked one admits it.
    assert check_target("sl", hook) == "the held block's centre of mass is not over its support"
    assert check_target("sl", hook, hooked=True) == ""
    # Held as the block type's region holds it, a finger would go into the block below.
    assert (
        check_target("sl", dataclasses.replace(hook, grasp=None), hooked=True) == "the fingers would hit the base block"
    )
    # It is held as a build's grasp planner holds s1: the same axes, place and width.
    assert hook.grasp == SL_HOOK_GRASP
    world = {"s0": np.asarray(spec.world_pose("s0"), dtype=float)}
    keep, why = grasps_for_target(spec, "s1", world, place_grasp_candidates(spec.block("s1").type))
    first = np.asarray(keep[0].T_block_tcp, dtype=float)
    assert why == "" and keep[0].width == SL_HOOK_GRASP.width
    np.testing.assert_allclose(np.abs(first[:3, :3]), np.abs(np.array(SL_HOOK_GRASP.R_block_tcp)), atol=1e-9)
    np.testing.assert_allclose(first[:2, 3], SL_HOOK_GRASP.origin[:2], atol=1e-9)
    assert abs(first[2, 3] - np.mean(SL_HOOK_GRASP.up_range)) <= 0.003


def test_families_keep_the_resting_targets_and_name_a_bad_one():
    resting = target_configs("sl")
    assert target_configs("sl", "resting") == resting and len(resting) == 16
    assert target_configs("sl", "all") == resting + target_configs("sl", "hooked")
    for c in resting:
        assert check_target("sl", c, hooked=True) == "the held block rests on the base block without leaning on it"
    assert target_configs("rect", "hooked") == ()
    with pytest.raises(ValueError, match="no hooked targets"):
        PlaceEnvConfig(block="rect", targets="hooked")
    with pytest.raises(ValueError, match="did you mean 'hooked'"):
        PlaceEnvConfig(block="sl", targets="hooke")
    # A configuration of any family can be named.
    assert PlaceEnvConfig(block="sl", configurations=(SL_COLUMN_HOOK,)).configurations == (SL_COLUMN_HOOK,)
    with pytest.raises(ValueError, match="unknown target configuration"):
        PlaceEnvConfig(block="sl", configurations=("interlock_yaw90_x+2_y+0",))


def test_hooked_episodes_give_the_options_a_build_gives_that_placement():
    env = PlaceBlockEnv(**HOOK_KW)
    try:
        _, _ = env.reset(seed=1001000)
        assert env.episode.config.name == SL_COLUMN_HOOK
        h = float(env.episode.grasp[2, 3])  # TCP height in the block frame
        assert SL_HOOK_GRASP.up_range[0] <= h <= SL_HOOK_GRASP.up_range[1] and env.episode.width == 0.06
        opts = env.task_options
        # Aligned 5 mm above the top of the block below (its lower layer ends 30 mm under that top).
        assert opts["approach_height"] == pytest.approx(0.035)
        assert opts["near_height"] == opts["approach_height"] and opts["align_tol"] == 0.0005
        # Let go against the wall it leans on, fingers opened 8 mm a side.
        assert opts["offset_kept"] == 0.0 and opts["release_tol"] == LEAN_RELEASE_TOL and opts["leans"] is True
        assert 0.0009 < float(np.linalg.norm(opts["offset"])) < 0.0015
        # The fingers squeeze the 60 mm grasp and open 8 mm a side from it.
        assert opts["width"] == 0.06 and opts["release_opening"] == pytest.approx(release_opening(0.06))
    finally:
        env.close()
    resting = PlaceBlockEnv(block="sl", wrench_obs=True)
    try:
        resting.reset(seed=1001000)
        assert resting.task_options == {}
    finally:
        resting.close()


def test_for_task_gives_way_to_the_task_but_keeps_what_was_asked():
    cfg = PlaceEnvConfig.from_dict(HOOK_KW)
    g = GuardedPlacer.for_config(cfg, release_lift=0.001)
    assert g.for_task({}) is g
    t = g.for_task({"approach_height": 0.035, "near_speed": 0.05, "release_lift": 0.0})
    assert isinstance(t, GuardedPlacer) and t is not g
    assert t.approach_height == 0.035 and t.near_speed == 0.05  # the task's, over the defaults
    assert t.release_lift == 0.001 and t.gain == g.gain  # what it was made with
    s = ScriptedPlacer(block="sl", align_tol=0.003).for_task({"align_tol": 0.0005, "near_height": 0.02})
    assert s.align_tol == 0.003 and s.near_height == 0.02


def test_with_the_task_options_the_hook_is_placed_and_without_them_it_is_not():
    kw = {**HOOK_KW, "uncertainty": "none"}
    policy = ScriptedPlacer.for_config(PlaceEnvConfig.from_dict(kw))
    res = evaluate(policy, block="sl", episodes=8, seed=1001000, env_kwargs=kw, progress=False)
    assert res["success_rate"] >= 0.85 and res["mean_pos_err_mm"] < 1.0

    class Blind:
        """The same controller, deaf to the task's options (as every controller was before them)."""

        def __call__(self, obs: np.ndarray) -> np.ndarray:
            return policy(obs)

    blind = evaluate(Blind(), block="sl", episodes=8, seed=1001000, env_kwargs=kw, progress=False)
    # It strikes the block below on the way in (20 mm up, not 35) and lets go off the wall.
    assert blind["success_rate"] <= 0.5 and blind["mean_pos_err_mm"] > 5.0


def test_a_block_that_leans_takes_a_firmer_push_for_contact():
    """A single 1 N-noise reading passes 2 N by chance; let go millimetres above its seat, a hooked block
    tips. The guarded controller takes LEAN_CONTACT_FORCE for a block that leans, 2 N for any other, and a
    contact force it was made with wins."""
    env = PlaceBlockEnv(**HOOK_KW)
    try:
        env.reset(seed=1001000)
        hooked = env.task_options
    finally:
        env.close()
    cfg = PlaceEnvConfig.from_dict({**HOOK_KW, "uncertainty": "cell"})
    plain = GuardedPlacer.for_config(cfg)
    assert plain.contact_force == CONTACT_FORCE == 2.0 and not plain.leans
    leaning = plain.for_task(hooked)
    assert leaning.leans and leaning.contact_force == LEAN_CONTACT_FORCE > CONTACT_FORCE
    assert GuardedPlacer.for_config(cfg, contact_force=2.5).for_task(hooked).contact_force == 2.5
    # The scripted controller takes the same options (it places a leaning block like any other).
    assert ScriptedPlacer.for_config(cfg).for_task(hooked).leans


def test_a_hook_still_held_near_the_time_limit_is_let_go_in_time():
    """The careful release (8 mm a side, slow retreat) needs about 12 control steps to count as let go.
    Under ``cell`` the hook's guarded descent on seed 1001003 feels contact only 9 steps before the limit:
    with the limit's release 3 steps before it (the earlier value) that is when it lets go, and the block is
    still in the fingers when the episode ends; let go LIMIT_RELEASE_STEPS before the limit, it is released
    and placed."""
    kw = {**HOOK_KW, "uncertainty": "cell", "estimator": "kalman"}
    env = PlaceBlockEnv(**kw)
    try:
        outcome = {}
        for steps in (3, LIMIT_RELEASE_STEPS):
            obs, _ = env.reset(seed=1001003)
            policy = GuardedPlacer.for_config(PlaceEnvConfig.from_dict(kw), limit_release_steps=steps)
            policy = policy.for_task(env.task_options)
            latched_at, t, done = None, 0, False
            while not done:
                obs, _, terminated, truncated, info = env.step(policy(obs))
                if latched_at is None and policy.latched:
                    latched_at = t
                t, done = t + 1, terminated or truncated
            outcome[steps] = (latched_at, t, bool(info["released"]), bool(info["is_success"]))
        latched_at, t, released, placed = outcome[3]
        assert 60 - LIMIT_RELEASE_STEPS < latched_at < 57 and t == 60 and not released and not placed
        assert outcome[LIMIT_RELEASE_STEPS] == (60 - LIMIT_RELEASE_STEPS, 60, True, True)
    finally:
        env.close()


def test_the_clis_take_the_target_family(tmp_path):
    out = tmp_path / "r.json"
    rc = evaluate_place.main(["--policy", "guarded", "--block", "sl", "--targets", "hooked", "--episodes", "2",
                              "--json", str(out), "--no-progress"])  # fmt: skip
    assert rc == 0
    res = json.loads(out.read_text())
    assert res["env_kwargs"]["targets"] == "hooked" and set(res["per_target"]) == {SL_COLUMN_HOOK}
    cfg = train.config_from_args(train._parser().parse_args(["--block", "sl", "--over", "guarded", "--targets",
                                                              "hooked", "--out", str(tmp_path / "run")]))  # fmt: skip
    assert cfg.env_kwargs["targets"] == "hooked"
    assert evaluate_place.main(["--policy", "scripted", "--block", "rect", "--targets", "hooked"]) == 2
