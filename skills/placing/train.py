"""Train a TD3 placing policy: ``python -m skills.train_place``.

Uses stable-baselines3's TD3 as it is.  Every ``--eval-every`` environment
steps the policy is evaluated on held-out seeds (never used in training, see
``skills.placing``), like the paper's figure 5; the curve goes to
``DIR/eval.csv`` and ``DIR/curve.png``, and, when the ``tensorboard`` package
is installed (``pip install '.[train]'``), with stable-baselines3's own
training scalars to TensorBoard logs in ``DIR/tb`` (``tensorboard --logdir
DIR/tb``; the held-out numbers under ``eval/``).  Checkpoints (model + replay buffer +
step count) are written to ``DIR/checkpoint*``; a restarted run with the same
``--out`` resumes from the last one.

Defaults are chosen for sample efficiency on two CPU cores (see docs/results.md,
"Placing with TD3"): the residual mode over the scripted controller with the
residual gated out within 2-6 cm of the target, Cartesian
end-effector-velocity actions, 2x128 networks, the paper's learning-rate
step-down, wide exploration noise (0.5) and a small training-only cost on
the residual (0.005).  ``--paper`` switches to the paper's formulation
(joint-velocity actions, no residual, 256x256 networks) for comparison.

``--over guarded`` (issue 13) trains a residual over the force-guarded
controller instead, for an uncertain cell (use it with ``--uncertainty
cell``): no gate (a small constant scale, 0.05), the policy's 7th action
entry has a say on letting go (env option ``residual_release``), and it
observes the wrist wrench and its previous action.  ``--n-envs K`` steps K
environments in parallel processes (stable-baselines3's ``SubprocVecEnv``).
"""

from __future__ import annotations

import argparse
import csv
import importlib.util
import json
import math
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np

import skills
from skills.placing import MAX_STEPS
from skills.placing.config import ESTIMATORS
from skills.placing.evaluate import Policy, evaluate
from skills.placing.goal import GoalPlaceEnv, GoalPolicy, join_observation
from skills.placing.scripted import ScriptedPlacer
from skills.placing.targets import TARGET_FAMILIES
from tamp.errors import TampError

if TYPE_CHECKING:  # the training extra's packages, imported where they are used
    from collections.abc import Callable

    import gymnasium as gym
    from stable_baselines3 import TD3
    from stable_baselines3.common.base_class import BaseAlgorithm
    from stable_baselines3.common.callbacks import BaseCallback


@dataclass(frozen=True)
class TrainConfig:
    """Hyperparameters with their defaults (documented in docs/training.md)."""

    block: str = "rect"
    steps: int = 300_000
    seed: int = 0
    learning_rate: float = 10**-4.5
    lr_schedule: str = "paper"  # "paper" (step-down by 1/sqrt(10)) or "constant"
    batch_size: int = 256
    buffer_size: int = 300_000
    learning_starts: int = 2_000
    gamma: float = 0.98
    tau: float = 0.005
    train_freq: int = 2
    gradient_steps: int = 1
    policy_delay: int = 2
    action_noise: float = 0.5  # wide exploration: the critics see what large residuals cost
    release_noise: float | None = None  # noise std of the 7th (release) entry; None: action_noise
    anchor: float | None = None  # TD3+BC-style alpha: the actor is pulled toward "add nothing"; None: off
    anchor_to: str = "zero"  # what the anchor pulls toward: "zero" (add nothing) or "clone" (the behaviour clone)
    n_envs: int = 1
    gripper: str | None = None  # "latch" | "paper": train on skills.placing.goal.GoalPlaceEnv (dict observations)
    her: bool = False  # hindsight relabelling (SB3's HerReplayBuffer; needs ``gripper``)
    her_goals: int = 4  # relabelled goals per real one
    her_strategy: str = "future"  # "future" | "final" | "episode"
    normalize_obs: bool = False  # SB3's VecNormalize on the observations (running mean and std; not the reward)
    demos: int = 0  # scripted episodes put in the replay buffer before learning (needs ``gripper``)
    bc_steps: int = 0  # gradient steps of behaviour cloning of the actor on those episodes, first
    net_arch: tuple[int, ...] = (128, 128)
    zero_init_actor: bool = True  # residual mode: start exactly at the scripted controller
    actor_warmup: int = 20_000  # steps during which only the critics learn (actor frozen)
    residual_penalty: float = 0.005  # training-only cost per step: this * mean(residual^2) / T
    eval_every: int = 25_000
    eval_episodes: int = 50
    checkpoint_every: int = 25_000
    env_kwargs: dict = field(
        default_factory=lambda: {
            "action_space": "cartesian",
            "residual": True,
            "residual_scale": 0.1,
            "residual_gate": [0.02, 0.06],
        }
    )


PAPER_ENV = {"action_space": "joint", "residual": False}

LATCH_NOISE = 0.3
"""Exploration noise std of the latch's release entry (``--gripper latch``): below -0.5 it lets go, so
an actor near 0 lets go at about 5 % of steps, at random times over the episode."""

