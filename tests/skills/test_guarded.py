"""The wrist wrench, the peak contact forces and the guarded placer (issue 12): the wrist reads
the held block's weight at rest and rises on contact; ``guarded`` survives a table 3 mm off
where ``scripted`` does not; the release latch holds; the evaluation CLI writes the new keys."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from skills.placing import OBS_LAYOUT, OBS_LAYOUT_WRENCH, GuardedPlacer, PlaceBlockEnv, ScriptedPlacer, Uncertainty
from skills.placing import evaluate as evaluate_place
from skills.placing.config import PlaceEnvConfig
from skills.placing.env import GRAVITY
from skills.placing.spaces import OBS_LAYOUT_RESIDUAL, layout_for

HOLD = np.array([0.0] * 6 + [1.0], dtype=np.float32)
OBS_LAYOUT_RESIDUAL_GRIPPER = OBS_LAYOUT_RESIDUAL["gripper"].start  # the gripper's closure (1: closed)
TABLE = Uncertainty(table_height=0.003)
# Training seeds whose table draw is near +3 mm (the table higher than believed) / -3 mm.
TABLE_UP = [s for s in range(200) if TABLE.draw(s).table_dz > 0.0027][:3]
TABLE_DOWN = [s for s in range(200) if TABLE.draw(s).table_dz < -0.0027][:3]


def _episode(env: PlaceBlockEnv, policy, seed: int) -> tuple[list[dict], list[np.ndarray]]:
    obs, info = env.reset(seed=seed)
    infos, actions, done = [info], [], False
    while not done:
        a = policy(obs)
        actions.append(a)
        obs, _, done, _, info = env.step(a)
        infos.append(info)
    return infos, actions


# -- the wrist --------------------------------------------------------------------------------


@pytest.mark.parametrize("block", ["rect", "sl"])
def test_wrist_reads_the_held_blocks_weight_at_rest(block):
    """Sensor noise off; the tool's own weight is tared (see PlaceBlockEnv._end_sensing)."""
    env = PlaceBlockEnv(block=block, wrench_force_noise=0.0, wrench_torque_noise=0.0)
    env.reset(seed=1_000_002)
    for _ in range(5):
        _, _, _, _, info = env.step(HOLD)
    weight = env.block_type.mass * GRAVITY
    f = info["wrench"][:3]
    assert float(np.linalg.norm(f)) == pytest.approx(weight, rel=0.10)
    assert f[2] < 0  # the load pulls the flange down
    env.close()


def test_wrist_reading_scales_with_the_drawn_mass_and_carries_the_set_noise():
    env = PlaceBlockEnv(block="rect", uncertainty={"mass_scale": (0.5, 2.0)}, wrench_force_noise=0.0)
    env.reset(seed=1_000_002)
    for _ in range(5):
        _, _, _, _, info = env.step(HOLD)
    weight = env.block_type.mass * env.uncertainty_draw.mass_held * GRAVITY
    assert float(np.linalg.norm(info["wrench"][:3])) == pytest.approx(weight, rel=0.10)
    env.close()
    quiet = PlaceBlockEnv(block="rect", wrench_force_noise=0.0, wrench_torque_noise=0.0)
    noisy = PlaceBlockEnv(block="rect", wrench_force_noise=3.6)
    quiet.reset(seed=9)
    noisy.reset(seed=9)
    d = []
    for _ in range(30):
        o_q, _, _, _, i_q = quiet.step(HOLD)
        o_n, _, _, _, i_n = noisy.step(HOLD)
        np.testing.assert_array_equal(o_q, o_n)  # the noise is in the wrench only
        d.append(i_n["wrench"][:3] - i_q["wrench"][:3])
    assert float(np.std(d)) == pytest.approx(3.6, rel=0.25)
    quiet.close()
    noisy.close()


def test_wrist_force_rises_on_contact_and_the_peak_is_recorded():
    env = PlaceBlockEnv(block="rect", wrench_obs=True, wrench_force_noise=0.0, wrench_torque_noise=0.0)
    infos, _ = _episode(env, GuardedPlacer.for_env(env), 1_000_004)
    rest = infos[3]["wrench"][2]
    assert rest == pytest.approx(-env.block_type.mass * GRAVITY, rel=0.10)
    touching = [i for i in infos if i["peak_force_base_n"] > 0.0 and not i["released"]]
    assert touching, "the block never touched the base while held"
    assert max(i["wrench"][2] for i in touching) > rest + 2.0
    last = infos[-1]
    assert last["peak_force_n"] == max(last["peak_force_base_n"], last["peak_force_table_n"]) > 2.0
    assert last["is_success"]
    env.close()


