"""The goal-conditioned placing env (skills.placing.goal) and HER training on it (issue 13, item 4)."""

from __future__ import annotations

import json
import pickle

import gymnasium as gym
import numpy as np
import pytest

import skills
from skills.placing.goal import GoalPlaceEnv, GoalPolicy, GripperLatch, split_observation
from skills.placing.spaces import OBS_LAYOUT
from skills.placing.train import TrainConfig, main, train


def _env(**kw) -> GoalPlaceEnv:
    return GoalPlaceEnv(gym.make(skills.PLACE_ENV_ID, block="rect", action_space="joint", residual=False), **kw)


def _tiny_her_run() -> TrainConfig:
    """300 steps of the paper formulation with HER and the latch: seconds, enough to write every file."""
    return TrainConfig(
        block="rect", steps=300, learning_starts=120, batch_size=32, net_arch=(32, 32), eval_every=300,
        eval_episodes=2, checkpoint_every=300, buffer_size=5_000, actor_warmup=0, residual_penalty=0.0,
        action_noise=0.1, release_noise=0.3, gripper="latch", her=True,
        env_kwargs={"action_space": "joint", "residual": False},
    )  # fmt: skip


def test_the_reward_for_the_true_goal_is_the_envs_and_another_goal_costs_more():
    env = _env()
    rng = np.random.default_rng(3)
    checked = terminal = 0
    for seed in (0, 1):
        obs, _ = env.reset(seed=seed)
        assert obs["observation"].shape == (75,) and obs["desired_goal"].shape == (9,)
        done = False
        while not done:
            a = rng.uniform(-1, 1, 7).astype(np.float32)
            a[6] = 0.0 if env.unwrapped._t < 20 else -1.0  # hold, then let go
            obs, reward, term, trunc, info = env.step(a)
            got = env.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)
            assert got == pytest.approx(reward, rel=1e-5, abs=1e-9)
            checked += 1
            done = term or trunc
        terminal += 1
        # the final step's cost depends on the goal: the block's own final pose costs least
        ach = obs["achieved_goal"]
        far = obs["desired_goal"].copy()
        far[:3] += 0.05
        batch = env.compute_reward(np.stack([ach, ach]), np.stack([ach, far]), [info, info])
        assert batch.shape == (2,) and batch[0] > batch[1]
        assert batch[0] >= reward - 1e-6
        # before the end the reward is the same whatever the goal (only the last step is charged the pose)
        mid = dict(info, terminal=False)
        assert env.compute_reward(ach, far, mid) == pytest.approx(env.compute_reward(ach, ach, mid))
    assert checked > 20 and terminal == 2


def test_the_observation_drops_the_held_target_and_keeps_everything_else():
    o = np.arange(OBS_LAYOUT.size, dtype=np.float32)
    d = split_observation(o)
    s = OBS_LAYOUT.slices
    assert list(d["desired_goal"]) == list(o[s["held_target_pos"]]) + list(o[s["held_target_rot"]])
    assert list(d["achieved_goal"]) == list(o[s["held_pos"]]) + list(o[s["held_rot"]])
    kept = set(d["observation"].tolist())
    assert not kept & set(d["desired_goal"].tolist())
    assert kept | set(d["desired_goal"].tolist()) == set(o.tolist())


def test_the_latch_holds_by_default_and_lets_go_once_for_good():
    latch = GripperLatch()
    a = np.zeros(7, dtype=np.float32)
    assert latch(a)[6] == 1.0  # an actor at 0 holds the block (the env's own command would open to 0.5)
    a[6] = -0.6
    assert latch(a)[6] == 0.0
    a[6] = 1.0
    assert latch(a)[6] == 0.0  # let go stays let go
    latch.reset()
    assert latch(a)[6] == 1.0
    # in the env: an untrained actor's 0 keeps the block in the fingers for the whole episode
    env = _env()
    env.reset(seed=4)
    for _ in range(10):
        *_, info = env.step(np.zeros(7, dtype=np.float32))
    assert not info["released"]
    plain = gym.make(skills.PLACE_ENV_ID, block="rect", action_space="joint", residual=False)
    plain.reset(seed=4)
    for _ in range(10):
        _, _, term, _, info = plain.step(np.r_[np.zeros(6), 0.5].astype(np.float32))
        if term:
            break
    assert info["released"] and info["step"] <= 3  # the paper's closure command at 0.5: dropped at once


