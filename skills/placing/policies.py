"""Placing policies by name: the scripted controller, the shipped TD3 policies, or a user's file.

``"scripted"`` is :class:`skills.placing.scripted.ScriptedPlacer`, ``"guarded"``
:class:`skills.placing.guarded.GuardedPlacer` (force-guarded, for an uncertain cell); ``"td3"``
loads the shipped ``skills/policies/place_<block>.pt`` (+ ``.policy.json``, see
:mod:`skills.placing.policy_file`), after checking its files against
``skills/policies/SHA256SUMS``, with the environment options it was trained
with (the ``.env.json`` next to it); ``"paper"`` the shipped paper-formulation policy
(``place_<block>_paper.pt``: joint velocities, no script, a goal-conditioned actor with a
one-time release, :class:`skills.placing.goal.LatchedPolicy`); any other string is a path: a safe-format
policy (``.pt`` or ``.policy.json``) or a stable-baselines3 TD3 zip, read
without unpickling (:func:`skills.placing.policy_file.read_sb3_zip`).  A zip
that only unpickling could load is refused (:class:`PolicyUnsafe`) unless
``trust=True``, which hands it to ``TD3.load`` -- and so runs whatever code it holds.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Any

from skills.placing.config import PlaceEnvConfig, env_kwargs_path, load_env_kwargs
from skills.placing.goal import LatchedPolicy, goal_actor_spec
from skills.placing.guarded import GuardedPlacer
from skills.placing.policy_file import (
    CONFIG_SUFFIX,
    SUMS_NAME,
    WEIGHTS_SUFFIX,
    ActorPredictor,
    PolicyFileError,
    PolicyTampered,
    PolicyUnsafe,
    load_policy_file,
    policy_paths,
    read_sb3_zip,
    sha256_file,
    verify_sha256sums,
)
from skills.placing.scripted import ScriptedPlacer
from skills.placing.spaces import ACTION_HIGH, ACTION_LOW, layout_of
from tamp.errors import TampError

POLICY_DIR = Path(__file__).resolve().parent.parent / "policies"
"""Where the shipped policies live (``skills/policies``)."""


class PolicyMissing(TampError):
    """A named placing policy file does not exist."""


SHIPPED = {"td3": "place_{block}", "paper": "place_{block}_paper"}
"""The shipped learned policies by name, as file stems in ``skills/policies``: ``td3`` the residual
policies :class:`skills.place.PlaceSkill` uses, ``paper`` the paper's formulation (joint velocities, no
script; goal-conditioned, trained with hindsight relabelling; rect only so far)."""


def shipped_stem(block: str, name: str = "td3") -> str:
    """The file stem of shipped policy ``name`` for a block type (``place_rect``, ``place_rect_paper``)."""
    if name not in SHIPPED:
        raise ValueError(f"no shipped policy named {name!r}; known: {', '.join(SHIPPED)}")
    return SHIPPED[name].format(block=block)


def shipped_policy(block: str, policy_dir: Path | None = None, name: str = "td3") -> Path:
    """Path of a shipped policy's weights (``place_<block>.pt`` for ``td3``) for a block type."""
    return (policy_dir or POLICY_DIR) / f"{shipped_stem(block, name)}{WEIGHTS_SUFFIX}"


def shipped_files(block: str, name: str = "td3") -> tuple[str, ...]:
    """The names of a shipped policy's files that loading reads, each checked against ``SHA256SUMS``."""
    stem = shipped_stem(block, name)
    return stem + WEIGHTS_SUFFIX, stem + CONFIG_SUFFIX, stem + ".env.json"


def load_shipped(block: str, policy_dir: Path | None = None, name: str = "td3") -> Any:
    """A shipped policy for ``block``, its files checked against ``SHA256SUMS`` (PolicyTampered if not)."""
    d = policy_dir or POLICY_DIR
    verify_sha256sums(d, shipped_files(block, name), SUMS_NAME)
    path = shipped_policy(block, d, name)
    return _ready(_load_safe(str(path), sha256_file(path)))


def _ready(predictor: Any) -> Any:
    """What runs on the env: a safe-format actor as is, or behind the latch its spec names (a fresh one
    per load: the latch keeps an episode's state, the cached actor does not)."""
    spec = getattr(predictor, "spec", None)
    if spec is not None and getattr(spec, "gripper", None) == "latch":
        return LatchedPolicy(predictor)
    return predictor


@lru_cache(maxsize=8)
def _load_safe(path: str, sha256: str) -> ActorPredictor:
    """Cached by the weights' SHA-256 too, so a changed file is read (and checked) again."""
    # torch loads late (in policy_file): it takes seconds, and only learned policies need it.
    import torch

    torch.set_num_threads(1)
    return load_policy_file(path)


def _check_fits(predictor: Any, cfg: PlaceEnvConfig, path: Path) -> None:
    obs = layout_of(wrench=cfg.wrench_obs, prev_action=cfg.prev_action_obs).size
    o_shape, a_shape = tuple(predictor.observation_space.shape), tuple(predictor.action_space.shape)
    if o_shape != (obs,) or a_shape != (len(ACTION_LOW),):
        raise PolicyFileError(
            f"{path} expects observations {o_shape} and actions {a_shape}; the placing env "
            f"({path.name} env options) gives ({obs},) and ({len(ACTION_LOW)},)"
        )