def test_success_requires_the_peak_force_under_the_limit():
    kw = {"block": "rect", "wrench_obs": True}
    ok, _ = _episode(PlaceBlockEnv(**kw), ScriptedPlacer(block="rect"), 1_000_004)
    strict, _ = _episode(PlaceBlockEnv(max_peak_force=1.0, **kw), ScriptedPlacer(block="rect"), 1_000_004)
    assert ok[-1]["is_success"] and ok[-1]["peak_force_n"] > 1.0
    assert strict[-1]["pos_err"] == ok[-1]["pos_err"] and not strict[-1]["is_success"]


def test_wrench_observation_is_opt_in_and_appended():
    assert OBS_LAYOUT.size == 84 and OBS_LAYOUT_WRENCH.size == 90
    assert all(OBS_LAYOUT_WRENCH[n] == s for n, s in OBS_LAYOUT.slices.items())
    env = PlaceBlockEnv(block="rect", wrench_obs=True)
    obs, info = env.reset(seed=3)
    assert obs.shape == (90,) and env.observation_space.shape == (90,)
    np.testing.assert_allclose(obs[OBS_LAYOUT_WRENCH["wrench"]], info["wrench"], rtol=1e-6, atol=1e-6)
    plain = PlaceBlockEnv(block="rect")
    o2, _ = plain.reset(seed=3)
    np.testing.assert_array_equal(obs[:84], o2)
    with pytest.raises(ValueError, match="wrench_obs"):
        GuardedPlacer.for_env(plain)
    with pytest.raises(ValueError, match="wrench"):
        GuardedPlacer(block="rect")(o2)
    env.close()
    plain.close()


# -- the guarded placer ------------------------------------------------------------------------


@pytest.mark.parametrize("direction", ["up", "down"])
def test_guarded_survives_a_table_3mm_off_where_scripted_does_not(direction):
    """SL blocks, the table's height error alone, near +3 mm (higher than believed) and -3 mm.

    Measured: up, the script pushes the block 3 mm into the structure (peak 26-36 N, base
    moved up to 3.7 mm) and fails; down, it lets go 3 mm high and the block drops flat (it
    succeeds: only the pushing direction breaks the script without other errors).  The
    guarded placer lets go on contact in both directions.
    """
    seeds = TABLE_UP if direction == "up" else TABLE_DOWN
    env = PlaceBlockEnv(block="sl", uncertainty=TABLE, wrench_obs=True)
    guarded = [_episode(env, GuardedPlacer.for_env(env), s)[0][-1] for s in seeds]
    assert all(i["is_success"] for i in guarded), [(i["pos_err"], i["peak_force_n"]) for i in guarded]
    assert max(i["peak_force_n"] for i in guarded) < 20.0
    if direction == "up":
        scripted = [_episode(env, ScriptedPlacer.for_env(env), s)[0][-1] for s in seeds]
        assert sum(i["is_success"] for i in scripted) < len(seeds)
        assert max(i["peak_force_n"] for i in scripted) > 25.0
    env.close()


def test_release_latch_never_closes_the_gripper_again():
    env = PlaceBlockEnv(block="sl", uncertainty="cell", wrench_obs=True)
    pol = GuardedPlacer.for_env(env)
    for seed in (11, 12, 13):
        _, actions = _episode(env, pol, seed)
        closure = [float(a[6]) for a in actions]
        first_open = next(k for k, c in enumerate(closure) if c < 1.0)
        assert all(c < 1.0 for c in closure[first_open:])
    env.close()


def test_cli_guarded_under_cell_writes_the_new_keys(tmp_path, capsys):
    out = tmp_path / "g.json"
    rc = evaluate_place.main(["--policy", "guarded", "--block", "rect", "--uncertainty", "cell", "--episodes", "2",
                              "--seed", "1000000", "--json", str(out), "--no-progress"])  # fmt: skip
    assert rc == 0
    d = json.loads(out.read_text())
    assert d["uncertainty"] == "cell" and d["policy"] == "guarded" and d["episodes"] == 2
    assert d["peak_force_n_p95"] >= d["peak_force_n_mean"] * 0.5 > 0.0
    assert d["env_kwargs"]["wrench_obs"] is True and len(d["peak_forces_n"]) == 2
    with pytest.raises(SystemExit) as exc:
        evaluate_place.main(["--policy", "scripted", "--uncertainty", "cel", "--episodes", "1"])
    assert exc.value.code == 2 and "did you mean 'cell'" in capsys.readouterr().err