def test_goal_policy_acts_on_flat_observations_and_restarts_its_latch():
    class Model:  # SB3-like: predict(dict) -> (action, state)
        def __init__(self):
            self.seen = []

        def predict(self, obs, deterministic=True):
            self.seen.append(obs)
            return np.r_[np.full(6, 0.25), -1.0].astype(np.float32), None

    m = Model()
    pol = GoalPolicy(m)
    env = gym.make(skills.PLACE_ENV_ID, block="rect", action_space="joint", residual=False)
    obs, _ = env.reset(seed=0)
    a, _ = pol.predict(obs)
    assert set(m.seen[0]) == {"observation", "achieved_goal", "desired_goal"}
    assert np.allclose(a[:6], 0.25) and a[6] == 0.0  # below the latch: let go
    m.predict = lambda o, deterministic=True: (np.r_[np.zeros(6), 1.0].astype(np.float32), None)
    later = obs.copy()
    later[OBS_LAYOUT["time"]] = 0.5
    assert pol.predict(later)[0][6] == 0.0  # still let go
    assert pol.predict(obs)[0][6] == 1.0  # time 0: a new episode, the latch restarted


def test_her_training_runs_relabels_and_its_policy_evaluates_on_the_plain_env(tmp_path):
    cfg = _tiny_her_run()
    final = train(cfg, tmp_path, progress=False)
    from stable_baselines3 import TD3

    rows = (tmp_path / "eval.csv").read_text().strip().splitlines()
    assert len(rows) == 1 + 2  # header, 0 and 300 steps: the model ran on the plain env through GoalPolicy
    meta = json.loads((tmp_path / "place_rect.train.json").read_text())
    assert meta["config"]["her"] is True and meta["config"]["gripper"] == "latch"
    # the replay buffer relabels: most sampled goals are poses the block reached, not its targets
    from stable_baselines3.common.vec_env import DummyVecEnv

    model = TD3.load(final, env=DummyVecEnv([_env]), device="cpu")  # a HER model loads with its env
    model.load_replay_buffer(tmp_path / "replay_buffer.pkl")
    buf = model.replay_buffer
    assert type(buf).__name__ == "HerReplayBuffer"
    targets = {tuple(np.round(g, 5)) for g in buf.observations["desired_goal"][: buf.pos, 0]}
    batch = buf.sample(200)
    goals = batch.observations["desired_goal"].numpy()
    relabelled = sum(tuple(np.round(g, 5)) not in targets for g in goals)
    assert 0.6 * 200 < relabelled < 200  # 4 relabelled per real one: 80 %
    assert all(i["cost_intermediate"] > 0 for i in buf.infos[: buf.pos, 0])  # what compute_reward needs


def test_cli_her_needs_the_paper_formulation(tmp_path, capsys):
    assert main(["--her", "--steps", "10", "--out", str(tmp_path)]) == 2
    assert "--paper" in capsys.readouterr().err


def test_scripted_demonstrations_fill_the_buffer_and_behaviour_cloning_fits_them():
    import torch
    from stable_baselines3.common.vec_env import DummyVecEnv

    from skills.placing.train import _make_model, add_demonstrations, clone_behaviour

    cfg = TrainConfig(
        block="rect", steps=10, batch_size=64, net_arch=(64, 64), buffer_size=5_000, gripper="latch", her=True,
        demos=3, env_kwargs={"action_space": "joint", "residual": False},
    )  # fmt: skip
    model = _make_model(cfg, DummyVecEnv([_env]))
    obs, actions = add_demonstrations(model, cfg)
    n = len(actions)
    assert 3 * 10 < n < 3 * 60 and model.replay_buffer.pos == n  # every demonstration step is in the buffer
    assert set(obs) == {"observation", "achieved_goal", "desired_goal"} and obs["observation"].shape == (n, 75)
    assert actions[0, 6] == 1.0 and (actions[:, 6] == -1.0).sum() >= 3  # held, then let go in each episode

    def mse() -> float:
        with torch.no_grad():
            pred = model.actor({k: torch.as_tensor(v) for k, v in obs.items()})
        return float(((pred - torch.as_tensor(actions)) ** 2).mean())

    before = mse()
    clone_behaviour(model, obs, actions, 300, 64)
    assert mse() < 0.5 * before
    for p, q in zip(model.actor.parameters(), model.actor_target.parameters(), strict=True):
        assert torch.equal(p, q)  # the target starts at the clone


