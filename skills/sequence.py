"""How a block-add step expands into skills: the one place the graph and the pipeline both read.

A step that adds block ``b`` runs :class:`~skills.grasp.GraspSkill` (pick
``b`` out of its pocket with a grasp that fits among the placed blocks),
:class:`~skills.transport.TransportSkill` (carry it above its target) and
:class:`~skills.place.PlaceSkill` (set it down, closed-loop where the backend
allows), in that order.  A block that waits in its pocket on another face than
it stands on at its target is first re-oriented (:mod:`skills.regrasp`):
each put-down in the regrasp area adds grasp, transport and
:class:`~skills.regrasp.PutDownSkill` before them (:func:`step_skill_names`).
"""

from __future__ import annotations

from typing import NamedTuple

from skills.grasp import GraspSkill
from skills.place import PlaceSkill
from skills.regrasp import PutDownSkill
from skills.transport import TransportSkill

ADD_BLOCK_SKILLS: tuple[type[GraspSkill], type[TransportSkill], type[PlaceSkill]] = (
    GraspSkill,
    TransportSkill,
    PlaceSkill,
)
"""The skill classes of a block-add step, in order."""

SKILL_NAMES: tuple[str, ...] = tuple(cls.name for cls in ADD_BLOCK_SKILLS)
"""Their names: ``("grasp", "transport", "place")``."""


REGRASP_SKILL_NAMES: tuple[str, ...] = (GraspSkill.name, TransportSkill.name, PutDownSkill.name)
"""The skills of one put-down in the regrasp area: ``("grasp", "transport", "put_down")``."""


def step_skill_names(put_downs: int = 0) -> tuple[str, ...]:
    """The skills of a block-add step with ``put_downs`` regrasps first: :data:`REGRASP_SKILL_NAMES` that many
    times, then :data:`SKILL_NAMES`."""
    if put_downs < 0:
        raise ValueError(f"put_downs must not be negative, got {put_downs}")
    return REGRASP_SKILL_NAMES * put_downs + SKILL_NAMES


class AddBlockSkills(NamedTuple):
    """The skills of one attempt at adding a block."""

    grasp: GraspSkill
    transport: TransportSkill
    place: PlaceSkill


def add_block_skills(*, seed: int, place: PlaceSkill, regrasp: bool = False) -> AddBlockSkills:
    """The skills for one attempt, planning with ``seed``; ``place`` is shared across attempts (its policy
    is loaded once).  ``regrasp``: the block is picked up from where it was placed, to be re-placed
    (:class:`~skills.grasp.GraspSkill`'s ``regrasp``)."""
    return AddBlockSkills(GraspSkill(seed=seed, among_placed=True, regrasp=regrasp), TransportSkill(seed=seed), place)