def test_a_block_slid_in_sideways_is_let_go_at_its_believed_target() -> None:
    """Slid against a neighbour's face (mixed_plinth's plinth_b), the contact force may never come: a
    brick gives way at ~2 N. Going straight down, the believed target never lets go (the wrist does)."""
    env = PlaceBlockEnv(block="rect", wrench_obs=True)
    try:
        obs, _ = env.reset(seed=5000)
        obs, *_ = env.step(np.array([0.0] * 6 + [1.0], dtype=np.float32))  # time > 0: not a new episode
    finally:
        env.close()
    o = layout_for(obs.shape[0]).decode(obs)
    at_target = dataclasses.replace(o, held_target_pos=o.held_pos.copy(), held_target_rot=o.held_rot.copy())
    cfg = PlaceEnvConfig(block="rect", wrench_obs=True)
    sideways = GuardedPlacer.for_config(cfg, approach=(0.0, -1.0, 0.0), approach_height=0.03)
    down = GuardedPlacer.for_config(cfg)
    sideways._act(at_target)
    down._act(at_target)
    assert sideways.latched and not down.latched


def test_release_lift_backs_off_holding_the_block_then_lets_go() -> None:
    """With ``release_lift`` the first actions after the wrist felt contact move the TCP back up the
    approach with the gripper closed; only then does the gripper open.  Off (the default), it opens at once."""
    env = PlaceBlockEnv(block="rect", wrench_obs=True)
    cfg = PlaceEnvConfig(block="rect", wrench_obs=True)
    tcp_z = OBS_LAYOUT_WRENCH["tcp_pos"].start + 2
    first_open = {}
    for lift in (0.0, 0.002):
        policy = GuardedPlacer.for_config(cfg, release_lift=lift, lift_speed=0.02)
        obs, _ = env.reset(seed=1_000_004)
        zs, closures, done, info = [float(obs[tcp_z])], [], False, {}
        while not done:
            a = policy(obs)
            closures.append(float(a[6]))
            obs, _, done, _, info = env.step(a)
            zs.append(float(obs[tcp_z]))
        k = next(i for i, c in enumerate(closures) if c < 0.99)
        first_open[lift] = k
        if lift:
            assert policy._lift_steps(0.0) == 2
            assert zs[k] - zs[k - 2] > 0.0015  # backed off about 2 mm, holding the block
        assert info["pos_err"] < 0.005
    assert first_open[0.002] == first_open[0.0] + 2
    env.close()
    with pytest.raises(ValueError, match="release_lift"):
        GuardedPlacer(release_lift=-0.001)


def test_cli_estimator_and_release_lift_reach_the_run(tmp_path, capsys):
    out = tmp_path / "g.json"
    rc = evaluate_place.main(["--policy", "guarded", "--block", "rect", "--uncertainty", "cell",
                              "--estimator", "kalman", "--release-lift", "0.002", "--episodes", "1",
                              "--seed", "1000000", "--json", str(out), "--no-progress"])  # fmt: skip
    assert rc == 0
    d = json.loads(out.read_text())
    assert d["env_kwargs"]["estimator"] == "kalman" and d["release_lift_m"] == 0.002
    capsys.readouterr()
    assert evaluate_place.main(["--policy", "scripted", "--release-lift", "0.002", "--episodes", "1"]) == 2
    assert "--release-lift is an option of --policy guarded" in capsys.readouterr().err
    assert evaluate_place.main(["--policy", "guarded", "--release-lift", "-1", "--episodes", "1"]) == 2
    assert "release_lift must be >= 0" in capsys.readouterr().err


def test_residual_lift_lets_the_policy_choose_the_back_off_at_contact() -> None:
    """With ``residual_lift`` the 7th entry at felt contact decides: at least 0.5 backs the block off first,
    below it lets go at once; the rollout with the back-off is the guarded placer's with ``release_lift``."""
    kw = dict(block="rect", residual=True, residual_base="guarded", residual_release=True, residual_lift=0.002,
              wrench_obs=True, prev_action_obs=True, action_space="cartesian")  # fmt: skip
    env = PlaceBlockEnv(**kw)
    grip = OBS_LAYOUT_RESIDUAL_GRIPPER
    opened_at = {}
    for u in (0.7, 0.3):
        obs, _ = env.reset(seed=1_000_004)
        a = np.array([0.0] * 6 + [u], dtype=np.float32)
        closures, done, info = [float(obs[grip])], False, {}
        while not done:
            obs, _, done, _, info = env.step(a)
            closures.append(float(obs[grip]))
        opened_at[u] = next(i for i in range(1, len(closures)) if closures[i] < closures[i - 1] - 0.02)
        assert info["pos_err"] < 0.005
    assert opened_at[0.7] == opened_at[0.3] + 2
    env.close()
    with pytest.raises(ValueError, match="residual_lift needs residual_release"):
        PlaceEnvConfig(residual_lift=0.002)
    with pytest.raises(ValueError, match="residual_lift must be >= 0"):
        PlaceEnvConfig(residual=True, residual_base="guarded", wrench_obs=True, residual_release=True,
                       residual_lift=-1.0)  # fmt: skip


