"""The placing observation's state estimator (:mod:`skills.placing.estimate`, env option ``estimator``):
exact on noise-free motion, averaging noise on a slow block without lagging a moving one, reset per
episode, and in the env closer to the true held block under ``cell`` than the raw readings."""

from __future__ import annotations

import numpy as np
import pytest

from skills.placing import PlaceBlockEnv, PlaceEnvConfig
from skills.placing.estimate import FILTERED, PoseFilter
from skills.placing.guarded import GuardedPlacer
from skills.placing.spaces import OBS_LAYOUT, OBS_LAYOUT_WRENCH
from skills.placing.task import DT

L = OBS_LAYOUT
HELD, VEL = L["held_pos"], L["held_vel"]


def _obs(pos: np.ndarray, vel: np.ndarray) -> np.ndarray:
    o = np.zeros(L.size)
    o[HELD], o[VEL] = pos, vel
    return o


def _track(f: PoseFilter, true: np.ndarray, vel: np.ndarray, noise: float, rng: np.random.Generator) -> np.ndarray:
    """Feed readings of the trajectory ``true`` (steps x 3) and its velocity; the held estimates."""
    out = []
    for p, v in zip(true, vel, strict=True):
        z = p + rng.normal(0.0, noise, 3)
        out.append(f.update(_obs(z, v + rng.normal(0.0, 0.001, 3)))[HELD])
    return np.array(out)


def test_noise_free_motion_passes_through_exactly() -> None:
    f = PoseFilter(L)
    v = np.array([0.004, -0.002, -0.01])
    true = np.array([0.1, 0.2, 0.3]) + np.arange(30)[:, None] * DT * v
    for p in true:
        est = f.update(_obs(p, v))[HELD]
        assert np.allclose(est, p, atol=1e-12)


def test_only_the_filtered_entries_change() -> None:
    f = PoseFilter(L)
    rng = np.random.default_rng(0)
    for _ in range(3):
        o = rng.normal(size=L.size)
        out = f.update(o)
        moved = np.flatnonzero(out != o)
        allowed = np.concatenate([np.arange(L.size)[L[p]] for p, _ in FILTERED])
        assert set(moved) <= set(allowed)


def test_a_still_block_s_readings_are_averaged() -> None:
    rng = np.random.default_rng(1)
    raw, est = [], []
    for _ in range(40):
        f = PoseFilter(L)
        true = np.tile([0.3, -0.2, 0.1], (40, 1))
        e = _track(f, true, np.zeros((40, 3)), 0.001, rng)
        est.append(np.abs(e[-1] - true[-1]))
        raw.append(np.abs(rng.normal(0.0, 0.001, 3)))
    # 40 readings of 1 mm noise: the estimate is well under half the raw error
    assert np.mean(est) < 0.4 * np.mean(raw)
    assert f.std is not None and np.all(f.std < 0.0005)


def test_a_moving_block_is_followed_without_lag() -> None:
    """An exponential mean of the readings trails a block moving at 1 cm/s by v*DT*(1-a)/a; the filter does not."""
    rng = np.random.default_rng(2)
    v = np.array([0.01, 0.0, -0.01])
    true = np.arange(60)[:, None] * DT * v
    bias_kf, bias_ema = [], []
    for _ in range(30):
        e = _track(PoseFilter(L), true, np.tile(v, (60, 1)), 0.001, rng)
        z = true + rng.normal(0.0, 0.001, true.shape)
        ema = z[0].copy()
        for k in range(1, 60):
            ema = 0.2 * z[k] + 0.8 * ema
        bias_kf.append(e[-1] - true[-1])
        bias_ema.append(ema - true[-1])
    lag = v * DT * 0.8 / 0.2  # 2 mm
    assert np.allclose(np.mean(bias_ema, axis=0), -lag, atol=0.0005)
    assert np.all(np.abs(np.mean(bias_kf, axis=0)) < 0.0003)
    assert np.mean(np.abs(bias_kf)) < 0.5 * 0.0008  # and less noisy than one reading


def test_reset_takes_the_next_reading_as_it_is() -> None:
    f = PoseFilter(L)
    f.update(_obs(np.zeros(3), np.zeros(3)))
    f.update(_obs(np.full(3, 0.001), np.zeros(3)))
    f.reset()
    assert f.std is None
    p = np.array([0.5, 0.5, 0.5])
    assert np.array_equal(f.update(_obs(p, np.zeros(3)))[HELD], p)


def test_bad_options_are_refused() -> None:
    with pytest.raises(ValueError, match="position_std"):
        PoseFilter(L, position_std=-0.001)
    with pytest.raises(ValueError, match="unknown estimator 'kalmann'.*kalman"):
        PlaceEnvConfig(estimator="kalmann")


def test_in_the_env_under_cell_the_estimate_is_closer_to_the_true_block() -> None:
    """The same episodes (same noise draws) with and without the estimator: the guarded controller's
    view of the held block, laterally, over the slow last part of the approach."""
    errs: dict[str, list[float]] = {}
    for est in ("none", "kalman"):
        kw = {"block": "rect", "wrench_obs": True, "uncertainty": "cell", "estimator": est}
        env = PlaceBlockEnv(**kw)
        pol = GuardedPlacer.for_config(PlaceEnvConfig.from_dict(kw))
        errs[est] = []
        for seed in (1_001_000, 1_001_001):
            o, _ = env.reset(seed=seed)
            for t in range(30):
                if t >= 20:
                    e = o[OBS_LAYOUT_WRENCH["held_pos"]][:2] - env._held_s[0][:2]
                    errs[est].append(float(np.linalg.norm(e)))
                o, *_ = env.step(pol(o))
        env.close()
    raw, kf = np.mean(errs["none"]), np.mean(errs["kalman"])
    assert raw > 0.0008  # 1 mm noise per axis
    assert kf < 0.6 * raw


def test_without_noise_the_estimator_passes_the_readings_through() -> None:
    """Under ``none`` the readings are exact: the env's filter, tuned to the cell's noise figures, changes nothing,
    and under ``cell`` it takes the model's figures (1 mm, 0.001 m/s)."""
    env_raw = PlaceBlockEnv(block="rect")
    env_kf = PlaceBlockEnv(block="rect", estimator="kalman")
    o1, _ = env_raw.reset(seed=1_000_003)
    o2, _ = env_kf.reset(seed=1_000_003)
    assert np.array_equal(o1, o2)
    hold = np.array([0.0] * 6 + [1.0], dtype=np.float32)
    for _ in range(5):
        o1, *_ = env_raw.step(hold)
        o2, *_ = env_kf.step(hold)
        assert np.array_equal(o1, o2)
    env_raw.close()
    env_kf.close()
    env = PlaceBlockEnv(block="rect", estimator="kalman", uncertainty="cell")
    env.reset(seed=1_000_003)
    f = env._estimator
    assert f is not None and (f.position_std, f.velocity_std) == (0.001, 0.001)
    env.close()
