"""The placing task as a goal-conditioned environment, for hindsight relabelling (issue 13, item 4).

:class:`GoalPlaceEnv` wraps :class:`skills.placing.env.PlaceBlockEnv` (the
paper's formulation: joint-velocity actions, no script) into gymnasium's
goal-conditioned form, so that stable-baselines3's ``HerReplayBuffer`` can
relabel what an episode did as what it was asked to do:

- ``observation``: the env's flat observation without the held block's
  target (75 of the 84 entries: everything else, the base block's pose and
  its own target included);
- ``achieved_goal``: the held block's observed pose, centre and the first two
  columns of its rotation (9 entries, :func:`skills.placing.spaces.rot6`);
- ``desired_goal``: its target pose in the same form.

The reward is the paper's, unchanged (:meth:`GoalPlaceEnv.compute_reward`):
``-phi_i / T`` every step, which does not depend on the goal, and
``-alpha_pose * phi_pose`` at the last step, from the bounding-box error of the
held block against the goal and of the base block against where it started.
With the true goal it equals the env's own reward (to float32 rounding of the
observation it is computed from).

Action parametrisation (``gripper="latch"``, the default; ``"paper"`` keeps
the env's): the first 6 entries are the env's joint velocities; the 7th, in
[-1, 1], lets go once it falls below :data:`LATCH_BELOW` and the fingers then
open fully and stay open for the episode (:class:`GripperLatch`).  Above it the
gripper stays closed.  With the env's own closure command (0 open, 1 closed) a
freshly initialised actor outputs 0.5, which opens the fingers at the first
step and drops the block from 0.3 m: measured, every episode of an untrained
paper-formulation policy released within 2 steps.  The latch makes holding the
default and letting go one decision, which exploration noise on that entry
tries at random times.

:class:`GoalPolicy` runs a model trained on this wrapper on the flat
observations of the plain env (what :func:`skills.placing.evaluate.evaluate`
and :class:`skills.place.PlaceSkill` give a policy), with the same latch.
Frames: world = robot base frame; metres, radians.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, cast

import gymnasium
import numpy as np
from gymnasium import spaces

from skills.placing.cost import CostParams
from skills.placing.policy_file import ActorSpec, PolicyFileError, Sb3Actor, read_sb3_zip, save_policy, sha256_file
from skills.placing.spaces import ACTION_HIGH, ACTION_LOW, OBS_LAYOUT
from skills.placing.targets import block_type
from skills.placing.task import MAX_STEPS

GOAL_SIZE = 9
"""Entries of a goal: position (3) and the first two rotation columns (6)."""

LATCH_BELOW = -0.5
"""The latch's 7th action entry lets go once it is below this."""

INFO_KEYS = (
    "episode_seed",
    "step",
    "pos_err",
    "rot_err",
    "base_disp",
    "released",
    "is_success",
    "cost_intermediate",
    "cost_final",
    "too_far",
    "time_limit",
)
"""The env's ``info`` entries a :class:`GoalPlaceEnv` step passes on."""

_TARGET = np.r_[OBS_LAYOUT["held_target_pos"], OBS_LAYOUT["held_target_rot"]]
_HELD = np.r_[OBS_LAYOUT["held_pos"], OBS_LAYOUT["held_rot"]]
_BASE = np.r_[OBS_LAYOUT["base_pos"], OBS_LAYOUT["base_rot"]]
_BASE_TARGET = np.r_[OBS_LAYOUT["base_target_pos"], OBS_LAYOUT["base_target_rot"]]
_KEEP = np.setdiff1d(np.arange(OBS_LAYOUT.size), _TARGET)


def split_observation(obs: np.ndarray) -> dict[str, np.ndarray]:
    """The goal-conditioned dict of one flat observation (84,) or a batch (N, 84)."""
    o = np.asarray(obs, dtype=np.float32)
    return {
        "observation": o[..., _KEEP],
        "achieved_goal": o[..., _HELD],
        "desired_goal": o[..., _TARGET],
    }


def join_observation(obs: dict[str, np.ndarray]) -> np.ndarray:
    """The flat observation (84,) of one goal-conditioned dict: :func:`split_observation` undone."""
    o = np.empty(OBS_LAYOUT.size, dtype=np.float32)
    o[_KEEP] = obs["observation"]
    o[_TARGET] = obs["desired_goal"]
    return o


