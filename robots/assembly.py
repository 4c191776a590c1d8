"""Loading the arm with a gripper into a PyBullet client.

A :class:`RobotHandle` wraps one PyBullet body (arm + gripper from one URDF)
and knows its joint and link indices.  The client id is always passed in;
there is no global client.  Frames: the arm's ``base_link`` is the UR base
frame; poses are 4x4 matrices in the PyBullet world frame, metres.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pybullet as p

from robots.models import GRIPPERS, UR10, GripperModel, RobotModel, data_path


def pose_to_matrix(pos: Sequence[float], quat_xyzw: Sequence[float]) -> np.ndarray:
    """4x4 matrix from a PyBullet position and (x, y, z, w) quaternion."""
    T = np.eye(4)
    T[:3, :3] = np.array(p.getMatrixFromQuaternion(quat_xyzw)).reshape(3, 3)
    T[:3, 3] = pos
    return T


@dataclass(frozen=True)
class RobotHandle:
    """An arm with a gripper in one PyBullet client."""

    client: int
    body: int
    robot: RobotModel
    gripper: GripperModel
    arm_joints: tuple[int, ...]
    finger_joints: tuple[int, ...]
    link_index: dict[str, int]

    @property
    def flange_link(self) -> int:
        return self.link_index["flange"]

    @property
    def tcp_link(self) -> int:
        return self.link_index[f"{self.gripper.name}_tcp"]

    # -- arm -----------------------------------------------------------------
    def set_arm(self, q: np.ndarray | Sequence[float], qd: np.ndarray | None = None) -> None:
        """Reset the arm joints to ``q`` (radians) without simulating."""
        qd = np.zeros(6) if qd is None else qd
        for j, qi, vi in zip(self.arm_joints, q, qd, strict=False):
            p.resetJointState(self.body, j, float(qi), float(vi), physicsClientId=self.client)

    def arm_state(self) -> tuple[np.ndarray, np.ndarray]:
        """Joint positions (rad) and velocities (rad/s) of the arm."""
        states = p.getJointStates(self.body, self.arm_joints, physicsClientId=self.client)
        return np.array([s[0] for s in states]), np.array([s[1] for s in states])

    def get_arm(self) -> np.ndarray:
        return self.arm_state()[0]

    def link_pose(self, link: int) -> np.ndarray:
        """World pose of a link's URDF frame (not its inertial frame)."""
        st = p.getLinkState(self.body, link, computeForwardKinematics=True, physicsClientId=self.client)
        return pose_to_matrix(st[4], st[5])

    def link_velocity(self, link: int) -> tuple[np.ndarray, np.ndarray]:
        """Linear and angular world velocity of a link (m/s, rad/s)."""
        st = p.getLinkState(
            self.body, link, computeLinkVelocity=True, computeForwardKinematics=True, physicsClientId=self.client
        )
        return np.array(st[6]), np.array(st[7])

    def tcp_pose(self) -> np.ndarray:
        return self.link_pose(self.tcp_link)

    def flange_pose(self) -> np.ndarray:
        return self.link_pose(self.flange_link)

    # -- gripper ---------------------------------------------------------------
    def set_opening(self, width: float) -> None:
        """Reset the fingers to an opening ``width`` (m) and hold it there."""
        half = float(np.clip(width, 0.0, self.gripper.stroke)) / 2
        for j in self.finger_joints:
            p.resetJointState(self.body, j, half, 0.0, physicsClientId=self.client)
        self.command_opening(width)

    def command_opening(self, width: float, *, force: float | None = None) -> None:
        """Position-control the fingers towards ``width`` (m), force-limited (N).

        A command that opens the fingers first drops their cached contacts
        (:meth:`forget_finger_contacts`).
        """
        half = float(np.clip(width, 0.0, self.gripper.stroke)) / 2
        f = self.gripper.sim_grip_force if force is None else min(force, self.gripper.grip_force)
        if 2 * half > self.opening() + 1e-3:
            self.forget_finger_contacts()
        for j in self.finger_joints:
            p.setJointMotorControl2(
                self.body,
                j,
                p.POSITION_CONTROL,
                targetPosition=half,
                force=f,
                maxVelocity=self.gripper.finger_speed,
                physicsClientId=self.client,
            )

    def forget_finger_contacts(self) -> None:
        """Drop Bullet's cached contact points between the fingers and whatever they touch.

        Bullet keeps a pair's contact points from step to step (its persistent
        manifold, warm-started with their last impulses).  A held block can
        leave points at a finger pad's edge whose normals are 40-50 deg off the
        pad's; told to open, the fingers then stay shut against 30-70 N from
        those points, even with no friction and without the finger coupling,
        and carry the block away (a brick beside its neighbour in a wall, at
        yaw 60 deg).  Switching the pair's collision off and on again discards
        the points; the next step finds the true contacts anew.  Called when
        the fingers are told to open (:meth:`command_opening`, and the
        placing env's release).
        """
        c = self.client
        for j in self.finger_joints:
            pairs = {(cp[2], cp[4]) for cp in p.getContactPoints(bodyA=self.body, linkIndexA=j, physicsClientId=c)}
            for other, link in pairs:
                if other == self.body:
                    continue
                p.setCollisionFilterPair(self.body, other, j, link, 0, physicsClientId=c)
                p.setCollisionFilterPair(self.body, other, j, link, 1, physicsClientId=c)

    def opening(self) -> float:
        """Current distance between the finger pads (m)."""
        states = p.getJointStates(self.body, self.finger_joints, physicsClientId=self.client)
        return float(sum(s[0] for s in states))

    def finger_links(self) -> tuple[int, ...]:
        return self.finger_joints  # a joint's child link has the joint's index


