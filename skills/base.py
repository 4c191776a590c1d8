"""The skill contract: plan against a world state, execute on a backend.

A skill's :meth:`Skill.plan` never returns ``None`` and never prints a
warning instead of failing: it returns a :class:`SkillResult` that is either
a success carrying the trajectories to run, or a failure carrying a
:class:`Failure` code and a reason a person can act on (which block, which
link hit what, which limit).  :meth:`Skill.execute` runs a successful result
on a backend (:class:`tamp.backends.base.Backend`: simulation or the real arm)
and returns what happened, again as a :class:`SkillResult`.

Every skill has the same shape: ``plan(world, state, block_id, *, grasp=None)``
with the planning world (:class:`tamp.world.PlanningWorld`), the build state
(:class:`tamp.world.BuildState`), the block, and the grasp where the skill
needs one (transport and place); ``execute(result, backend)``; and
``run(world, state, block_id, backend, *, grasp=None)`` doing both.
"""

from __future__ import annotations

import enum
from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

import numpy as np

from tamp.backends.base import Backend
from tamp.errors import PlanningError
from tamp.world import BuildState, PlanningWorld

if TYPE_CHECKING:  # a type only: skills.grasp builds on this module
    from skills.grasp import Grasp


class Failure(str, enum.Enum):
    """Why a plan failed; the value is a stable code for logs and tests."""

    NO_IK = "no_ik"
    """No inverse-kinematics solution within the joint limits for any candidate pose."""
    NO_GRASP = "no_grasp"
    """No grasp candidate for the block type (no pair of flat faces the fingers fit)."""
    START_IN_COLLISION = "start_in_collision"
    """The start configuration is within the margin of a collision."""
    GOAL_IN_COLLISION = "goal_in_collision"
    """Every goal configuration is within the margin of a collision."""
    OUT_OF_LIMITS = "out_of_limits"
    """The start or goal configuration breaks the joint limits."""
    NO_PATH = "no_path"
    """No collision-free path was found within the iteration or time limit."""
    REVALIDATION = "revalidation"
    """The smoothed path failed the fine-resolution re-check and no fallback passed."""
    TIMING = "timing"
    """Time parameterization failed."""
    BAD_REQUEST = "bad_request"
    """The request itself is inconsistent (unknown block, block already placed, ...)."""


@dataclass(frozen=True)
class SkillResult:
    """Outcome of planning a skill.

    ``success``: whether the plan can be executed.  ``failure``: the code
    when it cannot (``None`` on success).  ``reason``: one line for a person
    ("no IK solution for any of 12 grasps of block 'b3': wrist cannot reach
    the orientation"); empty on success.  ``trajectories``: timed joint
    trajectories (``skills.motion.Trajectory``) to run in order.
    ``q_goal``: the arm configuration (rad) at the end.  ``stats``: planning
    statistics (seconds, collision checks, path lengths in rad, ...).
    ``data``: skill-specific results (the chosen grasp, candidates tried, ...).
    """

    skill: str
    success: bool
    failure: Failure | None = None
    reason: str = ""
    trajectories: tuple[Any, ...] = ()
    q_goal: np.ndarray | None = None
    stats: Mapping[str, Any] = field(default_factory=dict)
    data: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "trajectories", tuple(self.trajectories))
        object.__setattr__(self, "stats", MappingProxyType(dict(self.stats)))
        object.__setattr__(self, "data", MappingProxyType(dict(self.data)))
        if self.q_goal is not None:
            object.__setattr__(self, "q_goal", np.asarray(self.q_goal, dtype=float))
        if self.success and self.failure is not None:
            raise ValueError("a successful result has no failure code")
        if not self.success and self.failure is None:
            raise ValueError("a failed result needs a failure code")

    @classmethod
    def ok(
        cls,
        skill: str,
        trajectories: Sequence[Any],
        *,
        q_goal: np.ndarray | None = None,
        stats: Mapping[str, Any] | None = None,
        **data: Any,
    ) -> SkillResult:
        """A success with its trajectories, end configuration, statistics and data."""
        return cls(skill, True, None, "", tuple(trajectories), q_goal, stats or {}, data)

    @classmethod
    def fail(
        cls, skill: str, failure: Failure, reason: str, *, stats: Mapping[str, Any] | None = None, **data: Any
    ) -> SkillResult:
        """A failure with its code, a reason for a person, and what was learnt."""
        return cls(skill, False, failure, reason, (), None, stats or {}, data)

    def __bool__(self) -> bool:
        return self.success

    @property
    def duration(self) -> float:
        """Total duration (s) of the trajectories."""
        return float(sum(t.duration for t in self.trajectories))

    def raise_for_failure(self) -> SkillResult:
        """Return ``self`` on success; raise :class:`tamp.errors.PlanningError` with the reason otherwise."""
        if not self.success:
            raise PlanningError(f"{self.skill}: {self.reason} [{self.failure.value if self.failure else '?'}]")
        return self


class Skill(ABC):
    """A step of adding a block: plan it against a world state, then execute it.

    ``plan`` returns a :class:`SkillResult` and never ``None``; ``execute``
    runs a successful result on a backend and returns the outcome (the same
    result for open-loop skills), raising :class:`tamp.errors.PlanningError`
    for a failed one; :meth:`run` plans and, when that succeeds, executes.
    """

    name: str = "skill"

    @abstractmethod
    def plan(
        self, world: PlanningWorld, state: BuildState, block_id: str, *, grasp: Grasp | None = None
    ) -> SkillResult:
        """Plan against ``world`` in ``state``; failure is a value, not an exception."""

    @abstractmethod
    def execute(self, result: SkillResult, backend: Backend) -> SkillResult:
        """Run a successful ``result`` on ``backend``; returns the outcome."""

    def run(
        self, world: PlanningWorld, state: BuildState, block_id: str, backend: Backend, *, grasp: Grasp | None = None
    ) -> SkillResult:
        """:meth:`plan`, then :meth:`execute` when the plan succeeded; the plan's failure otherwise."""
        result = self.plan(world, state, block_id, grasp=grasp)
        return self.execute(result, backend) if result else result