def _rotations(g: np.ndarray) -> np.ndarray:
    """Rotation matrices (N, 3, 3) from goals (N, 9): Gram-Schmidt on the two stored columns."""
    a, b = g[:, 3:6], g[:, 6:9]
    x = a / np.maximum(np.linalg.norm(a, axis=1, keepdims=True), 1e-12)
    b = b - np.sum(x * b, axis=1, keepdims=True) * x
    y = b / np.maximum(np.linalg.norm(b, axis=1, keepdims=True), 1e-12)
    return np.stack([x, y, np.cross(x, y)], axis=2)


def bbox_sq_errors(achieved: np.ndarray, desired: np.ndarray, moment: np.ndarray) -> np.ndarray:
    """d^2 (N,) of the paper's pose term: mean squared distance of the bounding box's 8 corners.

    ``achieved``, ``desired``: goals (N, 9); ``moment``: the mean of the
    squared corner coordinates per axis (the half extents squared, block
    frame).  In closed form, the box being centred on the block frame:
    ``|dp|^2 + sum_j e_j^2 |dR[:, j]|^2``.
    """
    dp = achieved[:, :3] - desired[:, :3]
    dR = _rotations(achieved) - _rotations(desired)
    return cast("np.ndarray", np.sum(dp * dp, axis=1) + np.sum(dR * dR, axis=1) @ moment)


def _delta_log(d2: np.ndarray, cp: CostParams) -> np.ndarray:
    return cast("np.ndarray", d2 + cp.log_weight * (np.log(d2 + cp.log_eps) - np.log(cp.log_eps)))


class GripperLatch:
    """The 7th action entry as a one-time release (see the module docstring); keeps one episode's state."""

    def __init__(self) -> None:
        self.released = False

    def reset(self) -> None:
        self.released = False

    def __call__(self, action: np.ndarray) -> np.ndarray:
        """The env's action (its 7th entry a closure, 1 closed, 0 open) for a wrapper action in [-1, 1]^7."""
        a = np.clip(np.asarray(action, dtype=np.float32).ravel(), -1.0, 1.0)
        if a[6] < LATCH_BELOW:
            self.released = True
        out: np.ndarray = a.copy()
        out[6] = 0.0 if self.released else 1.0
        return out


def to_env_action(action: np.ndarray, gripper: str, latch: GripperLatch) -> np.ndarray:
    """The placing env's action for a goal-conditioned one in [-1, 1]^7 (``gripper`` "latch" or "paper")."""
    if gripper == "latch":
        return latch(action)
    a: np.ndarray = np.clip(np.asarray(action, dtype=np.float32).ravel(), -1.0, 1.0)
    a[6] = 0.5 * (a[6] + 1.0)  # the env's closure command, 0 open .. 1 closed
    return a


