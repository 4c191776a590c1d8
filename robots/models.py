"""Data models of the arm and the grippers.

These classes only declare data; every number has its source in the README of
the robot's folder (``robots/ur10/README.md``, ``robots/grippers/README.md``).
Units: metres, radians, seconds, kilograms, newtons.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np


def data_path(*parts: str) -> Path:
    """Path of a data file shipped inside the ``robots`` package."""
    return Path(str(resources.files("robots").joinpath(*parts)))


@dataclass(frozen=True)
class DH:
    """Standard Denavit-Hartenberg parameters, one entry per joint."""

    a: tuple[float, ...]
    d: tuple[float, ...]
    alpha: tuple[float, ...]


@dataclass(frozen=True)
class RobotModel:
    """A serial arm: kinematics, limits and masses.

    ``q_lower``/``q_upper`` are the controller's position limits.
    ``acc_max`` is the joint acceleration used for time scaling (a planning
    choice, see the README).
    """

    name: str
    dh: DH
    joint_names: tuple[str, ...]
    link_names: tuple[str, ...]
    q_lower: tuple[float, ...]
    q_upper: tuple[float, ...]
    vel_max: tuple[float, ...]
    acc_max: tuple[float, ...]
    effort_max: tuple[float, ...]
    link_masses: tuple[float, ...]
    urdf: str  # file name under robots/

    @property
    def dof(self) -> int:
        return len(self.joint_names)

    @property
    def urdf_path(self) -> Path:
        return data_path(*self.urdf.split("/"))

    def within_limits(self, q: np.ndarray, tol: float = 1e-9) -> bool:
        q = np.asarray(q, dtype=float)
        return bool(np.all(q >= np.asarray(self.q_lower) - tol) and np.all(q <= np.asarray(self.q_upper) + tol))


@dataclass(frozen=True)
class GripperModel:
    """A parallel-jaw gripper mounted on the flange.

    ``stroke`` is the distance between the finger pads from fully closed to
    fully open (the opening ranges over [0, stroke]).  ``grip_force`` is the
    maximum the real gripper applies; ``sim_grip_force`` is what the
    simulated one squeezes with by default, because PyBullet's stiff contacts
    jitter at the full force on blocks of a few hundred grams.  ``tcp_offset`` is the
    TCP's distance from the flange along the flange's z axis: the TCP lies
    between the finger pads, at the middle of their height.
    """

    name: str
    stroke: float
    grip_force: float
    mass: float
    tcp_offset: float
    finger_pad_height: float
    finger_speed: float
    urdf: str
    sim_grip_force: float = 60.0  # default squeeze in PyBullet (see README)

    @property
    def urdf_path(self) -> Path:
        return data_path(*self.urdf.split("/"))

    @property
    def T_flange_tcp(self) -> np.ndarray:
        T = np.eye(4)
        T[2, 3] = self.tcp_offset
        return T


_TWO_PI = 2.0 * math.pi

UR10 = RobotModel(
    name="ur10",
    dh=DH(
        a=(0.0, -0.612, -0.5723, 0.0, 0.0, 0.0),
        d=(0.1273, 0.0, 0.0, 0.163941, 0.1157, 0.0922),
        alpha=(math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0),
    ),
    joint_names=(
        "shoulder_pan_joint",
        "shoulder_lift_joint",
        "elbow_joint",
        "wrist_1_joint",
        "wrist_2_joint",
        "wrist_3_joint",
    ),
    link_names=("shoulder_link", "upper_arm_link", "forearm_link", "wrist_1_link", "wrist_2_link", "wrist_3_link"),
    q_lower=(-_TWO_PI,) * 6,
    q_upper=(_TWO_PI,) * 6,
    vel_max=(2.094, 2.094, 3.14, 3.14, 3.14, 3.14),
    acc_max=(3.0, 3.0, 3.0, 3.0, 3.0, 3.0),
    effort_max=(330.0, 330.0, 150.0, 56.0, 56.0, 56.0),
    link_masses=(7.1, 12.7, 4.27, 2.0, 2.0, 0.365),
    urdf="ur10/ur10.urdf",
)

RH_P12_RN = GripperModel(
    name="rh_p12_rn",
    stroke=0.106,
    grip_force=170.0,
    mass=0.5,
    tcp_offset=0.160,
    finger_pad_height=0.04,
    finger_speed=0.2,
    urdf="grippers/rh_p12_rn.urdf",
)

SCHUNK_EGH = GripperModel(
    name="schunk_egh",
    stroke=0.080,
    grip_force=100.0,
    mass=0.6,
    tcp_offset=0.150,
    finger_pad_height=0.03,
    finger_speed=0.1,
    urdf="grippers/schunk_egh.urdf",
)

ROBOTS: dict[str, RobotModel] = {UR10.name: UR10}
GRIPPERS: dict[str, GripperModel] = {RH_P12_RN.name: RH_P12_RN, SCHUNK_EGH.name: SCHUNK_EGH}
