"""Placing policies by name: the scripted controller, the shipped TD3 policies, or a user's SB3 file.

``"scripted"`` is :class:`skills.placing.scripted.ScriptedPlacer`, ``"guarded"``
:class:`skills.placing.guarded.GuardedPlacer` (force-guarded, for an uncertain cell); ``"td3"``
loads the shipped ``skills/policies/place_<block>.zip`` with the environment
options it was trained with (the ``.env.json`` next to it); any other string
is a path to a stable-baselines3 TD3 zip.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Any

from skills.placing.config import PlaceEnvConfig, load_env_kwargs
from skills.placing.guarded import GuardedPlacer
from skills.placing.scripted import ScriptedPlacer
from tamp.errors import TampError

POLICY_DIR = Path(__file__).resolve().parent.parent / "policies"
"""Where the shipped policies live (``skills/policies``)."""


class PolicyMissing(TampError):
    """A named placing policy file does not exist."""


def shipped_policy(block: str) -> Path:
    """Path of the shipped policy zip for a block type."""
    return POLICY_DIR / f"place_{block}.zip"


@lru_cache(maxsize=8)
def _load_sb3(path: str) -> Any:
    # torch and stable-baselines3 load late: they take seconds, and only learned policies need them.
    import torch
    from stable_baselines3 import TD3

    torch.set_num_threads(1)
    return TD3.load(path, device="cpu")


def load_policy(policy: str, block: str, *, fallback: str | None = None) -> tuple[Any, dict[str, Any], str]:
    """(predictor with ``predict(obs, deterministic=True)``, env kwargs, name) for a policy choice."""
    if policy == "scripted":
        kw: dict[str, Any] = {"block": block}
        return ScriptedPlacer.for_config(PlaceEnvConfig(block=block)), kw, "scripted"
    if policy == "guarded":  # it feels for contact: its env reports the wrist wrench in the observation
        kw = {"block": block, "wrench_obs": True}
        return GuardedPlacer.for_config(PlaceEnvConfig(**kw)), kw, "guarded"
    path = shipped_policy(block) if policy == "td3" else Path(policy)
    if not path.is_file():
        if fallback == "scripted":
            return load_policy("scripted", block)
        raise PolicyMissing(
            f"placing policy {path} not found; train one with `python -m skills.train_place --block {block} "
            f"--out DIR` or use --place-policy scripted"
        )
    kw = dict(load_env_kwargs(path) or {})
    kw["block"] = block
    return _load_sb3(str(path)), kw, str(path.name)