class GoalPlaceEnv(gymnasium.Wrapper):
    """The placing env in goal-conditioned form (see the module docstring).

    ``env``: a :class:`skills.placing.env.PlaceBlockEnv` (or a wrapper of one)
    with the default observation layout (84 entries: no wrench, no previous
    action) and no residual.  ``gripper``: ``"latch"`` (default) or
    ``"paper"`` (the env's closure command, rescaled from [-1, 1] to [0, 1]).
    A step's ``info`` has the env's :data:`INFO_KEYS` and ``terminal`` (this
    step ended the episode) and ``d2_base`` (m^2, the base block's pose term):
    what :meth:`compute_reward` needs.
    """

    def __init__(self, env: gymnasium.Env, *, gripper: str = "latch") -> None:
        super().__init__(env)
        base = env.unwrapped
        cfg = base.config  # type: ignore[attr-defined]  # a PlaceBlockEnv
        if cfg.residual or cfg.wrench_obs or cfg.prev_action_obs:
            raise ValueError("GoalPlaceEnv needs the paper's formulation: no residual, the 84-entry observation")
        if gripper not in ("latch", "paper"):
            raise ValueError(f"gripper must be 'latch' or 'paper', got {gripper!r}")
        self.gripper = gripper
        self.latch = GripperLatch()
        self.cost = cast("CostParams", cfg.cost)
        self.moment = np.mean(block_type(cfg.block).bbox_vertices() ** 2, axis=0)
        n = len(_KEEP)
        self.observation_space = spaces.Dict(
            {
                "observation": spaces.Box(-np.inf, np.inf, (n,), np.float32),
                "achieved_goal": spaces.Box(-np.inf, np.inf, (GOAL_SIZE,), np.float32),
                "desired_goal": spaces.Box(-np.inf, np.inf, (GOAL_SIZE,), np.float32),
            }
        )
        self.action_space = spaces.Box(-1.0, 1.0, (7,), np.float32)

    def env_action(self, action: np.ndarray) -> np.ndarray:
        """The wrapped env's action for one of this wrapper's."""
        return to_env_action(action, self.gripper, self.latch)

    def reset(self, **kwargs: Any) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        self.latch.reset()
        obs, info = self.env.reset(**kwargs)
        return split_observation(obs), info

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, full = self.env.step(self.env_action(action))
        # Few entries: the replay buffer keeps (and deep-copies, when it relabels) every step's info.
        info = {k: full[k] for k in INFO_KEYS}
        info["terminal"] = bool(terminated)
        o = np.asarray(obs, dtype=np.float32)
        info["d2_base"] = float(bbox_sq_errors(o[None, _BASE], o[None, _BASE_TARGET], self.moment)[0])
        return split_observation(obs), float(reward), terminated, truncated, info

    def compute_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> np.ndarray:
        """The paper's reward for these goals (vectorised: goals (N, 9) or (9,), ``info`` dicts alike)."""
        ach = np.atleast_2d(np.asarray(achieved_goal, dtype=float))
        des = np.atleast_2d(np.asarray(desired_goal, dtype=float))
        infos = [info] if isinstance(info, dict) else list(info)
        cp = self.cost
        phi_i = np.array([i["cost_intermediate"] for i in infos], dtype=float)
        terminal = np.array([i["terminal"] for i in infos], dtype=bool)
        d_base = np.array([i["d2_base"] for i in infos], dtype=float)
        d_held = bbox_sq_errors(ach, des, self.moment)
        f_pose = np.minimum((_delta_log(d_held, cp) + _delta_log(d_base, cp)) / 2.0 / cp.phi_pose_max, 1.0)
        r = -phi_i / MAX_STEPS - np.where(terminal, cp.alpha_pose * f_pose, 0.0)
        return cast("np.ndarray", r.astype(np.float32) if np.ndim(achieved_goal) > 1 else np.float32(r[0]))


class GoalPolicy:
    """A model trained on :class:`GoalPlaceEnv`, acting on the plain env's flat observations.

    ``model``: anything with SB3's ``predict(obs_dict, deterministic=...)``;
    ``normalize``: what the observation dict goes through first (a run with
    ``normalize_obs``: its ``VecNormalize.normalize_obs``).
    The latch state restarts whenever an observation's time is 0 (an
    episode's first), so :func:`skills.placing.evaluate.evaluate` and
    :class:`skills.place.PlaceSkill` can run it like any policy.
    """

    def __init__(
        self, model: Any, *, gripper: str = "latch", normalize: Callable[[dict[str, np.ndarray]], Any] | None = None
    ) -> None:
        self.model = model
        self.gripper = gripper
        self.normalize = normalize
        self.latch = GripperLatch()

    def predict(
        self, observation: np.ndarray, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, None]:
        o = np.asarray(observation, dtype=np.float32)
        if float(o[OBS_LAYOUT["time"]][0]) == 0.0:
            self.latch.reset()
        d = split_observation(o)
        a, _ = self.model.predict(self.normalize(d) if self.normalize else d, deterministic=deterministic)
        return to_env_action(a, self.gripper, self.latch), None


GOAL_KEY_INDEX = {"achieved_goal": _HELD, "desired_goal": _TARGET, "observation": _KEEP}
"""Where each entry of the goal-conditioned dict sits in the plain env's flat observation."""


