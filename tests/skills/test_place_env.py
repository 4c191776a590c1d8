"""The placing environment: gymnasium contract, the paper's cost terms, seeds,
termination, the observation layout, the scripted baseline, evaluation CLI."""

from __future__ import annotations

import json
import math

import gymnasium
import numpy as np
import pybullet as p
import pytest
from gymnasium.utils.env_checker import check_env

import skills
from skills.placing import (
    MAX_STEPS,
    OBS_LAYOUT,
    TEST_SEED_START,
    CostParams,
    PlaceBlockEnv,
    PlaceEnvConfig,
    bbox_sq_error,
    delta_log,
    env_kwargs_path,
    load_env_kwargs,
    phi_acc,
    phi_pose,
    phi_vel,
    rot6,
    rot_from6,
    save_env_kwargs,
    tcp_jacobian,
)
from skills.placing import evaluate as evaluate_place
from skills.placing.evaluate import evaluate
from skills.placing.guarded import GuardedPlacer
from skills.placing.scripted import ScriptedPlacer
from skills.placing.targets import GRASPS, check_target, finger_boxes_tcp, target_configs
from tamp.blocks import BUILTIN_TYPES


@pytest.fixture(scope="module")
def rect_env():
    env = PlaceBlockEnv(block="rect")
    yield env
    env.close()


@pytest.fixture(scope="module")
def sl_env():
    env = PlaceBlockEnv(block="sl")
    yield env
    env.close()


def _rollout(env, policy, seed, **reset_kw):
    obs, info = env.reset(seed=seed, **reset_kw)
    observations, infos, rewards = [obs], [info], []
    while True:
        obs, r, terminated, truncated, info = env.step(policy(obs))
        observations.append(obs)
        infos.append(info)
        rewards.append(r)
        if terminated or truncated:
            return np.array(observations), infos, rewards


# -- gymnasium contract ----------------------------------------------------------------


@pytest.mark.filterwarnings("ignore:.*Box observation space (minimum|maximum) value is")
def test_check_env_passes():
    env = PlaceBlockEnv(block="rect")
    check_env(env, skip_render_check=True)
    env.close()


def test_registered_id_makes_the_paper_formulation():
    env = gymnasium.make(skills.PLACE_ENV_ID)
    cfg = env.unwrapped.config
    assert (cfg.block, cfg.action_space, cfg.residual, cfg.obs_noise) == ("rect", "joint", False, 0.0)
    assert env.observation_space.shape == (OBS_LAYOUT.size,) == (84,)
    assert env.action_space.shape == (7,)
    assert list(env.action_space.low) == [-1.0] * 6 + [0.0]
    env.close()


# -- the paper's cost terms on constructed states ---------------------------------------


def test_delta_log_by_hand():
    assert delta_log(0.0) == 0.0
    # 1 cm error: d^2 = 1e-4 m^2; 1e-4 + 0.01 * (ln(1.1e-4) - ln(1e-5)) = 1e-4 + 0.01 ln 11
    assert delta_log(1e-4) == pytest.approx(1e-4 + 0.01 * math.log(11.0), rel=1e-12)
    assert delta_log(1e-4) == pytest.approx(0.0240789, abs=1e-7)


def test_phi_pose_formula_and_clipping():
    # one block 1 cm off, the other exact: mean over B = 2 blocks, / phi_pose_max = 0.2
    assert phi_pose([1e-4, 0.0]) == pytest.approx((1e-4 + 0.01 * math.log(11.0)) / 2 / 0.2, rel=1e-12)
    assert phi_pose([1.0, 1.0]) == 1.0  # clipped
    assert phi_pose([0.0, 0.0]) == 0.0


def test_bbox_error_of_a_pure_translation_is_its_square():
    verts = BUILTIN_TYPES["rect"].bbox_vertices()
    T = np.eye(4)
    T2 = T.copy()
    T2[:3, 3] = (0.01, 0.0, 0.0)
    assert bbox_sq_error(verts, T2, T) == pytest.approx(1e-4, rel=1e-12)


