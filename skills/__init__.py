"""Skills that add a block to a structure: grasp, transport, place.

``from skills import GraspSkill, TransportSkill, PlaceSkill`` works; the
classes are imported on first use so that ``import skills`` stays cheap.
Importing this package registers the placing environment with gymnasium as
``tamp/PlaceBlock-v0``.
"""

from __future__ import annotations

import importlib
from typing import Any

import gymnasium

PLACE_ENV_ID = "tamp/PlaceBlock-v0"

if PLACE_ENV_ID not in gymnasium.registry:
    gymnasium.register(id=PLACE_ENV_ID, entry_point="skills.placing.env:PlaceBlockEnv", max_episode_steps=None)

_LAZY = {
    "Skill": "skills.base",
    "SkillResult": "skills.base",
    "GraspSkill": "skills.grasp",
    "TransportSkill": "skills.transport",
    "PlaceSkill": "skills.place",
    "PlaceBlockEnv": "skills.placing",
    "ScriptedPlacer": "skills.placing.scripted",
}

__all__ = ["PLACE_ENV_ID", *_LAZY]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'skills' has no attribute '{name}'")
