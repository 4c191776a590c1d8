"""Training smoke run, checkpoint resume, save/load round trip, schedule."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from skills.placing.train import TrainConfig, main, paper_lr_schedule, train


def test_paper_schedule_steps_down_by_sqrt10():
    s = paper_lr_schedule(10**-4.5)
    lr0 = 10**-4.5
    assert s(1.0) == pytest.approx(lr0)
    assert s(0.61) == pytest.approx(lr0)  # 39 % done
    assert s(0.59) == pytest.approx(lr0 / math.sqrt(10))  # 41 % done
    assert s(0.3) == pytest.approx(lr0 / 10)  # 70 % done: after 40 and 60 %
    assert s(0.01) == pytest.approx(lr0 / math.sqrt(10) ** 5)  # 99 %: all five steps


def _small(**kw) -> TrainConfig:
    base = dict(
        block="rect", steps=300, learning_starts=100, batch_size=32, net_arch=(32, 32), eval_every=150,
        eval_episodes=2, checkpoint_every=150, buffer_size=5_000, actor_warmup=150,
    )  # fmt: skip
    base.update(kw)
    return TrainConfig(**base)


def test_smoke_run_writes_model_curve_and_resumes(tmp_path):
    cfg = _small()
    final = train(cfg, tmp_path, progress=False)
    assert final.is_file()
    meta = json.loads((tmp_path / "place_rect.train.json").read_text())
    assert meta["steps"] == 300 and meta["block"] == "rect"
    env = json.loads((tmp_path / "place_rect.env.json").read_text())
    assert env["residual"] is True and env["action_space"] == "cartesian"
    rows = (tmp_path / "eval.csv").read_text().strip().splitlines()
    assert len(rows) == 1 + 3  # header + evaluations at 0, 150, 300 steps
    assert (tmp_path / "curve.png").stat().st_size > 1000
    # a restarted run with a larger budget resumes from the checkpoint
    train(_small(steps=450), tmp_path, progress=False)
    meta = json.loads((tmp_path / "place_rect.train.json").read_text())
    assert meta["steps"] == 450
    # TensorBoard logs next to the CSV: the held-out points of both runs, at their step counts
    pytest.importorskip("tensorboard")  # in the test extra; optional for users ('.[train]')
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    csv_rows = [dict(zip(rows[0].split(","), r.split(","), strict=True)) for r in
                (tmp_path / "eval.csv").read_text().strip().splitlines()[1:]]  # fmt: skip
    points = {}
    for run in sorted((tmp_path / "tb").iterdir()):
        acc = EventAccumulator(str(run))
        acc.Reload()
        if "eval/pos_err_mm_mean" in acc.Tags()["scalars"]:
            points.update({e.step: e.value for e in acc.Scalars("eval/pos_err_mm_mean")})
    want = {int(r["steps"]): float(r["pos_err_mm_mean"]) for r in csv_rows if int(r["steps"]) > 0}
    assert want and set(want) <= set(points)
    for step, v in want.items():
        assert points[step] == pytest.approx(v, rel=1e-5)


def test_zero_initialised_residual_starts_at_the_script(tmp_path):
    import gymnasium as gym

    import skills
    from skills.placing.train import _make_model

    cfg = _small()
    env = gym.make(skills.PLACE_ENV_ID, block="rect", **cfg.env_kwargs)
    model = _make_model(cfg, env)
    obs, _ = env.reset(seed=1_000_000)
    a, _ = model.predict(obs, deterministic=True)
    assert np.allclose(a[:6], 0.0)  # residual zero; closure is the last dim's tanh-mapped zero
    env.close()


def test_actor_is_frozen_during_warmup_and_learns_after(tmp_path):
    import torch
    from stable_baselines3 import TD3

    frozen = train(_small(steps=250, actor_warmup=10_000, eval_every=10_000, checkpoint_every=10_000),
                   tmp_path / "frozen", progress=False)  # fmt: skip
    learnt = train(_small(steps=250, actor_warmup=0, eval_every=10_000, checkpoint_every=10_000),
                   tmp_path / "learnt", progress=False)  # fmt: skip

    def last_layer(path):
        mu = TD3.load(path, device="cpu").actor.mu
        return [m for m in mu if isinstance(m, torch.nn.Linear)][-1].weight.detach().abs().max().item()

    assert last_layer(frozen) == 0.0  # still the zero-initialised residual
    assert last_layer(learnt) > 0.0


def test_save_load_gives_same_actions(tmp_path):
    from stable_baselines3 import TD3

    final = train(_small(steps=200, eval_every=10_000, checkpoint_every=10_000), tmp_path, progress=False)
    m1 = TD3.load(final, device="cpu")
    m2 = TD3.load(final, device="cpu")
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(16, m1.observation_space.shape[0])).astype(np.float32)
    a1, _ = m1.predict(obs, deterministic=True)
    a2, _ = m2.predict(obs, deterministic=True)
    assert np.array_equal(a1, a2)
    # and it is not a constant function
    assert np.ptp(a1, axis=0).max() > 0


def test_cli_rejects_bad_steps(capsys, tmp_path):
    assert main(["--steps", "0", "--out", str(tmp_path)]) == 2
    assert "error:" in capsys.readouterr().err


def test_residual_penalty_charges_the_residual_in_training_only():
    import gymnasium as gym

    import skills
    from skills.placing import MAX_STEPS
    from skills.placing.train import residual_penalty_wrapper

    kw = {"block": "rect", "action_space": "cartesian", "residual": True, "residual_scale": 0.1}
    plain = gym.make(skills.PLACE_ENV_ID, **kw)
    shaped = residual_penalty_wrapper(gym.make(skills.PLACE_ENV_ID, **kw), 0.005)
    a = np.array([0.5, -0.5, 0.0, 0.0, 0.0, 1.0, 0.9], dtype=np.float32)
    plain.reset(seed=1_000_000)
    shaped.reset(seed=1_000_000)
    _, r0, *_ = plain.step(a)
    _, r1, *_ = shaped.step(a)
    # the gripper entry (not part of the residual) is not charged
    assert r1 == pytest.approx(r0 - 0.005 * (0.25 + 0.25 + 1.0) / 6 / MAX_STEPS, rel=1e-9, abs=1e-12)
    plain.close()
    shaped.close()