def test_block_exactly_at_target_costs_nothing(rect_env):
    env = rect_env
    env.reset(seed=3)
    ep = env.episode
    env.set_block_pose("held", ep.T_held_target)
    env.set_block_pose("base", ep.T_base)
    assert env.pose_cost()["phi_pose"] == pytest.approx(0.0, abs=1e-12)


def test_one_centimetre_error_gives_the_hand_computed_cost(sl_env):
    env = sl_env
    env.reset(seed=4)
    ep = env.episode
    T = ep.T_held_target.copy()
    T[:3, 3] += (0.0, 0.01, 0.0)
    env.set_block_pose("held", T)
    env.set_block_pose("base", ep.T_base)
    c = env.pose_cost()
    assert c["d2_held"] == pytest.approx(1e-4, rel=1e-9)
    assert c["d2_base"] == pytest.approx(0.0, abs=1e-15)
    assert c["phi_pose"] == pytest.approx((1e-4 + 0.01 * math.log(11.0)) / 2 / 0.2, rel=1e-9)


def test_closed_form_bbox_error_matches_the_vertex_formula(sl_env):
    env = sl_env
    env.reset(seed=5)
    ep = env.episode
    R = np.array(p.getMatrixFromQuaternion(p.getQuaternionFromEuler((0.1, -0.2, 0.3)))).reshape(3, 3)
    T = ep.T_held_target.copy()
    T[:3, :3] = R @ T[:3, :3]
    T[:3, 3] += (0.003, -0.002, 0.004)
    env.set_block_pose("held", T)
    direct = bbox_sq_error(env.block_type.bbox_vertices(), T, ep.T_held_target)
    assert env.pose_cost()["d2_held"] == pytest.approx(direct, rel=1e-9)


def test_phi_vel_and_phi_acc_by_hand():
    c = CostParams()
    v, w = np.array([0.1, 0.0, 0.0]), np.array([0.0, 0.2, 0.0])
    assert phi_vel(v, w) == pytest.approx((0.01 + 0.04) / (0.1 + math.pi / 4))
    assert phi_vel(10 * v, 10 * w) == 1.0  # clipped
    assert phi_acc(v, w) == pytest.approx(0.05 / 100.0)
    assert (c.alpha_pose, c.alpha_rel, c.alpha_acc, c.alpha_time) == (0.6, 0.39, 0.005, 0.005)


def test_rewards_are_the_paper_cost_terms(rect_env):
    """Each step: -phi_i / T; the last adds -alpha_pose phi_pose; terms match the observed state."""
    env = rect_env
    obs_list, infos, rewards = _rollout(env, lambda o: np.r_[np.zeros(6), 0.0], seed=11)  # open: block drops
    c = env.config.cost
    assert any(i["released"] for i in infos[1:])
    for k in range(1, len(infos)):
        i, o, prev = infos[k], OBS_LAYOUT.decode(obs_list[k]), OBS_LAYOUT.decode(obs_list[k - 1])
        rel = phi_vel(o.held_vel, o.held_angvel) if i["released"] else 0.0
        assert i["phi_rel"] == pytest.approx(rel, rel=1e-4, abs=1e-6)
        acc = phi_acc(o.tcp_vel - prev.tcp_vel, o.tcp_angvel - prev.tcp_angvel)
        assert i["phi_acc"] == pytest.approx(acc, rel=1e-3, abs=1e-7)
        phi_i = c.alpha_time + c.alpha_rel * i["phi_rel"] + c.alpha_acc * i["phi_acc"]
        final = c.alpha_pose * i["phi_pose"] if k == len(infos) - 1 else 0.0
        assert rewards[k - 1] == pytest.approx(-phi_i / MAX_STEPS - final, rel=1e-9)


# -- seeds -----------------------------------------------------------------------------------