def test_a_block_slid_in_sideways_is_not_let_go_on_a_force_spike_far_above_its_target():
    """A sideways approach starts level with the target along the approach, 0.3 m above it; only near the
    target across the approach too does the guarded descent count (GUARD_LATERAL). Before, one reading
    3 N off along the approach let go of mixed_plinth's side-placed brick 0.19 m up."""
    env = PlaceBlockEnv(block="rect", wrench_obs=True, wrench_force_noise=0.0, wrench_torque_noise=0.0)
    placer = GuardedPlacer(block="rect", approach=(0.0, -1.0, 0.0))
    obs, _ = env.reset(seed=1_000_004)
    for k in range(6):
        o = np.array(obs, dtype=float)
        if k >= 2:
            o[OBS_LAYOUT_WRENCH["wrench"].start + 1] += 5.0  # +5 N along y: against the approach
        obs, _, _, _, info = env.step(placer(o))
        assert not placer.latched, f"let go at step {k}, {1000 * (info['pos_err']):.0f} mm from the target"
    # The same spike in a straight-down descent within the guard: contact, let go.
    near = GuardedPlacer(block="rect")
    near._baseline, near._over = 0.0, 0
    o = np.array(obs, dtype=float)
    target = o[OBS_LAYOUT_WRENCH["held_target_pos"]]
    o[OBS_LAYOUT_WRENCH["held_pos"]] = target + np.array([0.0, 0.0, 0.002])
    o[OBS_LAYOUT_WRENCH["wrench"].start + 2] += 5.0
    near(o)
    assert near.latched
    env.close()


def test_a_release_begun_at_the_end_of_one_episode_goes_on_in_the_next():
    """A build chains episodes of one placement; one that ends while the fingers open must not close them on
    the block again (mixed_field seed 0 under cell: the next episode re-gripped the hooked block, shoved it
    and the block below 36 mm)."""
    env = PlaceBlockEnv(block="rect", wrench_obs=True)
    obs, _ = env.reset(seed=1_000_004)
    fresh, going_on = GuardedPlacer(block="rect"), GuardedPlacer(block="rect")
    going_on.continue_release()
    a_fresh, a_going_on = fresh(obs), going_on(obs)  # time 0: both reset
    assert not fresh.latched and a_fresh[6] == pytest.approx(1.0)  # holds the block
    assert going_on.latched and a_going_on[6] < 1.0  # lets go
    np.testing.assert_allclose(a_going_on[:3], 0.0, atol=1e-9)  # and holds still while the fingers open
    going_on.reset()  # the request is for one episode only
    assert not going_on.latched
    env.close()


def test_brake_height_slows_a_fast_near_approach_before_the_guarded_descent():
    """A task's near speed (50 mm/s among neighbours) wins over the guarded speed unless brake_height is
    given; with it the block 8 mm above its target comes down at the landing speed."""
    env = PlaceBlockEnv(block="rect", wrench_obs=True, action_space="cartesian")
    obs, _ = env.reset(seed=1_000_004)
    o = np.array(obs, dtype=float)
    o[OBS_LAYOUT_WRENCH["held_pos"]] = o[OBS_LAYOUT_WRENCH["held_target_pos"]] + np.array([0.0, 0.0, 0.008])
    o[OBS_LAYOUT_WRENCH["held_rot"]] = o[OBS_LAYOUT_WRENCH["held_target_rot"]]
    o[OBS_LAYOUT_WRENCH["held_vel"]] = 0.0
    o[OBS_LAYOUT_WRENCH["time"]] = 0.5
    near = {"block": "rect", "near_height": 0.035, "near_speed": 0.05, "action_space": "cartesian"}
    fast = GuardedPlacer(**near)
    slow = GuardedPlacer(**near, brake_height=0.010)
    v_fast = fast(o)[:3] * fast.max_tcp_speed
    v_slow = slow(o)[:3] * slow.max_tcp_speed
    assert v_fast[2] == pytest.approx(-0.05, abs=1e-6)  # straight down at the near speed
    assert v_slow[2] == pytest.approx(-slow.landing_speed, abs=1e-6)  # braked to the guarded speed
    env.close()
