"""The one contract every execution backend implements.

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
from typing import Protocol

import numpy as np


class TimedTrajectory(Protocol):
    """What a backend needs of a trajectory (see ``skills.motion.Trajectory``)."""

    t: np.ndarray  # (N,) seconds from the start, increasing, t[0] == 0
    q: np.ndarray  # (N, 6) joint positions, rad
    qd: np.ndarray  # (N, 6) joint velocities, rad/s


class Backend(ABC):
    """An arm with a gripper that can execute timed joint trajectories."""

    name: str = "backend"

    def __enter__(self) -> "Backend":
        return self

    def __exit__(self, *exc) -> None:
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

    def block_poses(self) -> dict[str, np.ndarray]:
        """World poses of the blocks the backend can observe."""
        from tamp.errors import NotSupported

        raise NotSupported(f"the {self.name} backend cannot observe block poses")

    # -- motion ----------------------------------------------------------------
    @abstractmethod
    def execute_trajectory(self, traj: TimedTrajectory) -> None:
        """Track a timed joint trajectory to its end; blocks until done."""

    def command_joint_velocity(self, qd: np.ndarray, *, duration: float) -> None:
        """Hold joint velocity targets ``qd`` (rad/s) for ``duration`` s.

        Used by closed-loop skills (the place policy at 20 Hz).
        """
        from tamp.errors import NotSupported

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

    def close(self) -> None:
        """Release connections and simulators; idempotent."""