def test_same_seed_same_episode_and_different_seeds_differ(rect_env):
    pol = ScriptedPlacer.for_env(rect_env)
    a, _, _ = _rollout(rect_env, pol, seed=1_000_123)
    _rollout(rect_env, pol, seed=7)
    b, _, _ = _rollout(rect_env, pol, seed=1_000_123)
    assert a.shape == b.shape and np.array_equal(a, b)
    c, _, _ = _rollout(rect_env, pol, seed=1_000_124)
    assert not np.array_equal(a[0], c[0])


def test_exact_reset_makes_sl_episodes_independent_of_history():
    env = PlaceBlockEnv(block="sl", exact_reset=True)
    pol = ScriptedPlacer.for_env(env)
    rng = np.random.default_rng(0)
    a, _, _ = _rollout(env, pol, seed=1_000_187)
    _rollout(env, lambda o: np.clip(pol(o) + rng.normal(0, 0.3, 7), env.action_space.low, env.action_space.high), 9)
    b, _, _ = _rollout(env, pol, seed=1_000_187)
    env.close()
    fresh = PlaceBlockEnv(block="sl")
    c, _, _ = _rollout(fresh, pol, seed=1_000_187)
    fresh.close()
    assert np.array_equal(a, b) and np.array_equal(a, c)


def test_unseeded_resets_draw_training_episodes_only():
    env = PlaceBlockEnv(block="rect", train_structures=50)
    env.reset(seed=0)
    seeds = {env.reset()[1]["episode_seed"] for _ in range(20)}
    env.close()
    assert seeds and all(0 <= s < 50 < TEST_SEED_START for s in seeds)


def test_scene_follows_the_paper(rect_env):
    """Base block in the 0.6 m square, held block in the 2 cm cube 0.3 m up, tilted <= 5 deg."""
    for s in range(6):
        rect_env.reset(seed=1_000_000 + s)
        ep = rect_env.episode
        x, y, z = ep.T_base[:3, 3]
        assert 0.4 <= x <= 1.0 and -0.3 <= y <= 0.3 and z == pytest.approx(0.025)
        assert np.all(np.abs(ep.T_spawn[:3, 3] - (0.7, 0.0, 0.3)) <= 0.01 + 1e-12)
        R = ep.T_held_target[:3, :3].T @ ep.T_spawn[:3, :3]
        assert math.degrees(math.acos(min(1.0, (np.trace(R) - 1) / 2))) <= 5.0 * math.sqrt(3) + 1e-9
        o = OBS_LAYOUT.decode(rect_env._last_obs)
        assert o.gripper_closure == pytest.approx(1 - 0.05 / 0.106, abs=0.01)  # fingers on the block


# -- termination -------------------------------------------------------------------------------


def test_time_limit_ends_after_60_steps(rect_env):
    _, infos, _ = _rollout(rect_env, lambda o: np.r_[np.zeros(6), 1.0], seed=21)  # hold still, gripped
    assert len(infos) == MAX_STEPS + 1
    assert infos[-1]["time_limit"] and not infos[-1]["too_far"] and infos[-1]["cost_final"] > 0


def test_gripper_far_from_block_ends_the_episode(rect_env):
    _, infos, _ = _rollout(rect_env, lambda o: np.r_[np.zeros(6), 0.0], seed=22)  # open: block falls
    assert infos[-1]["too_far"] and len(infos) - 1 < MAX_STEPS
    o = infos[-1]
    assert o["released"] and not o["is_success"]


def test_step_after_the_end_raises(rect_env):
    _rollout(rect_env, lambda o: np.r_[np.zeros(6), 0.0], seed=23)
    with pytest.raises(RuntimeError, match="reset"):
        rect_env.step(np.zeros(7))


# -- observation layout ------------------------------------------------------------------------


