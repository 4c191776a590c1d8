"""The residual over the guarded controller (issue 13): a zero residual is the guarded controller
itself, the policy's 7th entry lets go or vetoes letting go, the previous action is observed, and
``train_place --over guarded`` configures all of it."""

from __future__ import annotations

import numpy as np
import pytest

from skills.placing import GuardedPlacer, PlaceBlockEnv
from skills.placing import train as train_place
from skills.placing.config import PlaceEnvConfig
from skills.placing.scripted import LIMIT_RELEASE_STEPS
from skills.placing.spaces import OBS_LAYOUT_RESIDUAL, layout_for
from skills.placing.task import MAX_STEPS

OVER = dict(train_place.OVER_GUARDED_ENV)
SEED = 1_000_003


def _env(**kw: object) -> PlaceBlockEnv:
    return PlaceBlockEnv(block="rect", uncertainty="cell", **{**OVER, **kw})


def _rollout(env: PlaceBlockEnv, action_at) -> tuple[list[dict], list[np.ndarray]]:
    obs, info = env.reset(seed=SEED)
    infos, obss, done, t = [info], [obs], False, 0
    while not done:
        obs, _, done, trunc, info = env.step(action_at(t))
        done = done or trunc
        infos.append(info)
        obss.append(obs)
        t += 1
    return infos, obss


def _say(u: float, motion: tuple[float, ...] = (0.0,) * 6):
    return lambda t: np.array([*motion, u], dtype=np.float32)


def test_a_zero_residual_is_the_guarded_controller_itself() -> None:
    env = _env()
    infos, _ = _rollout(env, _say(0.5))
    # The same episode, the guarded controller alone in the same action space (no residual).
    alone = PlaceBlockEnv(block="rect", uncertainty="cell", action_space="cartesian", wrench_obs=True)
    pol = GuardedPlacer.for_env(alone)
    obs, _ = alone.reset(seed=SEED)
    done, info = False, {}
    while not done:
        obs, _, done, trunc, info = alone.step(pol(obs))
        done = done or trunc
    assert len(infos) - 1 == info["step"]
    assert infos[-1]["pos_err"] == info["pos_err"] and infos[-1]["released"] == info["released"]
    assert infos[-1]["is_success"]  # a seed the guarded controller places


def test_the_policy_lets_go_early_or_vetoes_letting_go() -> None:
    env = _env()
    guarded, _ = _rollout(env, _say(0.5))
    released_at = next(i for i, inf in enumerate(guarded) if inf["released"])
    # "Let go now" far from the target is not heard: the first steps' say changes nothing.
    early, _ = _rollout(env, lambda t: np.array([0.0] * 6 + [0.0 if t < 5 else 0.5], dtype=np.float32))
    assert next(i for i, inf in enumerate(early) if inf["released"]) == released_at
    assert early[-1]["pos_err"] == guarded[-1]["pos_err"]
    # Said every step, it is heard once the guarded descent begins: before the wrist feels contact.
    now, _ = _rollout(env, _say(0.0))
    assert now[-1]["released"]
    assert next(i for i, inf in enumerate(now) if inf["released"]) < released_at
    # "Not now", every step: the wrist's contact never lets go; only the time limit's release does (a
    # veto does not hold the block past it), so it is let go late, with just the steps the release needs.
    never, _ = _rollout(env, _say(1.0))
    vetoed_at = next(i for i, inf in enumerate(never) if inf["released"])
    assert vetoed_at >= MAX_STEPS - LIMIT_RELEASE_STEPS > released_at


def test_the_residual_moves_the_block_without_a_gate() -> None:
    """No gate near the target: a constant sideways residual shifts where the block lands."""
    env = _env()
    base, _ = _rollout(env, _say(0.5))
    pushed, _ = _rollout(env, _say(0.5, (1.0, 0.0, 0.0, 0.0, 0.0, 0.0)))
    assert pushed[-1]["pos_err"] > base[-1]["pos_err"] + 0.002


def test_the_previous_action_is_observed() -> None:
    env = _env()
    assert env.observation_space.shape == (OBS_LAYOUT_RESIDUAL.size,) == (97,)
    assert layout_for(97) is OBS_LAYOUT_RESIDUAL
    obs, _ = env.reset(seed=SEED)
    assert np.all(obs[OBS_LAYOUT_RESIDUAL["prev_action"]] == 0.0)
    a = np.array([0.3, -2.0, 0.0, 0.1, 0.0, 0.0, 0.6], dtype=np.float32)
    obs, *_ = env.step(a)
    seen = OBS_LAYOUT_RESIDUAL.decode(obs).prev_action
    assert seen is not None
    np.testing.assert_allclose(seen, np.clip(a, env.action_space.low, env.action_space.high), atol=1e-6)


def test_bad_combinations_are_refused_with_the_option_named() -> None:
    with pytest.raises(ValueError, match="residual_base 'guarded' reads the wrist wrench"):
        PlaceEnvConfig(residual=True, residual_base="guarded")
    with pytest.raises(ValueError, match="residual_release needs residual=True and residual_base='guarded'"):
        PlaceEnvConfig(residual=True, residual_release=True)
    with pytest.raises(ValueError, match="unknown residual_base 'gaurded'.*guarded"):
        PlaceEnvConfig(residual=True, residual_base="gaurded")
    with pytest.raises(ValueError, match="release must be"):
        GuardedPlacer().act(np.zeros(90), release=3)


def test_train_place_over_guarded_configures_the_env(tmp_path) -> None:
    a = train_place._parser().parse_args(
        ["--block", "sl", "--over", "guarded", "--uncertainty", "cell", "--n-envs", "2", "--out", str(tmp_path)]
    )
    cfg = train_place.config_from_args(a)
    assert cfg.n_envs == 2 and cfg.release_noise == 0.15
    env = PlaceEnvConfig.from_dict({"block": cfg.block, **cfg.env_kwargs})
    assert env.residual_base == "guarded" and env.residual_release and env.prev_action_obs and env.wrench_obs
    assert env.residual_gate is None and env.uncertainty == "cell"
    assert train_place.main(["--paper", "--over", "guarded", "--out", str(tmp_path)]) == 2
    assert train_place.main(["--n-envs", "0", "--out", str(tmp_path)]) == 2


def test_the_anchored_actor_loss_pulls_toward_add_nothing() -> None:
    """The critic's q1_forward (TD3's actor loss alone uses it) is Q minus mean|Q|/alpha * mean(a^2)."""
    import torch

    env = _env()
    model = train_place.anchored_td3()("MlpPolicy", env, anchor=0.5, learning_starts=0, device="cpu", seed=0)
    obs = torch.as_tensor(np.stack([env.reset(seed=SEED + k)[0] for k in range(4)]))
    zero, some = torch.zeros((4, 7)), torch.full((4, 7), 0.6)
    plain = type(model.critic).q1_forward
    with torch.no_grad():
        for a in (zero, some):
            q = plain(model.critic, obs, a)
            expected = q - q.abs().mean() / 0.5 * (a**2).mean(dim=1, keepdim=True)
            torch.testing.assert_close(model.critic.q1_forward(obs, a), expected)
        assert torch.equal(model.critic.q1_forward(obs, zero), plain(model.critic, obs, zero))
    # The critics' own loss (their forward) is untouched.
    with torch.no_grad():
        torch.testing.assert_close(model.critic(obs, some)[0], plain(model.critic, obs, some))