OVER_GUARDED_ENV = {
    "action_space": "cartesian",
    "residual": True,
    "residual_base": "guarded",
    "residual_release": True,
    "residual_scale": 0.05,
    "wrench_obs": True,
    "prev_action_obs": True,
}
"""``--over guarded``: the residual over the force-guarded controller (no gate; a say on letting go)."""


def paper_lr_schedule(lr0: float) -> Callable[[float], float]:
    """The paper's schedule: lr0, divided by sqrt(10) after 40, 60, 80, 90, 95 %."""

    def schedule(progress_remaining: float) -> float:
        done = 1.0 - progress_remaining
        k = sum(done >= f for f in (0.4, 0.6, 0.8, 0.9, 0.95))
        return lr0 / math.sqrt(10) ** k

    return schedule


def anchored_td3() -> type[TD3]:
    """TD3 whose actor loss also pulls the action toward the residual's "add nothing" (issue 13).

    The residual's neutral action is 0 in the actor's normalised space (motion 0, the release
    entry's 0.5).  As in TD3+BC (Fujimoto & Gu 2021), the actor minimises
    ``-Q(s, pi(s)) + mean|Q| / anchor * mean((pi(s) - 0)^2)``, so the pull is scale-free: with
    ``anchor`` alpha small the policy leaves "add nothing" only where the critic sees a clear gain.
    Everything else is stable-baselines3's TD3 as it is; only the critic's ``q1_forward``, which
    TD3 uses for the actor loss alone, gets the penalty added.

    With ``reference`` set (a frozen actor: the behaviour clone of ``--anchor-to clone``) the pull
    is toward that actor's action at the same observation instead of toward 0, as TD3+BC pulls
    toward the dataset's action, so that the clone survives the first actor updates.
    """
    import torch
    from stable_baselines3 import TD3

    class AnchoredTD3(TD3):
        def __init__(self, *args: Any, anchor: float = 1.0, **kwargs: Any) -> None:
            self.anchor = float(anchor)
            self.reference: torch.nn.Module | None = None  # frozen actor to pull toward; None: toward 0
            super().__init__(*args, **kwargs)

        def _excluded_save_params(self) -> list[str]:
            return [*super()._excluded_save_params(), "reference"]  # saved apart: ANCHOR_FILE

        def _setup_model(self) -> None:
            super()._setup_model()
            critic = self.critic
            q1 = type(critic).q1_forward.__get__(critic)

            def q1_anchored(obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
                q: torch.Tensor = q1(obs, actions)
                pull = q.abs().mean().detach() / self.anchor  # read at each call: set after a load
                if self.reference is not None:  # set in __init__ (load() calls it too), then by set_reference
                    with torch.no_grad():
                        target = self.reference(obs)
                    actions = actions - target  # the actor's gradient flows; the reference's does not
                return q - pull * (actions**2).mean(dim=1, keepdim=True)

            # An instance attribute, not saved (SB3 saves the networks' weights): load() calls
            # _setup_model again, which puts it back.
            critic.q1_forward = q1_anchored  # type: ignore[method-assign]

    return AnchoredTD3


ANCHOR_FILE = "anchor_actor.pt"
"""``--anchor-to clone``: the frozen behaviour clone's weights, in the run folder (a resume loads them)."""


def set_reference(model: TD3, state: dict[str, Any] | None = None) -> None:
    """Freeze a copy of the model's actor (or of ``state``, its saved weights) as the anchor's reference."""
    import copy

    ref = copy.deepcopy(model.actor)
    if state is not None:
        ref.load_state_dict(state)
    ref.requires_grad_(False)
    ref.eval()
    model.reference = ref  # type: ignore[attr-defined]  # an AnchoredTD3


def _make_model(cfg: TrainConfig, env: gym.Env) -> TD3:
    import torch
    from stable_baselines3 import TD3
    from stable_baselines3.common.noise import NormalActionNoise

    torch.set_num_threads(1)
    n = cast("tuple[int, ...]", env.action_space.shape)[0]  # a Box: the shape is set
    sigma = cfg.action_noise * np.ones(n)
    if cfg.release_noise is not None:
        sigma[-1] = cfg.release_noise
    lr = paper_lr_schedule(cfg.learning_rate) if cfg.lr_schedule == "paper" else cfg.learning_rate
    algo: Any = TD3 if cfg.anchor is None else anchored_td3()
    extra: dict[str, Any] = {} if cfg.anchor is None else {"anchor": cfg.anchor}
    if cfg.her:
        from stable_baselines3 import HerReplayBuffer

        extra["replay_buffer_class"] = HerReplayBuffer
        extra["replay_buffer_kwargs"] = {
            "n_sampled_goal": cfg.her_goals,
            "goal_selection_strategy": cfg.her_strategy,
            "copy_info_dict": True,  # the relabelled reward needs the step's cost terms (GoalPlaceEnv.compute_reward)
        }
    model = algo(
        "MultiInputPolicy" if cfg.gripper else "MlpPolicy",
        env,
        learning_rate=lr,
        buffer_size=cfg.buffer_size,
        learning_starts=cfg.learning_starts,
        batch_size=cfg.batch_size,
        tau=cfg.tau,
        gamma=cfg.gamma,
        train_freq=cfg.train_freq,
        gradient_steps=cfg.gradient_steps,
        policy_delay=cfg.policy_delay,
        action_noise=NormalActionNoise(np.zeros(n), sigma),
        policy_kwargs={"net_arch": list(cfg.net_arch)},
        seed=cfg.seed,
        device="cpu",
        verbose=0,
        **extra,
    )
    if cfg.zero_init_actor and cfg.env_kwargs.get("residual"):
        # The actor's last layer starts at zero, so the residual is zero and
        # the first policy is the scripted controller itself; learning starts
        # from its accuracy instead of from a random perturbation of it.
        zero_actor_output(model)
    return cast("TD3", model)


def zero_actor_output(model: TD3) -> None:
    """Zero the last layer of the actor and its target: the policy outputs the residual's "add nothing"."""
    import torch

    with torch.no_grad():
        for net in (model.actor.mu, model.actor_target.mu):
            last = [m for m in net if isinstance(m, torch.nn.Linear)][-1]
            last.weight.zero_()
            last.bias.zero_()


def residual_penalty_wrapper(env: gym.Env, weight: float, *, release: bool = False) -> gym.Wrapper:
    """Training-only reward shaping: ``-weight * mean(a[:6]^2) / T`` per step.

    With ``release`` (the env's ``residual_release``) the 7th entry counts too, as its distance
    from "no say" (0.5), doubled to the motion entries' range: ``(2 a[6] - 1)^2``.

    In the residual mode the paper's cost is nearly flat in the residual (the
    script corrects what it adds), so the critics' action gradients are
    mostly noise and the actor drifts to saturated residuals that cost a
    little.  A small quadratic cost on the residual makes "add nothing" the
    default that only a real gain in the paper's cost overrides.  Evaluation
    (held-out episodes, the tables of docs/results.md) uses the paper's cost alone.
    """
    import gymnasium as gym

    class ResidualPenalty(gym.Wrapper):
        def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
            obs, reward, terminated, truncated, info = self.env.step(action)
            a = np.asarray(action, dtype=float).ravel()
            a = np.append(a[:6], 2.0 * a[6] - 1.0) if release else a[:6]
            return obs, cast(float, reward) - weight * float(np.mean(a * a)) / MAX_STEPS, terminated, truncated, info

    return ResidualPenalty(env)


DEMO_OPTIONS: dict[str, Any] = {"approach_height": 0.0}
"""The scripted controller's options for demonstrations: no hover above the target until aligned (its one
discontinuity; measured on 20 training episodes it still places at 0.31 mm, 100 %, against 0.19 mm with it),
so that what the actor is fitted to is one smooth feedback law and a release decision."""


def add_demonstrations(model: TD3, cfg: TrainConfig) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Put ``cfg.demos`` episodes of the scripted controller (:data:`DEMO_OPTIONS`; training seeds 0, 1, ...)
    in the replay buffer.

    The paper's formulation on :class:`skills.placing.goal.GoalPlaceEnv`: the
    controller's joint velocities as they are, its gripper command as the
    latch's (-1 once it lets go, +1 before).  Returns their observations
    (dict of arrays) and actions, one row per environment step (those steps
    are counted apart from the training steps).
    """
    import gymnasium as gym

    env = GoalPlaceEnv(gym.make(skills.PLACE_ENV_ID, block=cfg.block, **cfg.env_kwargs), gripper=cfg.gripper or "latch")
    script = ScriptedPlacer.for_env(env, **DEMO_OPTIONS)
    buf = model.replay_buffer
    assert buf is not None  # made with the model
    seen: dict[str, list[np.ndarray]] = {}
    actions: list[np.ndarray] = []
    for seed in range(cfg.demos):
        obs, _ = env.reset(seed=seed)
        # A hooked target's options, as in evaluate (the env under the goal wrapper is a PlaceBlockEnv).
        task_script = script.for_task(getattr(env.unwrapped, "task_options", {}))
        done = False
        while not done:
            a = task_script(join_observation(obs))
            act = np.r_[a[:6], 1.0 if a[6] >= 1.0 else -1.0].astype(np.float32)
            nxt, reward, terminated, truncated, info = env.step(act)
            done = terminated or truncated
            buf.add(
                {k: v[None] for k, v in obs.items()},  # type: ignore[arg-type]  # a DictReplayBuffer's
                {k: v[None] for k, v in nxt.items()},  # type: ignore[arg-type]
                act[None],
                np.array([reward], dtype=np.float32),
                np.array([terminated]),
                [info],
            )
            for k, v in obs.items():
                seen.setdefault(k, []).append(v)
            actions.append(act)
            obs = nxt
    env.close()
    return {k: np.stack(v) for k, v in seen.items()}, np.stack(actions)


def clone_behaviour(
    model: TD3, obs: dict[str, np.ndarray], actions: np.ndarray, steps: int, batch_size: int, *, seed: int = 0
) -> float:
    """Fit the actor (and its target) to ``actions`` at ``obs`` by least squares; the last batch's loss.

    Behaviour cloning of the demonstrations, on their own goals (not the
    replay buffer's relabelled ones), before TD3 takes over; the critics then
    learn the clone's value while ``actor_warmup`` keeps the actor frozen.
    """
    import torch

    rng = np.random.default_rng(seed)
    opt = torch.optim.Adam(model.actor.parameters(), lr=1e-3)
    target = torch.as_tensor(actions)
    obs_t = {k: torch.as_tensor(v) for k, v in obs.items()}
    loss = torch.zeros(())
    for _ in range(steps):
        idx = torch.as_tensor(rng.integers(len(actions), size=batch_size))
        loss = torch.nn.functional.mse_loss(model.actor({k: v[idx] for k, v in obs_t.items()}), target[idx])
        opt.zero_grad()
        loss.backward()
        opt.step()
    model.actor_target.load_state_dict(model.actor.state_dict())
    return float(loss.detach())


def _write_env_json(path: Path, cfg: TrainConfig) -> None:
    path.write_text(json.dumps({"block": cfg.block, **cfg.env_kwargs}, indent=2))


PAPER_ERROR_MM = 8.0
"""The paper's final position error (mm) after 4-12 M steps: drawn in the curves of its formulation."""


def plot_curve(csv_path: Path, png_path: Path, *, title: str = "", reference_mm: float | None = None) -> None:
    """Paper figure 5 style: cost and final position error vs. steps (mean, 5-95 %).

    ``reference_mm``: a dashed line at that error (the paper's 8 mm for runs of its formulation)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = list(csv.DictReader(csv_path.open()))
    if not rows:
        return
    x = np.array([float(r["steps"]) for r in rows])
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for ax, key, label in ((axes[0], "cost", "cost"), (axes[1], "pos_err_mm", "final position error [mm]")):
        mean = np.array([float(r[f"{key}_mean"]) for r in rows])
        lo = np.array([float(r[f"{key}_p5"]) for r in rows])
        hi = np.array([float(r[f"{key}_p95"]) for r in rows])
        ax.plot(x, mean, color="C0")
        ax.fill_between(x, lo, hi, color="C0", alpha=0.25)
        ax.set_xlabel("number of steps")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[1].set_yscale("log")
    if reference_mm is not None:
        axes[1].axhline(reference_mm, color="C3", linestyle="--", label=f"paper: {reference_mm:g} mm")
        axes[1].legend(loc="upper right")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(png_path, dpi=110)
    plt.close(fig)


class _Periodic:
    """SB3 callback: periodic evaluation on held-out seeds and checkpoints."""

    def __new__(cls, *a: Any, **kw: Any) -> BaseCallback:  # type: ignore[misc]  # build the BaseCallback subclass lazily
        from stable_baselines3.common.callbacks import BaseCallback

        class Periodic(BaseCallback):
            def __init__(self, cfg: TrainConfig, out: Path, t0_wall: float, wall_before: float):
                super().__init__()
                self.cfg, self.out = cfg, out
                self.t0, self.wall_before = t0_wall, wall_before
                self.next_eval = self.next_ckpt = 0

            def _on_training_start(self) -> None:
                n = self.model.num_timesteps
                self._freeze_actor(n < self.cfg.actor_warmup)
                self.next_eval = (n // self.cfg.eval_every + 1) * self.cfg.eval_every
                self.next_ckpt = (n // self.cfg.checkpoint_every + 1) * self.cfg.checkpoint_every
                if n == 0:
                    self._evaluate(0)

            def _freeze_actor(self, frozen: bool) -> None:
                # A frozen actor (no gradients) lets the critics learn the value of
                # the starting policy first; updating the actor against an untrained
                # critic degraded the residual policy (see README).  Target networks
                # keep their Polyak updates.
                self.frozen = frozen
                for prm in cast("TD3", self.model).actor.parameters():
                    prm.requires_grad_(not frozen)

            def _on_step(self) -> bool:
                n = self.model.num_timesteps
                if self.frozen and n >= self.cfg.actor_warmup:
                    self._freeze_actor(False)
                if n >= self.next_eval:
                    self.next_eval += self.cfg.eval_every
                    self._evaluate(n)
                if n >= self.next_ckpt:
                    self.next_ckpt += self.cfg.checkpoint_every
                    save_checkpoint(cast("TD3", self.model), self.out, self.wall())
                return True

            def _evaluate(self, n: int) -> None:
                row = evaluate_into_csv(self.model, self.cfg, self.out, n, self.wall())
                for k, v in row.items():
                    if k != "steps":
                        self.logger.record(f"eval/{k}", v)
                self.logger.dump(n)  # the held-out point now, with the training scalars so far
                # Keep the best policy on the held-out seeds: success first, then
                # the paper's cost (what TD3 minimises; it includes the pose error).
                score = (-row["success_rate"], row["cost_mean"])
                best = self.out / "best.json"
                if not best.exists() or score < tuple(json.loads(best.read_text())["score"]):
                    self.model.save(self.out / "best.zip")
                    best.write_text(json.dumps({"score": list(score), "steps": n, "row": row}))

            def wall(self) -> float:
                return self.wall_before + time.time() - self.t0

        return Periodic(*a, **kw)


def held_out_episodes(model: BaseAlgorithm, cfg: TrainConfig, episodes: int) -> tuple[np.ndarray, np.ndarray, float]:
    """Costs, final position errors (mm) and success rate on the first held-out seeds."""
    # evaluate() calls predict(obs, deterministic=True): SB3's signature has more
    # (optional) parameters than the Policy protocol spells out.
    norm = model.get_vec_normalize_env()
    normalize = norm.normalize_obs if norm is not None else None
    policy: Any = GoalPolicy(model, gripper=cfg.gripper, normalize=normalize) if cfg.gripper else model
    res = evaluate(
        cast("Policy", policy),
        block=cfg.block,
        episodes=episodes,
        env_kwargs=cfg.env_kwargs,
        progress=False,
        per_episode=True,
    )
    rows = res["per_episode"]
    return (
        np.array([-r["return"] for r in rows]),
        np.array([r["pos_err"] * 1000.0 for r in rows]),
        float(res["success_rate"]),
    )


def evaluate_into_csv(model: BaseAlgorithm, cfg: TrainConfig, out: Path, steps: int, wall_s: float) -> dict:
    costs, errs, success = held_out_episodes(model, cfg, cfg.eval_episodes)
    row = {
        "steps": steps,
        "wall_s": round(wall_s, 1),
        "cost_mean": float(costs.mean()),
        "cost_p5": float(np.percentile(costs, 5)),
        "cost_p95": float(np.percentile(costs, 95)),
        "pos_err_mm_mean": float(errs.mean()),
        "pos_err_mm_p5": float(np.percentile(errs, 5)),
        "pos_err_mm_p95": float(np.percentile(errs, 95)),
        "success_rate": success,
    }
    path = out / "eval.csv"
    new = not path.exists()
    with path.open("a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(row))
        if new:
            w.writeheader()
        w.writerow(row)
    paper = cfg.env_kwargs.get("action_space") == "joint" and not cfg.env_kwargs.get("residual")
    plot_curve(
        path, out / "curve.png", title=f"TD3 placing, {cfg.block}", reference_mm=PAPER_ERROR_MM if paper else None
    )
    print(
        f"[eval] steps={steps} pos_err={row['pos_err_mm_mean']:.2f} mm success={row['success_rate']:.2f}",
        file=sys.stderr,
    )
    return row


NORMALIZE_FILE = "vecnormalize.pkl"
"""The observation statistics of a run with ``normalize_obs`` (SB3's VecNormalize), next to its checkpoint."""


def save_checkpoint(model: TD3, out: Path, wall_s: float) -> None:
    tmp = out / "checkpoint.tmp.zip"
    model.save(tmp)
    tmp.replace(out / "checkpoint.zip")
    model.save_replay_buffer(out / "replay_buffer.pkl")
    norm = model.get_vec_normalize_env()
    if norm is not None:
        norm.save(str(out / NORMALIZE_FILE))
    (out / "checkpoint.json").write_text(json.dumps({"steps": int(model.num_timesteps), "wall_s": wall_s}))


def make_training_env(cfg: TrainConfig, rank: int, out: Path) -> gym.Env:
    """The training env number ``rank``: the placing env, the residual penalty, a Monitor log."""
    import gymnasium as gym
    import torch
    from stable_baselines3.common.monitor import Monitor

    torch.set_num_threads(1)  # one core per environment process
    env = gym.make(skills.PLACE_ENV_ID, block=cfg.block, **cfg.env_kwargs)
    if cfg.gripper:
        env = GoalPlaceEnv(env, gripper=cfg.gripper)
    if cfg.residual_penalty > 0 and cfg.env_kwargs.get("residual"):
        env = residual_penalty_wrapper(env, cfg.residual_penalty, release=bool(cfg.env_kwargs.get("residual_release")))
    return Monitor(env, str(out / (f"monitor_{rank}" if cfg.n_envs > 1 else "monitor")))


def _training_envs(cfg: TrainConfig, out: Path) -> Any:
    """``n_envs`` training envs as one SB3 VecEnv (in subprocesses when more than one), seeded."""
    import functools

    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    fns: list[Callable[[], gym.Env]] = [functools.partial(make_training_env, cfg, k, out) for k in range(cfg.n_envs)]
    venv: Any = SubprocVecEnv(fns) if cfg.n_envs > 1 else DummyVecEnv(fns)
    venv.seed(cfg.seed)
    if cfg.normalize_obs:
        from stable_baselines3.common.vec_env import VecNormalize

        stats = out / NORMALIZE_FILE
        if stats.exists():  # a resumed run goes on with its statistics
            venv = VecNormalize.load(str(stats), venv)
        else:
            venv = VecNormalize(venv, norm_obs=True, norm_reward=False, gamma=cfg.gamma)
    return venv


def tensorboard_dir(out: Path) -> str | None:
    """``out/tb`` for TensorBoard logs when the ``tensorboard`` package is installed, else None (a note once)."""
    if importlib.util.find_spec("tensorboard") is None:
        print(f"note: no TensorBoard logs ({out / 'tb'}): pip install '.[train]' (or tensorboard)", file=sys.stderr)
        return None
    return str(out / "tb")


def train(cfg: TrainConfig, out: Path, *, progress: bool = True, reset_actor: bool = False) -> Path:
    """Train (or resume) and return the path of the final model zip.

    ``reset_actor``: resuming, zero the actor's output layer again (keep the critics and the replay
    buffer: a restart of the actor from "add nothing" after it went astray)."""
    from stable_baselines3 import TD3

    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(json.dumps(asdict(cfg), indent=2))
    env = _training_envs(cfg, out)
    ckpt = out / "checkpoint.zip"
    wall_before = 0.0
    if ckpt.exists():
        algo = TD3 if cfg.anchor is None else anchored_td3()
        model = algo.load(ckpt, env=env, device="cpu")
        if cfg.anchor is not None:
            model.anchor = cfg.anchor  # type: ignore[attr-defined]  # an AnchoredTD3
            if cfg.anchor_to == "clone":
                import torch

                set_reference(model, torch.load(out / ANCHOR_FILE, weights_only=True))
        if cfg.lr_schedule == "paper":
            model.learning_rate = paper_lr_schedule(cfg.learning_rate)
            model._setup_lr_schedule()
        if (out / "replay_buffer.pkl").exists():
            model.load_replay_buffer(out / "replay_buffer.pkl")
        wall_before = json.loads((out / "checkpoint.json").read_text())["wall_s"]
        print(f"resuming from {ckpt} at step {model.num_timesteps}", file=sys.stderr)
        if reset_actor:
            zero_actor_output(model)
            print("actor reset to 'add nothing'", file=sys.stderr)
    else:
        model = _make_model(cfg, env)
        if cfg.demos:
            demo_obs, demo_actions = add_demonstrations(model, cfg)
            (out / "demos.json").write_text(json.dumps({"episodes": cfg.demos, "steps": len(demo_actions)}))
            if cfg.bc_steps:
                loss = clone_behaviour(model, demo_obs, demo_actions, cfg.bc_steps, cfg.batch_size, seed=cfg.seed)
                print(f"behaviour cloning: {cfg.bc_steps} steps, final loss {loss:.5f}", file=sys.stderr)
                if cfg.anchor is not None and cfg.anchor_to == "clone":
                    import torch

                    set_reference(model)
                    torch.save(model.reference.state_dict(), out / ANCHOR_FILE)  # type: ignore[attr-defined]
    model.tensorboard_log = tensorboard_dir(out)
    remaining = max(0, cfg.steps - int(model.num_timesteps))
    t0 = time.time()
    cb = _Periodic(cfg, out, t0, wall_before)
    if remaining:
        model.learn(remaining, callback=cb, reset_num_timesteps=False, progress_bar=progress, tb_log_name="td3")
    wall = wall_before + time.time() - t0
    final = out / f"place_{cfg.block}.zip"
    model.save(final)
    norm = model.get_vec_normalize_env()
    if norm is not None:  # the statistics the policy's observations must go through, next to it
        norm.save(str(out / f"place_{cfg.block}.{NORMALIZE_FILE}"))
    _write_env_json(out / f"place_{cfg.block}.env.json", cfg)
    demos = json.loads((out / "demos.json").read_text()) if (out / "demos.json").exists() else None
    meta = {
        "demonstrations": demos,  # env steps of the scripted demonstrations, on top of "steps"
        "command": " ".join(["python -m skills.train_place", *sys.argv[1:]]),
        "block": cfg.block,
        "seed": cfg.seed,
        "steps": int(model.num_timesteps),
        "wall_s": round(wall, 1),
        "config": asdict(cfg),
    }
    (out / f"place_{cfg.block}.train.json").write_text(json.dumps(meta, indent=2))
    save_checkpoint(model, out, wall)
    env.close()
    return final


def _parser() -> argparse.ArgumentParser:
    d = TrainConfig()
    ap = argparse.ArgumentParser(prog="python -m skills.train_place", description=__doc__.split("\n\n")[0])
    ap.add_argument("--block", choices=["rect", "sl"], default=d.block, help="block type to place")
    ap.add_argument("--steps", type=int, default=d.steps, help="total environment steps")
    ap.add_argument("--seed", type=int, default=d.seed, help="training seed")
    ap.add_argument("--out", type=Path, required=True, help="output folder (resumes if it has a checkpoint)")
    ap.add_argument(
        "--paper", action="store_true", help="the paper's formulation: joint velocities, no residual, 256x256"
    )
    ap.add_argument("--action-space", choices=["joint", "cartesian"], help="override the action space")
    ap.add_argument("--no-residual", action="store_true", help="learn the action directly, not on top of the script")
    ap.add_argument("--learning-rate", type=float, default=d.learning_rate, help="initial learning rate")
    ap.add_argument(
        "--lr-schedule", choices=["paper", "constant"], default=d.lr_schedule, help="learning-rate schedule"
    )
    ap.add_argument("--net-arch", type=int, nargs="+", help="hidden layer sizes of actor and critics")
    ap.add_argument("--batch-size", type=int, default=d.batch_size, help="minibatch size")
    ap.add_argument("--gradient-steps", type=int, default=d.gradient_steps, help="gradient steps per train call")
    ap.add_argument("--train-freq", type=int, default=d.train_freq, help="environment steps between train calls")
    ap.add_argument("--learning-starts", type=int, default=d.learning_starts, help="random-policy steps first")
    ap.add_argument(
        "--action-noise",
        type=float,
        help=f"exploration noise std (action units; default {d.action_noise}, 0.1 with --paper)",
    )
    ap.add_argument("--policy-delay", type=int, default=d.policy_delay, help="critic updates per actor update")
    ap.add_argument("--gamma", type=float, default=d.gamma, help="discount factor")
    ap.add_argument("--eval-every", type=int, default=d.eval_every, help="steps between held-out evaluations")
    ap.add_argument("--eval-episodes", type=int, default=d.eval_episodes, help="held-out episodes per evaluation")
    ap.add_argument("--checkpoint-every", type=int, default=d.checkpoint_every, help="steps between checkpoints")
    ap.add_argument("--residual-scale", type=float, help="scale of the learned residual (default 0.1)")
    ap.add_argument(
        "--residual-gate",
        type=float,
        nargs=2,
        metavar=("INNER", "OUTER"),
        help="fade the residual out between OUTER and INNER m from the target (default 0.02 0.06)",
    )
    ap.add_argument("--no-residual-gate", action="store_true", help="the residual acts everywhere, up to the target")
    ap.add_argument(
        "--residual-penalty",
        type=float,
        default=d.residual_penalty,
        help="training-only cost on the residual: this * mean(a^2) per episode step / T (default 0.005)",
    )
    ap.add_argument("--actor-warmup", type=int, default=d.actor_warmup, help="steps with the actor frozen")
    ap.add_argument(
        "--over",
        choices=["scripted", "guarded"],
        default="scripted",
        help="the controller the residual adds to: 'scripted' (gated near the target; the default) or"
        " 'guarded' (force-guarded, no gate, a say on letting go, wrench and previous action observed)",
    )
    ap.add_argument(
        "--uncertainty",
        choices=["none", "cell", "cell_camera"],
        help="train in a cell with these errors, drawn per episode (default: none)",
    )
    ap.add_argument(
        "--residual-lift",
        type=float,
        help="with --over guarded: the policy's 7th entry decides, at felt contact, whether the block is backed"
        " off this far (m) before it is let go (env option residual_lift)",
    )
    ap.add_argument(
        "--estimator",
        choices=ESTIMATORS,
        help="what the policy and its base controller read: the raw readings (default) or the filtered"
        " positions of skills.placing.estimate (env option estimator)",
    )
    ap.add_argument(
        "--base-cost",
        type=float,
        help="weight of a final cost on how far the base block was moved, saturating at 2 mm (env option"
        " base_cost; not in the paper's cost; default 0)",
    )
    ap.add_argument(
        "--targets",
        choices=TARGET_FAMILIES,
        help="the target configurations trained on (env option targets): resting (default), hooked (sl: the"
        " column hook of every SL build) or all",
    )
    ap.add_argument("--release-noise", type=float, help="exploration noise std of the release entry")
    ap.add_argument(
        "--anchor",
        type=float,
        help="TD3+BC-style alpha pulling the actor toward 'add nothing' (default 1.0 with --over guarded; off"
        " otherwise; 0 turns it off)",
    )
    ap.add_argument(
        "--anchor-to",
        choices=["zero", "clone"],
        default=d.anchor_to,
        help="what --anchor pulls toward: 'zero' (add nothing) or 'clone' (the --bc-steps behaviour clone)",
    )
    ap.add_argument("--reset-actor", action="store_true", help="on resume, zero the actor's last layer again")
    ap.add_argument("--n-envs", type=int, default=d.n_envs, help="environments stepped in parallel processes")
    ap.add_argument(
        "--gripper",
        choices=["latch", "paper"],
        help="with --paper: train goal-conditioned (skills.placing.goal); 'latch': the 7th entry lets go once"
        " (default with --her), 'paper': the env's closure command",
    )
    ap.add_argument(
        "--demos", type=int, default=0, help="with --gripper/--her: scripted episodes in the replay buffer first"
    )
    ap.add_argument("--bc-steps", type=int, default=0, help="behaviour-cloning steps of the actor on the demos")
    ap.add_argument(
        "--normalize-obs", action="store_true", help="normalise observations by running mean and std (VecNormalize)"
    )
    ap.add_argument("--her", action="store_true", help="with --paper: hindsight relabelling of the final pose cost")
    ap.add_argument("--her-goals", type=int, default=d.her_goals, help="relabelled goals per real one (default 4)")
    ap.add_argument(
        "--her-strategy", choices=["future", "final", "episode"], default=d.her_strategy, help="HER goal selection"
    )
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    return ap


def config_from_args(a: argparse.Namespace) -> TrainConfig:
    env_kwargs = dict(TrainConfig().env_kwargs)
    net = (256, 256) if a.paper else TrainConfig().net_arch
    if a.paper:
        env_kwargs = dict(PAPER_ENV)
    elif a.over == "guarded":
        env_kwargs = dict(OVER_GUARDED_ENV)
    if a.uncertainty:
        env_kwargs["uncertainty"] = a.uncertainty
    if a.estimator:
        env_kwargs["estimator"] = a.estimator
    if a.residual_lift:
        env_kwargs["residual_lift"] = a.residual_lift
    if a.base_cost:
        env_kwargs["base_cost"] = a.base_cost
    if a.targets:
        env_kwargs["targets"] = a.targets
    if a.action_space:
        env_kwargs["action_space"] = a.action_space
    if a.no_residual:
        env_kwargs["residual"] = False
        env_kwargs.pop("residual_scale", None)
    if a.residual_scale is not None:
        env_kwargs["residual_scale"] = a.residual_scale
    if a.residual_gate is not None:
        env_kwargs["residual_gate"] = list(a.residual_gate)
    if a.no_residual_gate or not env_kwargs.get("residual"):
        env_kwargs.pop("residual_gate", None)
    if a.net_arch:
        net = tuple(a.net_arch)
    noise = a.action_noise if a.action_noise is not None else (0.1 if a.paper else TrainConfig().action_noise)
    residual = bool(env_kwargs.get("residual"))
    gripper = a.gripper or ("latch" if a.her else None)  # HER trains on the goal-conditioned env
    return TrainConfig(
        block=a.block, steps=a.steps, seed=a.seed, learning_rate=a.learning_rate, lr_schedule=a.lr_schedule,
        batch_size=a.batch_size, learning_starts=a.learning_starts, gamma=a.gamma, train_freq=a.train_freq,
        gradient_steps=a.gradient_steps, action_noise=noise, policy_delay=a.policy_delay, net_arch=net,
        eval_every=a.eval_every, eval_episodes=a.eval_episodes, checkpoint_every=a.checkpoint_every,
        env_kwargs=env_kwargs, actor_warmup=0 if a.paper and not a.demos else a.actor_warmup,
        residual_penalty=a.residual_penalty if residual else 0.0, n_envs=a.n_envs,
        release_noise=a.release_noise if a.release_noise is not None
        else (0.15 if a.over == "guarded" else (LATCH_NOISE if gripper == "latch" else None)),
        anchor=(a.anchor or None) if a.anchor is not None else (1.0 if a.over == "guarded" else None),
        gripper=gripper, her=a.her, her_goals=a.her_goals,
        her_strategy=a.her_strategy, demos=a.demos, bc_steps=a.bc_steps, normalize_obs=a.normalize_obs,
        anchor_to=a.anchor_to,
    )  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    a = _parser().parse_args(argv)
    if a.steps <= 0:
        print("error: --steps must be positive", file=sys.stderr)
        return 2
    if a.n_envs < 1:
        print("error: --n-envs must be at least 1", file=sys.stderr)
        return 2
    if a.demos and not (a.her or a.gripper):
        print("error: --demos go with the goal-conditioned paper formulation: add --paper --her", file=sys.stderr)
        return 2
    if a.bc_steps and not a.demos:
        print("error: --bc-steps clones the scripted demonstrations: add --demos N", file=sys.stderr)
        return 2
    if a.anchor_to == "clone" and not (a.anchor and a.bc_steps):
        print(
            "error: --anchor-to clone pulls toward the behaviour clone: add --anchor ALPHA --demos N --bc-steps K",
            file=sys.stderr,
        )
        return 2
    if (a.her or a.gripper) and not a.paper:
        print("error: --her and --gripper train the paper's formulation: add --paper", file=sys.stderr)
        return 2
    if a.paper and a.over != "scripted":
        print("error: --paper learns the action directly: it takes no --over", file=sys.stderr)
        return 2
    try:
        path = train(config_from_args(a), a.out, progress=not a.no_progress, reset_actor=a.reset_actor)
    except TampError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"saved {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