def load_learned(path: Path, cfg: PlaceEnvConfig, *, trust: bool = False) -> Any:
    """A predictor for a user's policy file: safe format or SB3 zip, checked against the env of ``cfg``.

    A zip is read without unpickling; one that cannot be raises PolicyUnsafe
    (one line) unless ``trust``, which loads it with ``TD3.load`` (running any
    code it holds).  PolicyFileError for a malformed file or one that does
    not fit the env.
    """
    name = path.name
    if name.endswith(CONFIG_SUFFIX) or path.suffix == WEIGHTS_SUFFIX:
        weights, _ = policy_paths(path)
        if not weights.is_file():
            raise PolicyMissing(f"placing policy weights {weights} not found (next to {path.name})")
        predictor: Any = _ready(_load_safe(str(weights), sha256_file(weights)))
    else:
        try:
            actor = _read_zip(str(path), path.stat().st_mtime_ns, path.stat().st_size)
            if "dict_spaces" in actor.info:  # a goal-conditioned run (--paper --her): the latch's actor
                try:
                    spec = goal_actor_spec(actor)
                except ValueError as exc:
                    raise PolicyUnsafe(f"{path}: {exc}; only unpickling could tell what it observes") from None
                predictor = _ready(ActorPredictor(spec, actor.state_dict, name=name))
            else:
                predictor = ActorPredictor(actor.spec(ACTION_LOW, ACTION_HIGH), actor.state_dict, name=name)
        except PolicyUnsafe as exc:
            if not trust:
                raise PolicyUnsafe(
                    f"{exc}; pass --trust-policy to load it with stable-baselines3 if you trust it"
                ) from None
            predictor = _load_sb3_trusted(str(path))
    _check_fits(predictor, cfg, path)
    return predictor


@lru_cache(maxsize=8)
def _read_zip(path: str, mtime_ns: int, size: int) -> Any:
    import torch

    torch.set_num_threads(1)
    return read_sb3_zip(path, dict_obs=True)


@lru_cache(maxsize=8)
def _load_sb3_trusted(path: str) -> Any:
    """``TD3.load``: unpickles the zip's objects, so runs any code in it; only with ``trust``."""
    # torch and stable-baselines3 load late: they take seconds, and only learned policies need them.
    import torch
    from stable_baselines3 import TD3

    torch.set_num_threads(1)
    try:
        return TD3.load(path, device="cpu")
    except Exception as exc:  # noqa: BLE001 - a trusted file can still be broken: one line, not a traceback
        raise PolicyFileError(f"cannot load {path} as an SB3 TD3 policy: {type(exc).__name__}: {exc}") from None


def load_policy(
    policy: str, block: str, *, fallback: str | None = None, trust: bool = False
) -> tuple[Any, dict[str, Any], str]:
    """(predictor with ``predict(obs, deterministic=True)``, env kwargs, name) for a policy choice.

    ``trust`` (``--trust-policy``): an SB3 zip that cannot be read without
    unpickling is loaded with ``TD3.load`` instead of refused.  Raises
    PolicyMissing (no such file), PolicyUnsafe, PolicyTampered (a shipped file
    differs from its recorded SHA-256) or PolicyFileError, all one line.
    """
    if policy == "scripted":
        kw: dict[str, Any] = {"block": block}
        return ScriptedPlacer.for_config(PlaceEnvConfig(block=block)), kw, "scripted"
    if policy == "guarded":  # it feels for contact: its env reports the wrist wrench in the observation
        kw = {"block": block, "wrench_obs": True}
        return GuardedPlacer.for_config(PlaceEnvConfig(**kw)), kw, "guarded"
    shipped = policy in SHIPPED
    path = shipped_policy(block, name=policy) if shipped else Path(policy)
    if not path.is_file():
        if fallback == "scripted":
            return load_policy("scripted", block)
        if policy == "paper":
            raise PolicyMissing(
                f"no paper-formulation policy ships for {block} blocks ({path.name}); use --policy td3 or train one "
                f"with `python -m skills.train_place --block {block} --paper --her --out DIR`"
            )
        raise PolicyMissing(
            f"placing policy {path} not found; train one with `python -m skills.train_place --block {block} "
            f"--out DIR` or use --place-policy scripted"
        )
    if shipped:
        verify_sha256sums(path.parent, shipped_files(block, policy), SUMS_NAME)  # before reading the env options
    try:
        kw = dict(load_env_kwargs(path) or {})
    except (OSError, ValueError) as exc:
        raise PolicyFileError(f"cannot read {env_kwargs_path(path)}: {exc}") from None
    kw["block"] = block
    try:
        cfg = PlaceEnvConfig.from_dict(kw)
    except (ValueError, KeyError) as exc:
        raise PolicyFileError(f"{env_kwargs_path(path)}: {exc}") from None
    if shipped:
        predictor: Any = _ready(_load_safe(str(path), sha256_file(path)))  # its files checked above
        _check_fits(predictor, cfg, path)
    else:
        predictor = load_learned(path, cfg, trust=trust)
    return predictor, kw, str(path.name)


def trained_estimator_conflict(name: str, env_kwargs: dict[str, Any], estimator: str | None) -> str | None:
    """The estimator a learned placing policy (``load_policy``'s ``name`` and env kwargs) was trained with,
    where that is not ``estimator``; None where it can read ``estimator``: none asked for, the same, or a
    hand-written controller (``scripted``, ``guarded``), which reads whatever it is given."""
    if estimator is None or name in ("scripted", "guarded"):
        return None
    trained = str(env_kwargs.get("estimator", "none"))
    return None if trained == estimator else trained


__all__ = [
    "POLICY_DIR",
    "SHIPPED",
    "PolicyFileError",
    "PolicyMissing",
    "PolicyTampered",
    "PolicyUnsafe",
    "load_learned",
    "load_policy",
    "load_shipped",
    "shipped_files",
    "shipped_policy",
    "shipped_stem",
    "trained_estimator_conflict",
]