def test_normalised_observations_are_kept_with_the_run_and_used_by_its_policy(tmp_path):
    from stable_baselines3.common.vec_env import VecNormalize

    from skills.placing.train import NORMALIZE_FILE

    cfg = TrainConfig(
        block="rect", steps=200, learning_starts=100, batch_size=32, net_arch=(32, 32), eval_every=10_000,
        eval_episodes=1, checkpoint_every=10_000, buffer_size=5_000, actor_warmup=0, residual_penalty=0.0,
        gripper="latch", her=True, normalize_obs=True, env_kwargs={"action_space": "joint", "residual": False},
    )  # fmt: skip
    train(cfg, tmp_path, progress=False)
    with (tmp_path / NORMALIZE_FILE).open("rb") as f:
        stats = pickle.load(f)  # what VecNormalize.save wrote (the statistics, without the envs)
    assert isinstance(stats, VecNormalize)
    assert (tmp_path / f"place_rect.{NORMALIZE_FILE}").is_file()
    assert stats.obs_rms["observation"].count > 200  # updated on every training step
    assert stats.obs_rms["desired_goal"].var.max() > 0  # the targets vary between episodes
    # the policy sees what the network was trained on: the observation normalised
    seen = []

    class Model:
        def predict(self, obs, deterministic=True):
            seen.append(obs)
            return np.zeros(7, dtype=np.float32), None

    pol = GoalPolicy(Model(), normalize=stats.normalize_obs)
    env = gym.make(skills.PLACE_ENV_ID, block="rect", action_space="joint", residual=False)
    obs, _ = env.reset(seed=1_000_000)
    pol.predict(obs)
    raw = split_observation(obs)
    assert not np.allclose(seen[0]["desired_goal"], raw["desired_goal"])
    assert np.allclose(seen[0]["desired_goal"], stats.normalize_obs(raw)["desired_goal"])


def test_the_clone_anchor_pulls_toward_the_frozen_clone_and_comes_back_on_resume(tmp_path):
    """``--anchor-to clone``: the actor loss's pull is toward the behaviour clone's action, not toward 0."""
    import torch
    from stable_baselines3.common.vec_env import DummyVecEnv

    from skills.placing import train as tp

    cfg = TrainConfig(
        block="rect", steps=200, learning_starts=100, batch_size=32, net_arch=(32, 32), eval_every=200,
        eval_episodes=1, checkpoint_every=200, buffer_size=5_000, actor_warmup=100, residual_penalty=0.0,
        action_noise=0.1, release_noise=0.3, gripper="latch", her=True, demos=2, bc_steps=50, anchor=0.5,
        anchor_to="clone", env_kwargs={"action_space": "joint", "residual": False},
    )  # fmt: skip
    train(cfg, tmp_path, progress=False)
    saved = torch.load(tmp_path / tp.ANCHOR_FILE, weights_only=True)
    model = tp.anchored_td3().load(tmp_path / "checkpoint.zip", env=DummyVecEnv([_env]), device="cpu")
    assert model.reference is None  # not in the zip: the run folder's ANCHOR_FILE brings it back
    tp.set_reference(model, saved)
    env = _env()
    first = [env.reset(seed=k)[0] for k in range(4)]
    obs = {key: torch.as_tensor(np.stack([o[key] for o in first])) for key in first[0]}
    with torch.no_grad():
        ref = model.reference(obs)
    assert not torch.equal(ref, torch.zeros_like(ref))  # the clone acts
    plain = type(model.critic).q1_forward
    with torch.no_grad():
        q_ref = plain(model.critic, obs, ref)
        torch.testing.assert_close(model.critic.q1_forward(obs, ref), q_ref)  # no pull at the clone's action
        zero = torch.zeros_like(ref)
        q0 = plain(model.critic, obs, zero)
        expected = q0 - q0.abs().mean() / 0.5 * (ref**2).mean(dim=1, keepdim=True)
        torch.testing.assert_close(model.critic.q1_forward(obs, zero), expected)  # pulled: 0 is off the clone
    # the actor's gradient flows through the pull; the frozen clone gets none
    loss = -model.critic.q1_forward(obs, model.actor(obs)).mean()
    loss.backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in model.actor.parameters())
    assert all(p.grad is None for p in model.reference.parameters())


def test_cli_clone_anchor_and_cloning_need_their_demonstrations(tmp_path, capsys):
    assert main(["--paper", "--her", "--bc-steps", "10", "--out", str(tmp_path)]) == 2
    assert "--demos" in capsys.readouterr().err
    assert main(["--paper", "--her", "--demos", "2", "--anchor-to", "clone", "--out", str(tmp_path)]) == 2
    assert "--bc-steps" in capsys.readouterr().err


