"""Can the arm grasp a block where it is?  A cheap IK test, no collisions.

The grasp candidates are top-down: the TCP's z axis points down (world -z),
the TCP sits at the block frame's origin (the bounding-box centre), and the
TCP's x axis lies along the block's x or y axis (either sign), projected on
the horizontal plane.  A block is reachable when any candidate has an IK
solution within the joint limits.  Frames: world = robot base frame; poses
are 4x4 matrices in metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from robots.kinematics import ik_tcp
from robots.models import RH_P12_RN, UR10, GripperModel, RobotModel


@dataclass(frozen=True)
class ReachResult:
    """Outcome of a reach test: ``reachable``, and ``reason`` when it is not.

    ``T_tcp`` is the first grasp (4x4, world) that has a solution, if any.
    """

    reachable: bool
    reason: str = ""
    T_tcp: np.ndarray | None = None


def top_down_grasps(T_world_block: np.ndarray) -> list[np.ndarray]:
    """Top-down TCP poses (4x4, world) at the block's centre, one per yaw candidate."""
    R = np.asarray(T_world_block, dtype=float)[:3, :3]
    centre = np.asarray(T_world_block, dtype=float)[:3, 3]
    yaws: list[float] = []
    for axis in (R[:, 0], R[:, 1], R[:, 2]):
        h = math.hypot(axis[0], axis[1])
        if h < 0.5:  # (nearly) vertical: no yaw to align with
            continue
        base = math.atan2(axis[1], axis[0])
        for yaw in (base, base + math.pi):
            y = math.remainder(yaw, 2 * math.pi)
            if all(abs(math.remainder(y - o, 2 * math.pi)) > 1e-6 for o in yaws):
                yaws.append(y)
    grasps = []
    for yaw in yaws:
        c, s = math.cos(yaw), math.sin(yaw)
        T = np.eye(4)
        # x along the yaw direction, z down, y = z cross x.
        T[:3, :3] = np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])
        T[:3, 3] = centre
        grasps.append(T)
    return grasps


def check_reach(
    T_world_block: np.ndarray,
    *,
    gripper: GripperModel = RH_P12_RN,
    robot: RobotModel = UR10,
) -> ReachResult:
    """Whether some top-down grasp of a block at ``T_world_block`` has an IK solution."""
    grasps = top_down_grasps(T_world_block)
    if not grasps:
        return ReachResult(False, "no top-down grasp: the block has no horizontal axis")
    reason = ""
    for T in grasps:
        res = ik_tcp(T, gripper.T_flange_tcp, robot)
        if res.reachable:
            return ReachResult(True, "", T)
        reason = reason or res.reason
    return ReachResult(False, reason or "no IK solution")
