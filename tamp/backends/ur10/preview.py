"""Showing a trajectory before it is sent: a PyBullet window and an operator's yes/no."""

from __future__ import annotations

import contextlib
import os
import sys
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from robots.models import GRIPPERS
from tamp.backends.base import TimedTrajectory

if TYPE_CHECKING:  # a type only
    from robots.assembly import RobotHandle
from robots.assembly import load_robot
from tamp.errors import (
    NotSupported,
)

Preview = Callable[[TimedTrajectory], None]
Confirm = Callable[[str], bool]


def _ask(prompt: str) -> bool:
    """Ask on the terminal; only an explicit yes counts."""
    try:
        return input(prompt).strip().lower() in ("y", "yes")
    except EOFError:
        return False


class SimPreview:
    """Shows a trajectory in a PyBullet GUI window: the arm and its TCP path, played in real time.

    ``client`` None opens a GUI client on first use (``NotSupported`` where
    no display is available).
    """

    def __init__(self, gripper: str = "schunk_egh", *, client: int | None = None, speed: float = 1.0):
        self.gripper = gripper if gripper in GRIPPERS else "schunk_egh"
        self.client = client
        self.speed = speed
        self._robot: RobotHandle | None = None

    def __call__(self, traj: TimedTrajectory) -> None:
        import pybullet as p

        if self.client is None:
            if sys.platform.startswith("linux") and not (
                os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
            ):
                raise NotSupported(
                    "--preview needs a display for the PyBullet window (DISPLAY is not set); run without --preview"
                )
            client = p.connect(p.GUI)
            if client < 0:
                raise NotSupported("--preview could not open the PyBullet window; run without --preview")
            self.client = client
        if self._robot is None:
            self._robot = load_robot(self.client, gripper=self.gripper)
        robot, c = self._robot, self.client
        p.removeAllUserDebugItems(physicsClientId=c)
        t, q = np.asarray(traj.t, dtype=float), np.asarray(traj.q, dtype=float)
        prev = None
        for qi in q[:: max(1, len(q) // 200)]:
            robot.set_arm(qi)
            pos = robot.tcp_pose()[:3, 3]
            if prev is not None:
                p.addUserDebugLine(prev, pos, [0.1, 0.4, 1.0], 2.0, physicsClientId=c)
            prev = pos
        start = time.monotonic()
        while (now := (time.monotonic() - start) * self.speed) < t[-1]:
            robot.set_arm([np.interp(now, t, q[:, j]) for j in range(q.shape[1])])
            time.sleep(1.0 / 60.0)
        robot.set_arm(q[-1])

    def close(self) -> None:
        import pybullet as p

        if self.client is not None and self.client >= 0:
            with contextlib.suppress(Exception):
                p.disconnect(self.client)
        self.client = None
        self._robot = None
