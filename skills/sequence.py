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

from dataclasses import replace
from typing import NamedTuple

from skills.grasp import GraspSkill
from skills.motion import DEFAULT_SETTINGS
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


REPAIR_LIFT_MARGIN = -0.0005
"""Margin (m) of the lift when a placed block is picked up again to be re-placed: negative, a
penetration allowance.  Such a block stands between its neighbours, touching them (seen: 0.0 and
0.1 mm), and slides out along their faces; the lift is refused only where it would pass more than
0.5 mm into something, not for want of clearance (a pocket lift keeps 2 mm)."""

REPAIR_LIFT = 0.08
"""Straight-up lift (m) of a block picked up again from the structure: its neighbours stand as high
as it does, so 5 cm (a pocket's lift) left a brick 6 mm above their edges, inside the transport's
planning margin."""

REPAIR_LIFT_SEGMENT = 0.01
"""That lift goes through IK solutions 1 cm apart on the TCP's vertical line (see
:class:`~skills.transport.TransportSkill`'s ``lift_segment``)."""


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


def add_block_skills(
    *,
    seed: int,
    place: PlaceSkill,
    regrasp: bool = False,
    planner: str = "rrt_connect",
    timing: str = "rest_to_rest",
) -> AddBlockSkills:
    """The skills for one attempt, planning with ``seed``; ``place`` is shared across attempts (its policy
    is loaded once).  ``regrasp``: the block is picked up from where it was placed, to be re-placed
    (:class:`~skills.grasp.GraspSkill`'s ``regrasp``; its lift is :data:`REPAIR_LIFT` in
    :data:`REPAIR_LIFT_SEGMENT` steps, checked with :data:`REPAIR_LIFT_MARGIN`).  ``planner``: the
    transport's search algorithm (a key of :data:`skills.motion.PLANNERS`).  ``timing``: how grasp and
    transport time their free-space motions (:attr:`skills.motion.PlannerSettings.timing`)."""
    settings = replace(DEFAULT_SETTINGS, algorithm=planner, timing=timing)
    transport = (
        TransportSkill(seed=seed, settings=settings, lift=REPAIR_LIFT, d_min_lift=REPAIR_LIFT_MARGIN,
                       lift_segment=REPAIR_LIFT_SEGMENT)
        if regrasp
        else TransportSkill(seed=seed, settings=settings)
    )  # fmt: skip
    grasp = GraspSkill(seed=seed, among_placed=True, regrasp=regrasp, settings=replace(DEFAULT_SETTINGS, timing=timing))
    return AddBlockSkills(grasp, transport, place)
