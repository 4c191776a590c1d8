"""How a block-add step expands into skills: the one place the graph and the pipeline both read.

A step that adds block ``b`` runs :class:`~skills.grasp.GraspSkill` (pick
``b`` out of its pocket with a grasp that fits among the placed blocks),
:class:`~skills.transport.TransportSkill` (carry it above its target) and
:class:`~skills.place.PlaceSkill` (set it down, closed-loop where the backend
allows), in that order.
"""

from __future__ import annotations

from dataclasses import replace
from typing import NamedTuple

from skills.grasp import GraspSkill
from skills.motion import DEFAULT_SETTINGS
from skills.place import PlaceSkill
from skills.transport import TransportSkill

ADD_BLOCK_SKILLS: tuple[type[GraspSkill], type[TransportSkill], type[PlaceSkill]] = (
    GraspSkill,
    TransportSkill,
    PlaceSkill,
)
"""The skill classes of a block-add step, in order."""

SKILL_NAMES: tuple[str, ...] = tuple(cls.name for cls in ADD_BLOCK_SKILLS)
"""Their names: ``("grasp", "transport", "place")``."""


class AddBlockSkills(NamedTuple):
    """The skills of one attempt at adding a block."""

    grasp: GraspSkill
    transport: TransportSkill
    place: PlaceSkill


def add_block_skills(
    *, seed: int, place: PlaceSkill, regrasp: bool = False, planner: str = "rrt_connect"
) -> AddBlockSkills:
    """The skills for one attempt, planning with ``seed``; ``place`` is shared across attempts (its policy
    is loaded once).  ``regrasp``: the block is picked up from where it was placed, to be re-placed
    (:class:`~skills.grasp.GraspSkill`'s ``regrasp``).  ``planner``: the transport's search algorithm
    (a key of :data:`skills.motion.PLANNERS`)."""
    transport = TransportSkill(seed=seed, settings=replace(DEFAULT_SETTINGS, algorithm=planner))
    return AddBlockSkills(GraspSkill(seed=seed, among_placed=True, regrasp=regrasp), transport, place)