def test_layout_decodes_what_the_simulator_says(rect_env):
    obs, _ = rect_env.reset(seed=31)
    o = OBS_LAYOUT.decode(obs)
    q, _ = rect_env.robot.arm_state()
    assert np.allclose(o.q, q, atol=1e-5)
    T = rect_env.robot.tcp_pose()
    assert np.allclose(o.pose("tcp"), T, atol=1e-5)
    assert np.allclose(o.held_target_pos, rect_env.episode.T_held_target[:3, 3], atol=1e-6)
    assert o.time == 0.0
    assert sum(n for _, n in OBS_LAYOUT.FIELDS) == OBS_LAYOUT.size


def test_rotation_columns_round_trip():
    R = np.array(p.getMatrixFromQuaternion(p.getQuaternionFromEuler((0.3, -1.0, 2.0)))).reshape(3, 3)
    assert np.allclose(rot_from6(rot6(R)), R)


def test_obs_noise_touches_sensed_entries_only():
    env = PlaceBlockEnv(block="rect", obs_noise=0.01)
    a, _ = env.reset(seed=41)
    b, _ = env.reset(seed=41)
    env.close()
    clean_env = PlaceBlockEnv(block="rect")
    c, _ = clean_env.reset(seed=41)
    clean_env.close()
    assert np.array_equal(a, b)  # reproducible under the seed
    n = OBS_LAYOUT["held_target_pos"].start
    assert not np.allclose(a[:n], c[:n]) and np.array_equal(a[n:], c[n:])


# -- action spaces -----------------------------------------------------------------------------


def test_tcp_jacobian_matches_finite_differences():
    from robots.kinematics import fk

    q = np.array([3.0, -1.2, 1.4, -1.8, -1.6, 0.4])
    J = tcp_jacobian(q, 0.16)
    eps = 1e-6
    for i in range(6):
        dq = np.zeros(6)
        dq[i] = eps
        a, b = fk(q + dq), fk(q - dq)
        pa, pb = a[:3, 3] + 0.16 * a[:3, 2], b[:3, 3] + 0.16 * b[:3, 2]
        assert np.allclose((pa - pb) / (2 * eps), J[:3, i], atol=1e-6)


def test_cartesian_action_moves_the_tcp_as_asked():
    env = PlaceBlockEnv(block="rect", action_space="cartesian")
    obs, _ = env.reset(seed=51)
    p0 = OBS_LAYOUT.decode(obs).tcp_pos
    for _ in range(5):
        obs, *_ = env.step(np.r_[0.0, 0.0, 0.2, 0.0, 0.0, 0.0, 1.0])  # 0.2 * 0.5 m/s up
    env.close()
    d = OBS_LAYOUT.decode(obs).tcp_pos - p0
    assert d[2] == pytest.approx(0.1 * 0.25, abs=0.006)  # accelerates over the first steps
    assert np.linalg.norm(d[:2]) < 0.002


def test_residual_zero_action_is_the_scripted_controller():
    env = PlaceBlockEnv(block="rect", action_space="cartesian")
    res = PlaceBlockEnv(block="rect", action_space="cartesian", residual=True)
    pol = ScriptedPlacer.for_env(env)
    a, _, _ = _rollout(env, pol, seed=61)
    b, _, _ = _rollout(res, lambda o: np.zeros(7, dtype=np.float32), seed=61)
    env.close()
    res.close()
    assert np.array_equal(a, b)


def _biased_rollout(env, bias, seed):
    _, info = env.reset(seed=seed)
    done = False
    while not done:
        _, _, term, trunc, info = env.step(bias)
        done = term or trunc
    return info


def test_residual_gate_keeps_the_scripts_accuracy_under_a_constant_bias():
    # A constant residual shifts a feedback controller's equilibrium (b / k): ungated,
    # the full residual range costs millimetres; gated, the script lands alone.
    bias = np.array([1.0, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0], dtype=np.float32)
    kw = {"block": "rect", "action_space": "cartesian", "residual": True, "residual_scale": 0.1}
    free = PlaceBlockEnv(**kw)
    gated = PlaceBlockEnv(**kw, residual_gate=(0.02, 0.06))
    for seed in (1_000_000, 1_000_001):
        assert _biased_rollout(free, bias, seed)["pos_err"] > 0.003
        info = _biased_rollout(gated, bias, seed)
        assert info["pos_err"] < 0.001 and info["is_success"]
    free.close()
    gated.close()


