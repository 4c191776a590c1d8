"""The placing env's uncertainty model (issue 12): presets, parsing, the per-episode draw, each
knob changing what it names and nothing else, ``none`` equal to the env before the model,
scoring on the true poses, and :meth:`PlaceBlockEnv.attach` taking a draw."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import gymnasium
import numpy as np
import pybullet as p
import pytest

import skills  # noqa: F401  (registers tamp/PlaceBlock-v0)
from robots.assembly import load_robot
from skills import PlaceSkill
from skills.placing import OBS_LAYOUT, PRESETS, PlaceBlockEnv, PlaceEnvConfig, ScriptedPlacer, Uncertainty
from skills.placing.targets import GRASPS
from skills.placing.uncertainty import CELL, NONE
from tamp.blocks import BUILTIN_TYPES
from tamp.geometry import quat_xyzw_from_matrix
from tamp.spec import load_spec

DATA = Path(__file__).resolve().parent / "data" / "place_rollouts_none.npz"
SEED = 1_000_003
HOLD = np.array([0.0] * 6 + [1.0], dtype=np.float32)


@pytest.fixture(scope="module")
def none_obs() -> tuple[np.ndarray, dict]:
    env = PlaceBlockEnv(block="rect")
    obs, info = env.reset(seed=SEED)
    env.close()
    return obs, info


def _reset(**unc) -> tuple[PlaceBlockEnv, np.ndarray, dict]:
    env = PlaceBlockEnv(block="rect", uncertainty=unc)
    obs, info = env.reset(seed=SEED)
    return env, obs, info


def _differs(a: np.ndarray, b: np.ndarray) -> set[str]:
    """The observation fields in which a and b differ."""
    return {name for name, sl in OBS_LAYOUT.slices.items() if not np.array_equal(a[sl], b[sl])}


# -- presets and parsing -------------------------------------------------------------------


def test_presets_are_the_issues():
    assert set(PRESETS) == {"none", "cell", "cell_camera"}
    assert PRESETS["none"].is_none
    c = PRESETS["cell"]
    assert (c.table_height, c.in_hand, c.obs_pos_noise, c.latency_steps) == (0.003, 0.003, 0.001, 1)
    assert c.friction_scale == (0.5, 1.5) and c.mass_scale == (0.5, 2.0) and c.mass_spread == 0.1
    assert c.pose_bias_xy == 0.0 and c.pose_bias_yaw == 0.0
    cc = PRESETS["cell_camera"]
    assert dataclasses.replace(cc, pose_bias_xy=0.0, pose_bias_yaw=0.0) == c
    assert cc.pose_bias_xy == 0.001 and cc.pose_bias_yaw == pytest.approx(math.radians(1.0))


def test_parse_names_a_bad_preset_or_field():
    with pytest.raises(ValueError, match=r"unknown uncertainty preset 'cel'.*did you mean 'cell'"):
        Uncertainty.from_name("cel")
    with pytest.raises(ValueError, match="did you mean 'latency_steps'"):
        Uncertainty.parse({"latency_step": 1})
    with pytest.raises(ValueError, match="latency_steps"):
        Uncertainty(latency_steps=-1)
    u = Uncertainty.parse({"preset": "cell", "latency_steps": 2})
    assert u.latency_steps == 2 and u.table_height == 0.003
    assert Uncertainty.parse(None) == NONE and Uncertainty.parse("cell") == CELL


def test_config_keeps_the_uncertainty_json_able():
    assert PlaceEnvConfig().uncertainty == "none"
    cfg = PlaceEnvConfig(uncertainty=CELL)
    assert cfg.uncertainty == "cell"
    cfg = PlaceEnvConfig(uncertainty={"latency_steps": 1})
    d = json.loads(json.dumps(cfg.to_dict()))
    assert PlaceEnvConfig.from_dict(d) == cfg and cfg.uncertainty_model == Uncertainty(latency_steps=1)
    with pytest.raises(ValueError, match="cell"):
        PlaceEnvConfig(uncertainty="cel")


def test_gymnasium_make_takes_the_option():
    env = gymnasium.make("tamp/PlaceBlock-v0", uncertainty="cell")
    obs, _ = env.reset(seed=SEED)
    assert env.unwrapped.uncertainty == CELL and obs.shape == (OBS_LAYOUT.size,)
    env.close()


def test_draw_depends_on_the_seed_alone_and_knobs_do_not_share_draws():
    a, b = CELL.draw(5), CELL.draw(5)
    assert a == b and CELL.draw(6) != a
    assert abs(a.table_dz) <= 0.003 and abs(a.in_hand_dz) <= 0.003 and 0.5 <= a.friction <= 1.5
    alone = Uncertainty(table_height=0.003).draw(5)
    assert alone.table_dz == a.table_dz and alone.in_hand_dz == 0.0 and alone.friction == 1.0


def test_the_cells_blocks_share_one_mass_factor_and_differ_by_their_own_spread():
    draws = [CELL.draw(s) for s in range(200)]
    cells = np.array([d.mass_cell for d in draws])
    assert cells.min() < 0.6 and cells.max() > 1.9 and np.all((cells >= 0.5) & (cells <= 2.0))
    for d in draws:
        assert d.mass_held == pytest.approx(d.mass_cell * d.mass_own)
        assert 0.9 <= d.mass_held / d.mass_cell <= 1.1 and 0.9 <= d.mass_base / d.mass_cell <= 1.1
    ratios = np.array([d.mass_held / d.mass_base for d in draws])
    assert ratios.min() >= 0.9 / 1.1 and ratios.max() <= 1.1 / 0.9 and ratios.std() > 0.03
    # The spread is drawn after everything else: switching it off changes no other draw.
    alike = dataclasses.replace(CELL, mass_spread=0.0).draw(5)
    d = CELL.draw(5)
    assert alike.mass_held == alike.mass_base == alike.mass_cell == d.mass_cell
    assert (alike.table_dz, alike.in_hand_dz, alike.friction, alike.noise_seed) == (
        d.table_dz, d.in_hand_dz, d.friction, d.noise_seed)  # fmt: skip
    with pytest.raises(ValueError, match="mass_spread"):
        Uncertainty(mass_spread=1.0)


def test_a_build_gives_every_block_the_cells_mass_factor_and_its_own_spread():
    skill = PlaceSkill(policy="guarded", uncertainty="cell", seed=3)
    first, on_first, on_second = skill._draw(0), skill._draw(1, 0), skill._draw(2, 1)
    factor = CELL.draw(3).mass_cell
    assert {first.mass_cell, on_first.mass_cell, on_second.mass_cell} == {factor}
    # The block below weighs what it weighed when it was the one placed.
    assert on_first.mass_base == pytest.approx(first.mass_held)
    assert on_second.mass_base == pytest.approx(on_first.mass_held)
    assert first.mass_base == factor  # nothing below: the virtual base keeps the cell's factor
    assert on_first.mass_held != first.mass_held
    # Every other placed block gets the cell's factor and its own spread too (a counterweight).
    tower = load_spec("specs/sl_tower.yaml")
    placed = {"s0": None, "s1": None, "s2": None}
    assert skill._others(tower, "s3", "s2", placed) == (("s0", first.mass_held), ("s1", on_first.mass_held))
    assert PlaceSkill(policy="guarded", uncertainty="none")._others(tower, "s3", "s2", placed) == ()


def test_a_later_try_of_a_block_is_a_new_grasp_read_afresh():
    """Another attempt (or a repair) of the same block: new in-hand error and sensing noise, the rest its own;
    the first try is as before, and a new skill (a new build) starts again from the first."""
    skill = PlaceSkill(policy="guarded", uncertainty="cell", seed=3)
    first = skill._draw(1, 0)
    assert skill._next_try("s1") == 0 and skill._next_try("s1") == 1 and skill._next_try("s2") == 0
    again, third = skill._draw(1, 0, try_=1), skill._draw(1, 0, try_=2)
    assert len({first.noise_seed, again.noise_seed, third.noise_seed}) == 3
    assert len({first.in_hand_dz, again.in_hand_dz, third.in_hand_dz}) == 3
    kept = ("table_dz", "friction", "mass_cell", "mass_held", "mass_base", "bias_held")
    for d in (again, third):
        assert [getattr(d, k) for k in kept] == [getattr(first, k) for k in kept]
    assert PlaceSkill(policy="guarded", uncertainty="cell", seed=3)._next_try("s1") == 0


# -- none is today's env ---------------------------------------------------------------------


@pytest.mark.parametrize("block", ["rect", "sl"])
def test_none_rollouts_equal_the_ones_recorded_before_the_model(block):
    """Recorded with the env before issue 12 (tests/skills/data, exact_reset, scripted, 3 seeds;
    the SL entries again on 2026-12-21, when letting go began to drop the grip's cached contacts,
    ``RobotHandle.forget_finger_contacts``: the SL block ended 0.11-0.20 mm elsewhere, rect did not
    change; ``python tests/skills/test_uncertainty.py --record sl`` rewrites them).

    ``uncertainty="none"`` must be the env without the model, bit for bit, on any machine.
    Against the recording the rollouts are equal on the machine that recorded them; on other
    CPUs PyBullet's contact solver gives velocities that differ in the third decimal (seen:
    0.016 on an SL gripper entry) and joint angles that differ by a few mrad mid-episode, so
    there the poses are compared: positions within 0.5 mm, joint sines/cosines and rotation
    entries within 0.01 along the episode, the block within 0.1 mm at its end, and the same
    episode length."""
    ref = np.load(DATA)
    poses = [OBS_LAYOUT[n] for n in ("tcp_pos", "held_pos", "base_pos")]
    rots = [OBS_LAYOUT[n] for n in ("joint_sin", "joint_cos", "tcp_rot", "held_rot", "base_rot")]
    rollouts: dict[object, list[np.ndarray]] = {}
    for unc in (None, "none"):
        kw = {} if unc is None else {"uncertainty": unc}
        env = PlaceBlockEnv(block=block, exact_reset=True, **kw)
        pol = ScriptedPlacer.for_env(env)
        for seed in (1000000, 1000001, 7):
            obs, _ = env.reset(seed=seed)
            got, done = [obs], False
            while not done:
                obs, _, done, _, _ = env.step(pol(obs))
                got.append(obs)
            rollouts.setdefault(unc, []).append(np.array(got))
        env.close()
    for a, b in zip(rollouts[None], rollouts["none"], strict=True):
        np.testing.assert_array_equal(a, b)
    for got, seed in zip(rollouts["none"], (1000000, 1000001, 7), strict=True):
        want = ref[f"{block}_{seed}_obs"]
        assert got.shape == want.shape, (seed, got.shape, want.shape)
        for sl in poses:
            np.testing.assert_allclose(got[:, sl], want[:, sl], rtol=0, atol=5e-4)
        for sl in rots:
            np.testing.assert_allclose(got[:, sl], want[:, sl], rtol=0, atol=1e-2)
        held = OBS_LAYOUT["held_pos"]
        np.testing.assert_allclose(got[-1, held], want[-1, held], rtol=0, atol=1e-4)


# -- each knob changes what it names -----------------------------------------------------------


def test_table_height_shifts_the_observed_base_and_targets_only(none_obs):
    env, obs, info = _reset(table_height=0.003)
    dz = env.uncertainty_draw.table_dz
    assert abs(dz) > 1e-4
    assert _differs(obs, none_obs[0]) == {"base_pos", "held_target_pos", "base_target_pos"}
    for name in ("base_pos", "held_target_pos", "base_target_pos"):
        d = obs[OBS_LAYOUT[name]] - none_obs[0][OBS_LAYOUT[name]]
        assert d[:2] == pytest.approx([0.0, 0.0], abs=1e-6) and d[2] == pytest.approx(-dz, abs=1e-6)
    # Scoring on the true poses: the block at its true target costs nothing whatever is observed.
    env.set_block_pose("held", env.episode.T_held_target)
    assert env.pose_cost()["d2_held"] == pytest.approx(0.0, abs=1e-12)
    assert info["pos_err"] == none_obs[1]["pos_err"]
    env.close()


def test_in_hand_error_moves_the_true_block_not_its_observation(none_obs):
    env, obs, _info = _reset(in_hand=0.003)
    dz = env.uncertainty_draw.in_hand_dz
    assert abs(dz) > 1e-4
    assert _differs(obs, none_obs[0]) <= {"held_pos", "held_rot", "held_vel", "held_angvel", "joint_sin",
                                          "joint_cos", "joint_vel", "tcp_pos", "tcp_rot", "tcp_vel",
                                          "tcp_angvel", "gripper"}  # fmt: skip
    # What the controller sees barely moves (the settle differs a little); the truth moved by dz.
    assert np.allclose(obs[OBS_LAYOUT["held_pos"]], none_obs[0][OBS_LAYOUT["held_pos"]], atol=3e-4)
    held_true = env._held_s[0]
    up = env._held_s[1][:, 2]
    none_env = PlaceBlockEnv(block="rect")
    none_env.reset(seed=SEED)
    assert float((held_true - none_env._held_s[0]) @ up) == pytest.approx(dz, abs=3e-4)
    none_env.close()
    env.close()


def test_position_noise_touches_observed_positions_only(none_obs):
    env, obs, _ = _reset(obs_pos_noise=0.001)
    assert _differs(obs, none_obs[0]) == {"tcp_pos", "held_pos", "base_pos"}
    d = np.concatenate([obs[OBS_LAYOUT[n]] - none_obs[0][OBS_LAYOUT[n]] for n in ("tcp_pos", "held_pos", "base_pos")])
    assert 1e-4 < float(np.abs(d).max()) < 0.005
    env.close()


def test_other_noise_touches_the_other_sensed_entries_only(none_obs):
    env, obs, _ = _reset(obs_noise=0.001)
    changed = _differs(obs, none_obs[0])
    assert not changed & {"tcp_pos", "held_pos", "base_pos", "held_target_pos", "held_target_rot",
                          "base_target_pos", "base_target_rot", "time"}  # fmt: skip
    assert {"joint_sin", "joint_vel", "gripper", "held_rot", "base_vel"} <= changed
    env.close()


def test_pose_bias_moves_the_observed_blocks_and_targets_only(none_obs):
    env, obs, _ = _reset(pose_bias_xy=0.001, pose_bias_yaw=math.radians(1.0))
    assert _differs(obs, none_obs[0]) == {"held_pos", "held_rot", "base_pos", "base_rot", "held_target_pos",
                                          "held_target_rot", "base_target_pos", "base_target_rot"}  # fmt: skip
    for name in ("held_pos", "base_target_pos"):
        d = obs[OBS_LAYOUT[name]] - none_obs[0][OBS_LAYOUT[name]]
        assert abs(d[2]) < 1e-6 and 1e-5 < float(np.linalg.norm(d[:2])) < 0.006  # horizontal only
    env.close()


def test_latency_delays_the_action_by_one_step():
    lat = PlaceBlockEnv(block="rect", uncertainty={"latency_steps": 1})
    ref = PlaceBlockEnv(block="rect")
    o_lat, _ = lat.reset(seed=SEED)
    o_ref, _ = ref.reset(seed=SEED)
    np.testing.assert_array_equal(o_lat, o_ref)
    pol = ScriptedPlacer.for_env(ref)
    a1 = pol(o_ref)
    # The delayed env runs "hold" first, then the first action.
    o_lat, *_ = lat.step(a1)
    o_ref, *_ = ref.step(HOLD)
    np.testing.assert_array_equal(o_lat, o_ref)
    o_lat, *_ = lat.step(HOLD)
    o_ref, *_ = ref.step(a1)
    np.testing.assert_array_equal(o_lat, o_ref)
    lat.close()
    ref.close()


def test_friction_and_mass_scale_the_blocks_dynamics_and_nothing_observed(none_obs):
    env, obs, _ = _reset(friction_scale=(0.5, 1.5), mass_scale=(0.5, 2.0))
    d, c = env.uncertainty_draw, env._client
    assert d.friction != 1.0 and d.mass_held != 1.0 and d.mass_base != 1.0
    m = env.block_type.mass
    assert p.getDynamicsInfo(env._held, -1, physicsClientId=c)[0] == pytest.approx(m * d.mass_held)
    assert p.getDynamicsInfo(env._base, -1, physicsClientId=c)[0] == pytest.approx(m * d.mass_base)
    fk = math.sqrt(d.friction)
    assert p.getDynamicsInfo(env._held, -1, physicsClientId=c)[1] == pytest.approx(0.6 * fk)
    assert p.getDynamicsInfo(env._table, -1, physicsClientId=c)[1] == pytest.approx(0.6 * fk)
    # Targets and base are where they were; the held block settles in the grip a little differently.
    assert not _differs(obs, none_obs[0]) & {"base_pos", "base_rot", "held_target_pos", "base_target_pos", "time"}
    assert np.allclose(obs[OBS_LAYOUT["held_pos"]], none_obs[0][OBS_LAYOUT["held_pos"]], atol=3e-4)
    # The next episode without the knob gets the table's friction back.
    env2 = env
    env2.uncertainty = NONE
    env2.reset(seed=SEED)
    assert p.getDynamicsInfo(env2._table, -1, physicsClientId=c)[1] == pytest.approx(0.6)
    env.close()


# -- attach takes a draw ------------------------------------------------------------------------


def test_attach_takes_an_uncertainty_and_a_seed_and_detach_restores_the_blocks():
    ref = PlaceBlockEnv(block="sl")
    ref.reset(seed=SEED)
    ep, bt = ref.episode, BUILTIN_TYPES["sl"]
    ref.close()
    c = p.connect(p.DIRECT)
    try:
        p.setGravity(0, 0, -9.81, physicsClientId=c)
        p.setTimeStep(1 / 240, physicsClientId=c)
        p.createMultiBody(0, p.createCollisionShape(p.GEOM_PLANE, physicsClientId=c), physicsClientId=c)
        robot = load_robot(c)
        bodies = [bt.create_body(c, T[:3, 3], quat_xyzw_from_matrix(T[:3, :3])) for T in (ep.T_base, ep.T_spawn)]
        aside = ep.T_base.copy()
        aside[0, 3] += 0.2
        other = bt.create_body(c, aside[:3, 3], quat_xyzw_from_matrix(aside[:3, :3]))
        other0 = p.getDynamicsInfo(other, -1, physicsClientId=c)[:2]
        robot.set_arm(ep.q0)
        robot.set_opening(GRASPS["sl"].width)
        mass0 = p.getDynamicsInfo(bodies[1], -1, physicsClientId=c)[0]
        env = PlaceBlockEnv(block="sl")
        draw = CELL.draw(42)
        obs = env.attach(client=c, robot=robot, held_body=bodies[1], held_type=bt, T_held_target=ep.T_held_target,
                         base_body=bodies[0], uncertainty="cell", seed=42, others=[(other, 1.7)])  # fmt: skip
        assert env.uncertainty_draw == draw
        assert p.getDynamicsInfo(bodies[1], -1, physicsClientId=c)[0] == pytest.approx(mass0 * draw.mass_held)
        # A build's other placed blocks weigh what the cell says, and their friction follows the cell's.
        mass_o, fric_o = p.getDynamicsInfo(other, -1, physicsClientId=c)[:2]
        assert mass_o == pytest.approx(other0[0] * 1.7) and fric_o == pytest.approx(
            other0[1] * math.sqrt(draw.friction)
        )
        # The held block truly moved in the grip; what is observed is the planned grasp.
        o = OBS_LAYOUT.decode(obs)
        assert np.allclose(o.held_pos, ep.T_spawn[:3, 3], atol=3e-3)
        # The cell's sensing noise applies though the env's own options name no cell (a build under `cell`).
        off = float(np.linalg.norm(o.tcp_pos - env._tcp_p))
        assert 1e-5 < off < 0.006, off
        obs, _, _, _, info = env.step(HOLD)
        assert "wrench" in info and info["peak_force_n"] >= 0.0
        env.detach()
        assert p.getDynamicsInfo(bodies[1], -1, physicsClientId=c)[0] == pytest.approx(mass0)
        assert p.getDynamicsInfo(other, -1, physicsClientId=c)[:2] == pytest.approx(other0)
        # The old signature still works (the env's uncertainty, here none).
        env.attach(client=c, robot=robot, held_body=bodies[1], held_type=bt, T_held_target=ep.T_held_target,
                   base_body=bodies[0])  # fmt: skip
        assert env.uncertainty_draw is None
        assert np.array_equal(OBS_LAYOUT.decode(env._last_obs).tcp_pos, env._tcp_p.astype(np.float32))
        env.detach()
        env.close()
    finally:
        p.disconnect(c)


def _record(blocks: list[str]) -> None:
    """Rewrite the recorded ``none`` rollouts of ``blocks`` in :data:`DATA` with today's env."""
    data = dict(np.load(DATA))
    for block in blocks:
        env = PlaceBlockEnv(block=block, exact_reset=True)
        pol = ScriptedPlacer.for_env(env)
        for seed in (1000000, 1000001, 7):
            obs, _ = env.reset(seed=seed)
            got, acts, done = [obs], [], False
            while not done:
                a = pol(obs)
                obs, _, done, _, _ = env.step(a)
                got.append(obs)
                acts.append(a)
            data[f"{block}_{seed}_obs"] = np.array(got, dtype=np.float32)
            data[f"{block}_{seed}_act"] = np.array(acts, dtype=np.float32)
        env.close()
    np.savez_compressed(DATA, **data)


if __name__ == "__main__":
    import sys

    if sys.argv[1:2] != ["--record"] or not set(sys.argv[2:]) <= {"rect", "sl"} or len(sys.argv) < 3:
        raise SystemExit("usage: python tests/skills/test_uncertainty.py --record {rect,sl} [...]")
    _record(sys.argv[2:])