def flat_input_index(dict_spaces: Sequence[Sequence[Any]]) -> tuple[int, ...]:
    """The flat-observation entries a goal-conditioned actor reads, for its Dict's (key, size) in actor order.

    SB3's ``MultiInputPolicy`` concatenates the Dict's entries in the space's
    (sorted) key order; each is a selection of the flat observation, so the
    actor is a plain MLP on ``obs[index]``.  ValueError for a Dict this
    wrapper does not make.
    """
    index: list[int] = []
    for key, size in dict_spaces:
        if key not in GOAL_KEY_INDEX or len(GOAL_KEY_INDEX[key]) != int(size):
            raise ValueError(f"not a GoalPlaceEnv observation: entry {key!r} of size {size}")
        index.extend(int(i) for i in GOAL_KEY_INDEX[key])
    if sorted(k for k, _ in dict_spaces) != sorted(GOAL_KEY_INDEX):
        raise ValueError(f"not a GoalPlaceEnv observation: keys {[k for k, _ in dict_spaces]}")
    return tuple(index)


class LatchedPolicy:
    """A flat-observation predictor whose 7th action entry is the latch's (in [-1, 1]), run on the plain env.

    What a goal-conditioned actor shipped in the safe format
    (:mod:`skills.placing.policy_file`, ``"gripper": "latch"``) becomes: the
    entries 1-6 go to the env as they are, the 7th through a
    :class:`GripperLatch`, restarted whenever an observation's time is 0.
    One observation at a time (it keeps the latch's state).
    """

    def __init__(self, predictor: Any) -> None:
        self.predictor = predictor
        self.latch = GripperLatch()

    @property
    def observation_space(self) -> Any:
        return self.predictor.observation_space

    @property
    def action_space(self) -> spaces.Box:
        """The plain env's action box (the 7th entry a closure, 0 open .. 1 closed)."""
        return spaces.Box(np.asarray(ACTION_LOW, np.float32), np.asarray(ACTION_HIGH, np.float32), dtype=np.float32)

    def reset(self) -> None:
        self.latch.reset()

    def predict(
        self, observation: np.ndarray, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, None]:
        o = np.asarray(observation, dtype=np.float32)
        if o.ndim != 1:
            raise ValueError("LatchedPolicy keeps the latch's state: give one observation at a time")
        if float(o[OBS_LAYOUT["time"]][0]) == 0.0:
            self.latch.reset()
        a, _ = self.predictor.predict(o, deterministic=True)
        return to_env_action(a, "latch", self.latch), None


def goal_actor_spec(actor: Sb3Actor) -> ActorSpec:
    """The safe-format spec of a goal-conditioned zip's actor (``read_sb3_zip(..., dict_obs=True)``): a plain
    MLP on the flat observation's entries (:func:`flat_input_index`), its 7th output the latch's.
    ValueError for a Dict this wrapper does not make."""
    index = flat_input_index(actor.info.get("dict_spaces") or [])
    n = actor.action_dim
    return ActorSpec(
        obs_dim=actor.obs_dim,
        hidden=actor.hidden,
        action_dim=n,
        action_low=(-1.0,) * n,
        action_high=(1.0,) * n,
        input_index=index,
        input_dim=OBS_LAYOUT.size,
        gripper="latch",
    )


def convert_goal_zip(src: str | Path, stem: str | Path) -> tuple[Path, Path]:
    """Write a goal-conditioned TD3 zip (trained on :class:`GoalPlaceEnv`, latch gripper) in the safe format.

    The actor becomes a plain MLP on the flat observation's entries
    (:func:`flat_input_index`) with ``"gripper": "latch"``; nothing is
    unpickled.  Returns the (weights, config) paths.
    """
    src = Path(src)
    actor = read_sb3_zip(src, dict_obs=True)
    dict_spaces = actor.info.get("dict_spaces")
    if dict_spaces is None:
        raise PolicyFileError(f"{src}: not a goal-conditioned policy (its observations are not a Dict)")
    try:
        spec = goal_actor_spec(actor)
    except ValueError as exc:
        raise PolicyFileError(f"{src}: {exc}") from None
    source = {"sb3_zip": src.name, "sb3_zip_sha256": sha256_file(src), **actor.info}
    return save_policy(stem, spec, actor.state_dict, source=source)