def test_residual_weight_fades_with_the_distance_to_the_target():
    env = PlaceBlockEnv(block="rect", action_space="cartesian", residual=True, residual_scale=0.1,
                        residual_gate=(0.02, 0.06))  # fmt: skip
    obs, _ = env.reset(seed=1_000_000)
    o = np.array(obs, dtype=float)
    sl_p, sl_t = OBS_LAYOUT["held_pos"], OBS_LAYOUT["held_target_pos"]
    for d, w in ((0.0, 0.0), (0.019, 0.0), (0.04, 0.05), (0.06, 0.1), (0.3, 0.1)):
        o[sl_p] = o[sl_t] + np.array([0.0, 0.0, d])
        assert env.residual_weight(o) == pytest.approx(w)
    env.close()
    with pytest.raises(ValueError, match="residual_gate"):
        PlaceEnvConfig(residual=True, residual_gate=(0.05, 0.01))
    cfg = PlaceEnvConfig(residual=True, residual_gate=(0.02, 0.06))
    assert PlaceEnvConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg


def test_residual_base_replaces_the_controller_the_residual_adds_to():
    env = PlaceBlockEnv(block="rect", action_space="cartesian", residual=True)
    calls = []

    def base(obs):
        calls.append(obs)
        return np.zeros(7, dtype=np.float32)  # stand still, gripper open

    env.residual_base = base
    env.reset(seed=1_000_000)
    env.step(np.zeros(7, dtype=np.float32))
    assert len(calls) == 1
    env.close()
    plain = PlaceBlockEnv(block="rect")
    with pytest.raises(ValueError, match="residual=True"):
        plain.residual_base = base
    plain.close()


# -- targets and grasps ------------------------------------------------------------------------


@pytest.mark.parametrize("block", ["rect", "sl"])
def test_every_target_configuration_is_usable(block):
    cfgs = target_configs(block)
    assert len(cfgs) >= 4 and len({c.name for c in cfgs}) == len(cfgs)
    for c in cfgs:
        assert check_target(block, c) == ""


def test_finger_geometry_matches_the_loaded_gripper(rect_env):
    r = rect_env.robot
    opening = 0.04
    for j in r.finger_joints:
        p.resetJointState(r.body, j, opening / 2, physicsClientId=rect_env._client)
    T_tcp = r.tcp_pose()
    boxes = finger_boxes_tcp(opening)
    for link, (centre, half) in zip(r.finger_joints, boxes, strict=False):
        lo, hi = np.array(p.getAABB(r.body, link, physicsClientId=rect_env._client))
        corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half + centre
        world = corners @ T_tcp[:3, :3].T + T_tcp[:3, 3]
        # PyBullet's AABB adds a small margin around the shape
        assert np.all(world.min(axis=0) >= lo - 1e-4) and np.all(world.max(axis=0) <= hi + 1e-4)
        assert np.all(world.min(axis=0) - lo < 0.006) and np.all(hi - world.max(axis=0) < 0.006)


@pytest.mark.parametrize("block", ["rect", "sl"])
def test_grasps_squeeze_two_flat_parallel_faces(block):
    from tamp.geometry import Convex, face_contact

    g, bt = GRASPS[block], BUILTIN_TYPES[block]
    for s in g.ridge_range:
        for h in g.up_range:
            T = g.T_block_tcp(s, h)
            pads = [Convex.box(c, hf).transformed(T) for c, hf in finger_boxes_tcp(g.width)]
            for pad in pads:
                areas = [c.area for part in bt.parts if (c := face_contact(part, pad)) is not None]
                assert sum(areas) > 0.02 * 0.035  # at least 2 x 3.5 cm of pad on the block


# -- scripted baseline -------------------------------------------------------------------------


