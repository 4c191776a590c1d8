"""The one contract every execution backend implements, and its named features.

:class:`Backend` is what every backend does (joints, timed trajectories, the
gripper, stop).  What a skill may need beyond that is a *feature*: a small
runtime-checkable protocol below that a backend implements or not, and that
skills and the pipeline ask for with ``isinstance(backend, Feature)`` (never
``hasattr``), in the manner of compas_fab's backend feature interfaces:

=========================  =========================================  =============
feature                    what it gives                               sim    ur10
=========================  =========================================  =============
:class:`ObservesBlocks`    world poses of the blocks                   yes    no
:class:`SensesWrench`      wrist force/torque at the flange            yes    yes
:class:`SteppedPhysics`    its own physics stepped at the control      yes    no
                           rate, for closed-loop placing
:class:`ValidatesTrajectories`  checks every trajectory against the    no     yes
                           planning world before it moves
:class:`Renders`           RGB pictures of the scene                   yes    no
:class:`GuardedMotion`     a straight descent that stops on contact    no     yes
                           force (force-guarded placing)
=========================  =========================================  =============

:func:`require` asks for a feature and raises :class:`tamp.errors.NotSupported`
naming the backend and the feature when it is missing.

Units and frames are the same for every backend: metres, radians, seconds;
poses are 4x4 matrices in the world frame, which is the UR base frame.
A feature a backend lacks raises :class:`tamp.errors.NotSupported`; a failure
while executing raises a :class:`tamp.errors.BackendError` subclass
(``RobotStopped`` for protective/emergency stops, ``ConnectionFailed`` for a
lost connection, ``TrajectoryRejected`` for a trajectory refused before
anything was sent).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol, TypeVar, runtime_checkable

import numpy as np

from robots.assembly import RobotHandle
from tamp.errors import NotSupported

if TYPE_CHECKING:  # the planning world is only a type here (tamp.world imports PyBullet scenes)
    from tamp.world import Attachment, PlanningWorld


class TimedTrajectory(Protocol):
    """What a backend needs of a trajectory (see ``skills.motion.Trajectory``).

    Read-only, so frozen dataclasses such as ``skills.motion.Trajectory`` conform.
    """

    @property
    def t(self) -> np.ndarray:
        """(N,) seconds from the start, increasing, t[0] == 0."""
        ...

    @property
    def q(self) -> np.ndarray:
        """(N, 6) joint positions, rad."""
        ...

    @property
    def qd(self) -> np.ndarray:
        """(N, 6) joint velocities, rad/s."""
        ...


_B = TypeVar("_B", bound="Backend")


class Backend(ABC):
    """An arm with a gripper that can execute timed joint trajectories."""

    name: str = "backend"

    def __enter__(self: _B) -> _B:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- state -----------------------------------------------------------------
    @abstractmethod
    def joint_positions(self) -> np.ndarray:
        """Measured arm joint positions (rad), shape (6,)."""

    def joint_velocities(self) -> np.ndarray:
        """Measured arm joint velocities (rad/s), shape (6,)."""
        raise NotImplementedError

    @abstractmethod
    def gripper_width(self) -> float:
        """Measured distance between the finger pads (m)."""

    # -- motion ----------------------------------------------------------------
    @abstractmethod
    def execute_trajectory(self, traj: TimedTrajectory) -> None:
        """Track a timed joint trajectory to its end; blocks until done."""

    def command_joint_velocity(self, qd: np.ndarray, *, duration: float) -> None:
        """Hold joint velocity targets ``qd`` (rad/s) for ``duration`` s.

        Used by closed-loop skills (the place policy at 20 Hz).
        """
        raise NotSupported(f"the {self.name} backend has no velocity control")

    # -- gripper ---------------------------------------------------------------
    @abstractmethod
    def set_gripper(self, width: float, *, force: float | None = None, wait: bool = True) -> None:
        """Move the fingers to an opening ``width`` (m), force-limited (N)."""

    def open_gripper(self, *, wait: bool = True) -> None:
        self.set_gripper(float("inf"), wait=wait)

    def close_gripper(self, *, force: float | None = None, wait: bool = True) -> None:
        self.set_gripper(0.0, force=force, wait=wait)

    # -- safety ----------------------------------------------------------------
    @abstractmethod
    def stop(self) -> None:
        """Stop all motion now (decelerating within the robot's limits)."""

    def close(self) -> None:  # noqa: B027 - optional hook: a backend with nothing to release keeps this no-op
        """Release connections and simulators; idempotent."""


# =============================================================================
# features
# =============================================================================


@runtime_checkable
class ObservesBlocks(Protocol):
    """A backend that can see where the blocks are (the simulator; a camera-equipped cell)."""

    def block_poses(self) -> dict[str, np.ndarray]:
        """World poses (4x4, m) of every block it observes, by block id."""
        ...


@runtime_checkable
class RefillsPickup(Protocol):
    """A backend that puts blocks into their pickup pockets itself (the simulator; an operator elsewhere)."""

    def refill_pickup(self, poses: dict[str, np.ndarray]) -> None:
        """Put each block at its pocket pose (4x4, world, m), at rest."""
        ...


@runtime_checkable
class SensesWrench(Protocol):
    """A backend with a wrist force/torque sensor."""

    def wrist_wrench(self) -> np.ndarray:
        """(6,) force (N) and torque (N m) the gripper exerts on the flange, world frame, about the flange
        origin, minus the reading at the last :meth:`zero_wrench` (a resting held block reads its weight
        when zeroed with the gripper empty)."""
        ...

    def zero_wrench(self) -> None:
        """Take the present reading as zero (``ur_rtde``'s ``zeroFtSensor``)."""
        ...


@dataclass(frozen=True)
class Contact:
    """How a guarded descent (:meth:`GuardedMotion.descend_until_contact`) ended.

    ``contact``: the force threshold was reached (else the descent went the
    whole way, ``max_push`` past the expected contact, and stopped there).
    ``q`` (rad): measured joints once the arm stood still.  ``T_tcp`` (4x4,
    world frame, m): the TCP pose at ``q``.  ``push`` (m): how far past the
    expected contact the TCP stands along the descent (negative: stopped
    before it, e.g. on a surface higher than planned).  ``force`` (N): the
    rise of the wrist force against the descent at the stop;
    ``peak_force`` (N): its largest value during the descent; ``wrench``:
    :meth:`SensesWrench.wrist_wrench` at the stop.
    """

    contact: bool
    q: np.ndarray
    T_tcp: np.ndarray
    push: float
    force: float
    peak_force: float
    wrench: np.ndarray


@runtime_checkable
class GuardedMotion(Protocol):
    """A backend that can descend in a straight line until the wrist senses contact."""

    def descend_until_contact(
        self,
        q_start: np.ndarray,
        q_contact: np.ndarray,
        *,
        held: Attachment | None = None,
        margin: float = 0.0,
        force_threshold: float | None = None,
        max_push: float | None = None,
        speed: float | None = None,
    ) -> Contact:
        """From ``q_start`` (rad; the arm stands there) straight towards ``q_contact`` (the expected contact)
        and up to ``max_push`` m beyond it, stopping once the wrist force against the motion rose by
        ``force_threshold`` N over its reading at the start (None: the backend's configured values; ``speed``
        m/s along the line).  ``held``/``margin`` say how the path to ``q_contact`` is checked against the
        planning world where the backend validates (the push beyond it at ``margin - max_push``).
        Raises :class:`tamp.errors.NotSupported` before anything moves when guarded motion is turned off."""
        ...


@runtime_checkable
class SteppedPhysics(Protocol):
    """A backend whose own physics a closed-loop skill steps at its control rate.

    The placing environment (:meth:`skills.placing.env.PlaceBlockEnv.attach`)
    drives the arm in ``physics_client`` directly; the skill tells the backend
    how many physics steps it ran (:meth:`stepped_elsewhere`) so that its clock
    and recordings stay right.
    """

    physics_client: int
    robot: RobotHandle
    dt: float

    def block_body(self, block_id: str) -> int:
        """The physics body of a block; raises KeyError for an unknown id."""
        ...

    def set_block_anchored(self, block_id: str, anchored: bool) -> None:
        """Give a block its friction anchors (it rests) or take them away (it is being placed)."""
        ...

    def stepped_elsewhere(self, n: int) -> None:
        """Account for ``n`` physics steps someone else ran on :attr:`physics_client`."""
        ...


@runtime_checkable
class ValidatesTrajectories(Protocol):
    """A backend that checks every trajectory against a planning world before anything moves."""

    def use_planning_world(self, world: PlanningWorld) -> None:
        """Validate against ``world`` from now on (it is kept in sync with what the build did)."""
        ...


@runtime_checkable
class Renders(Protocol):
    """A backend that can take pictures of its scene and record frames while it runs."""

    def render(self, *, width: int = 480, height: int = 360) -> np.ndarray:
        """An RGB image (H, W, 3, uint8)."""
        ...

    def start_recording(self, every_s: float) -> None:
        """Keep a frame every ``every_s`` seconds of simulated time."""
        ...

    def stop_recording(self) -> list[np.ndarray]:
        """Stop recording; the frames kept since :meth:`start_recording`."""
        ...


F = TypeVar("F")


def require(backend: Backend, feature: type[F], what: str) -> F:
    """``backend`` as a ``feature``; :class:`NotSupported` naming both and ``what`` needs it otherwise."""
    if not isinstance(backend, feature):
        raise NotSupported(f"the {backend.name} backend has no {feature.__name__} feature, which {what} needs")
    return backend


FEATURES: tuple[type, ...] = (
    ObservesBlocks,
    SensesWrench,
    SteppedPhysics,
    ValidatesTrajectories,
    Renders,
    GuardedMotion,
)
"""Every named backend feature, for docs and tests."""


def features_of(backend: object) -> list[str]:
    """Names of the features ``backend`` implements."""
    return [f.__name__ for f in FEATURES if isinstance(backend, f)]