def test_a_goal_conditioned_zip_converts_to_the_safe_format_and_acts_the_same(tmp_path):
    # A MultiInputPolicy reads the Dict's entries in sorted-key order; each is a selection of the flat
    # observation, so the converted actor is a plain MLP on obs[input_index], behind the same latch.
    import torch
    from stable_baselines3 import TD3
    from stable_baselines3.common.vec_env import DummyVecEnv

    from skills.placing import PlaceBlockEnv, held_out_seeds
    from skills.placing.config import PlaceEnvConfig
    from skills.placing.goal import LatchedPolicy, convert_goal_zip
    from skills.placing.policies import load_learned
    from skills.placing.policy_file import PolicyUnsafe, read_sb3_zip

    model = TD3("MultiInputPolicy", DummyVecEnv([_env]), policy_kwargs={"net_arch": [16, 16]}, seed=3, device="cpu")
    with torch.no_grad():  # an actor far from its initialisation, that holds the block (the latch's entry high)
        for p in model.actor.parameters():
            p.add_(0.3 * torch.randn_like(p))
        model.actor.mu[-2].bias[6] = 3.0
    model.save(tmp_path / "goal.zip")
    with pytest.raises(PolicyUnsafe, match="not a Box"):  # a plain read refuses the Dict
        read_sb3_zip(tmp_path / "goal.zip")
    weights, config = convert_goal_zip(tmp_path / "goal.zip", tmp_path / "goal_policy")
    doc = json.loads(config.read_text())
    assert doc["actor"]["gripper"] == "latch" and doc["actor"]["input_dim"] == OBS_LAYOUT.size
    assert len(doc["actor"]["input_index"]) == doc["actor"]["obs_dim"] == 2 * 9 + OBS_LAYOUT.size - 9
    policy = load_learned(weights, PlaceEnvConfig(action_space="joint", residual=False))
    assert isinstance(policy, LatchedPolicy)
    from_zip = load_learned(tmp_path / "goal.zip", PlaceEnvConfig(action_space="joint", residual=False))
    assert isinstance(from_zip, LatchedPolicy)  # the zip itself loads the same way, nothing unpickled
    reference = GoalPolicy(model)
    env = PlaceBlockEnv(block="rect", action_space="joint", residual=False, exact_reset=True)
    compared = 0
    try:
        for seed in held_out_seeds(2):
            obs, _ = env.reset(seed=seed)
            for _ in range(25):
                a, _ = policy.predict(obs)
                b, _ = reference.predict(obs)
                raw, _ = model.predict(split_observation(obs), deterministic=True)
                assert np.allclose(policy.predictor.predict(obs)[0], raw, atol=1e-6)
                assert np.allclose(a, b, atol=1e-6)  # the same latch too
                assert np.allclose(from_zip.predict(obs)[0], a, atol=1e-6)
                compared += 1
                obs, _, term, trunc, _ = env.step(a)
                if term or trunc:
                    break
    finally:
        env.close()
    assert compared >= 40


def test_ship_makes_a_goal_conditioned_run_the_paper_policy(tmp_path, monkeypatch):
    from skills.placing import policies, ship
    from skills.placing.goal import LatchedPolicy

    cfg = _tiny_her_run()
    run = tmp_path / "run"
    train(cfg, run, progress=False)
    shipped = tmp_path / "policies"
    shipped.mkdir()
    monkeypatch.setattr(policies, "POLICY_DIR", shipped)
    monkeypatch.setattr(ship, "POLICY_DIR", shipped)
    assert ship.main([str(run), "--which", "final", "--episodes", "2", "--name", "td3"]) == 2  # not a flat run
    assert ship.main([str(run), "--which", "final", "--episodes", "2"]) == 0
    names = sorted(p.name for p in shipped.iterdir())
    stem = "place_rect_paper"
    assert names == sorted(["SHA256SUMS", *(stem + s for s in (".pt", ".policy.json", ".env.json", ".train.json"))])
    predictor, env_kwargs, name = policies.load_policy("paper", "rect")
    assert isinstance(predictor, LatchedPolicy) and name == stem + ".pt"
    assert env_kwargs["action_space"] == "joint" and not env_kwargs["residual"]
    record = json.loads((shipped / f"{stem}.train.json").read_text())
    assert record["eval"]["episodes"] == 2 and record["uncertainty"] == "none"
    assert np.allclose(ship.actions_on(predictor, record["reference_observations"]), record["reference_actions"])
    with pytest.raises(policies.PolicyMissing, match="no paper-formulation policy ships for sl"):
        policies.load_policy("paper", "sl")