@pytest.mark.parametrize("block", ["rect", "sl"])
def test_scripted_baseline_places_within_a_few_millimetres(block, rect_env, sl_env):
    env = rect_env if block == "rect" else sl_env
    pol = ScriptedPlacer.for_env(env)
    for s in range(TEST_SEED_START, TEST_SEED_START + 3):
        _, infos, _ = _rollout(env, pol, seed=s)
        i = infos[-1]
        assert i["released"] and i["is_success"], i
        assert i["pos_err"] < 0.003 and i["base_disp"] < 0.002


def test_scripted_predict_is_sb3_like_and_batches(rect_env):
    obs, _ = rect_env.reset(seed=71)
    pol = ScriptedPlacer.for_env(rect_env)
    a, state = pol.predict(obs, deterministic=True)
    assert state is None and a.shape == (7,) and rect_env.action_space.contains(a)
    batch = pol(np.stack([obs, obs]))
    assert batch.shape == (2, 7) and np.array_equal(batch[0], a)


# -- configuration, evaluation, CLI ------------------------------------------------------------


def test_env_kwargs_json_round_trip(tmp_path):
    cfg = PlaceEnvConfig(block="sl", action_space="cartesian", residual=True, configurations=("stacked_yaw0_x+0_y+0",))
    zip_path = tmp_path / "place_sl.zip"
    path = save_env_kwargs(zip_path, cfg)
    assert path == env_kwargs_path(zip_path) == tmp_path / "place_sl.env.json"
    assert PlaceEnvConfig.from_dict(load_env_kwargs(zip_path)) == cfg
    assert load_env_kwargs(tmp_path / "other.zip") is None


def test_config_errors_name_the_option():
    with pytest.raises(ValueError, match="unknown action_space 'cartesain' \\(did you mean 'cartesian'\\?\\)"):
        PlaceEnvConfig(action_space="cartesain")
    with pytest.raises(ValueError, match="unknown env option 'obs_nosie' \\(did you mean 'obs_noise'\\?\\)"):
        PlaceEnvConfig.from_dict({"obs_nosie": 0.1})
    with pytest.raises(KeyError, match="unknown block type 'brick'"):
        PlaceEnvConfig(block="brick")


def test_evaluate_summarizes_episodes():
    res = evaluate(lambda o: np.r_[np.zeros(6), 1.0], block="rect", episodes=2, progress=False)
    for key in (
        "episodes", "block", "policy", "mean_pos_err_mm", "median_pos_err_mm", "p95_pos_err_mm",
        "mean_rot_err_deg", "mean_base_disp_mm", "success_rate", "mean_return", "returns", "pos_errs_mm",
    ):  # fmt: skip
        assert key in res
    assert res["episodes"] == 2 and res["success_rate"] == 0.0  # never released
    assert res["seeds"] == [TEST_SEED_START, TEST_SEED_START + 1]
    json.dumps(res)


def test_cli_scripted_writes_json(tmp_path, capsys):
    out = tmp_path / "r.json"
    rc = evaluate_place.main(
        ["--policy", "scripted", "--block", "rect", "--episodes", "2", "--json", str(out), "--no-progress"]
    )
    assert rc == 0
    res = json.loads(out.read_text())
    assert res["policy"] == "scripted" and res["episodes"] == 2 and res["success_rate"] == 1.0