def load_robot(
    client: int,
    *,
    gripper: str = "rh_p12_rn",
    robot: RobotModel = UR10,
    base_position: Sequence[float] = (0.0, 0.0, 0.0),
    base_orientation: Sequence[float] = (0.0, 0.0, 0.0, 1.0),
    self_collision: bool = False,
) -> RobotHandle:
    """Load the arm with ``gripper`` mounted on its flange; base fixed.

    Raises KeyError naming the known grippers for an unknown name.
    """
    if gripper not in GRIPPERS:
        raise KeyError(f"unknown gripper '{gripper}'; known: {', '.join(GRIPPERS)}")
    g = GRIPPERS[gripper]
    path = data_path("ur10", f"{robot.name}_{g.name}.urdf")
    flags = p.URDF_USE_INERTIA_FROM_FILE
    if self_collision:
        flags |= p.URDF_USE_SELF_COLLISION | p.URDF_USE_SELF_COLLISION_EXCLUDE_PARENT
    body = p.loadURDF(
        str(path), base_position, base_orientation, useFixedBase=True, flags=flags, physicsClientId=client
    )
    names: dict[str, int] = {}
    joint_index: dict[str, int] = {}
    for j in range(p.getNumJoints(body, physicsClientId=client)):
        info = p.getJointInfo(body, j, physicsClientId=client)
        joint_index[info[1].decode()] = j
        names[info[12].decode()] = j
    arm = tuple(joint_index[n] for n in robot.joint_names)
    fingers = (joint_index[f"{g.name}_finger_left_joint"], joint_index[f"{g.name}_finger_right_joint"])
    for j in arm:
        # Disable the default velocity motors so torque/position control is ours.
        p.setJointMotorControl2(body, j, p.VELOCITY_CONTROL, force=0.0, physicsClientId=client)
    for link in list(names.values()) + [-1]:
        p.changeDynamics(body, link, linearDamping=0.0, angularDamping=0.0, physicsClientId=client)
    for j in fingers:
        p.changeDynamics(body, j, lateralFriction=1.0, spinningFriction=0.001, frictionAnchor=1, physicsClientId=client)
    # The real fingers are driven by one motor through a linkage, so they move
    # symmetrically.  A gear constraint couples them; without it two
    # force-saturated fingers leave a held block free to slide sideways.
    gear = p.createConstraint(
        body, fingers[0], body, fingers[1], p.JOINT_GEAR, (0, 1, 0), (0, 0, 0), (0, 0, 0), physicsClientId=client
    )
    p.changeConstraint(gear, gearRatio=-1, erp=0.2, maxForce=10 * g.grip_force, physicsClientId=client)
    h = RobotHandle(client, body, robot, g, arm, fingers, names)
    h.set_opening(g.stroke)
    return h