def test_cli_release_lift_speed_is_recorded_and_checked(tmp_path, capsys):
    out = tmp_path / "lift.json"
    argv = ["--policy", "guarded", "--block", "rect", "--episodes", "1", "--no-progress", "--release-lift", "0.0015"]
    assert evaluate_place.main([*argv, "--lift-speed", "0.01", "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    assert res["release_lift_m"] == 0.0015 and res["lift_speed_m_s"] == 0.01
    capsys.readouterr()
    cases = ((["--lift-speed", "0.01"], "give --release-lift"), ([*argv[7:], "--lift-speed", "0"], "positive"))
    for bad, words in cases:
        assert evaluate_place.main([*argv[:7], *bad]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error: --lift-speed") and words in err[0], err


def test_cli_missing_policy_is_one_line_and_exit_2(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(evaluate_place, "POLICY_DIR", tmp_path)
    assert evaluate_place.main(["--policy", "td3", "--block", "sl", "--episodes", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: no shipped policy") and "place_sl.pt" in err[0]
    assert evaluate_place.main(["--policy", str(tmp_path / "nope.zip")]) == 2
    assert "not found" in capsys.readouterr().err


def test_attach_drives_another_world_like_the_env(sl_env):
    """PlaceSkill's path: the env's control on a backend's client with tamp.blocks bodies."""
    from robots.assembly import load_robot
    from tamp.geometry import quat_xyzw_from_matrix

    sl_env.reset(seed=TEST_SEED_START + 5)
    ep, bt = sl_env.episode, BUILTIN_TYPES["sl"]
    c = p.connect(p.DIRECT)
    try:
        p.setGravity(0, 0, -9.81, physicsClientId=c)
        p.setTimeStep(1 / 240, physicsClientId=c)
        p.createMultiBody(0, p.createCollisionShape(p.GEOM_PLANE, physicsClientId=c), physicsClientId=c)
        robot = load_robot(c)
        bodies = [bt.create_body(c, T[:3, 3], quat_xyzw_from_matrix(T[:3, :3])) for T in (ep.T_base, ep.T_spawn)]
        robot.set_arm(ep.q0)
        robot.set_opening(GRASPS["sl"].width)
        env = PlaceBlockEnv(block="sl")
        obs = env.attach(client=c, robot=robot, held_body=bodies[1], held_type=bt,
                         T_held_target=ep.T_held_target, base_body=bodies[0])  # fmt: skip
        o = OBS_LAYOUT.decode(obs)
        assert np.allclose(o.held_pos, ep.T_spawn[:3, 3], atol=1e-3)
        with pytest.raises(RuntimeError, match="detach"):
            env.reset(seed=1)
        pol, done, info = ScriptedPlacer.for_env(env), False, {}
        while not done:
            obs, _, done, _, info = env.step(pol(obs))
        env.detach()
        assert info["released"] and info["pos_err"] < 0.003 and info["base_disp"] < 0.002
        assert p.getDynamicsInfo(robot.body, robot.finger_joints[0], physicsClientId=c)[0] == pytest.approx(0.05)
        obs2, _ = env.reset(seed=3)  # the env's own world again
        assert env.observation_space.contains(obs2)
        env.close()
    finally:
        p.disconnect(c)


def test_base_cost_adds_the_base_blocks_move_to_the_last_reward_only() -> None:
    """``base_cost``: the same rollout, every reward the same but the last, which loses
    ``w * min(base_disp / 2 mm, 1)`` (seed 1000017 moves the base 2.4 mm: saturated)."""
    runs = []
    for w in (0.0, 0.01):
        kw = {"block": "sl", "wrench_obs": True, "uncertainty": "cell", "estimator": "kalman", "base_cost": w}
        env = PlaceBlockEnv(**kw)
        policy = GuardedPlacer.for_config(PlaceEnvConfig.from_dict(kw))
        obs, _ = env.reset(seed=TEST_SEED_START + 17)
        rewards, done, info = [], False, {}
        while not done:
            obs, r, terminated, truncated, info = env.step(policy(obs))
            rewards.append(r)
            done = terminated or truncated
        env.close()
        runs.append((rewards, info["base_disp"]))
    (r0, b0), (r1, b1) = runs
    assert b0 == b1 and len(r0) == len(r1) and r0[:-1] == r1[:-1]
    assert r0[-1] - r1[-1] == pytest.approx(0.01 * min(b0 / 0.002, 1.0), rel=1e-9)
    assert b0 > 0.002  # the saturated case; a small move is charged in proportion
    with pytest.raises(ValueError, match="base_cost"):
        PlaceEnvConfig(base_cost=-1.0)
