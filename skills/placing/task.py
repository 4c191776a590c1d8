"""The placing task of the paper (section III-A): rates, episode length, the task area,
tolerances of success, and the simulation constants the environment is built with.

Frames: world = robot base frame, z up, the place-table top at z = 0.  Units: metres,
radians, seconds.
"""

from __future__ import annotations

import math

CONTROL_HZ = 20
PHYSICS_HZ = 240
SUBSTEPS = PHYSICS_HZ // CONTROL_HZ
DT = 1.0 / CONTROL_HZ
MAX_STEPS = 60
"""Episode length T (steps): 3 s at 20 Hz."""

TEST_SEED_START = 1_000_000
"""First seed of the held-out test episodes; training draws seeds below it."""

AREA_CENTER = (0.7, 0.0)
"""Centre (m, world x y) of the square the base block is placed in."""
AREA_SIZE = 0.6
"""Side (m) of that square."""
SPAWN_HEIGHT = 0.3
"""Height (m) of the held block's spawn cube centre above the square's centre."""
SPAWN_CUBE = 0.02
"""Side (m) of the cube the held block's centre spawns in."""
SPAWN_TILT = math.radians(5.0)
"""Bound (rad) of the Euler angles that perturb the held block's start orientation."""

Q_REF = (math.pi, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0)
"""Reference arm configuration (rad): elbow up, TCP pointing down over the table (+x)."""

RELEASE_DISTANCE = 0.01
"""A block is released when a finger is farther than this (m) from it."""
MAX_GRIPPER_DISTANCE = 0.1
"""The episode ends when the TCP is farther than this (m) from the held block's centre."""

SUCCESS_POS_TOL = 0.005
SUCCESS_ROT_TOL = math.radians(3.0)
SUCCESS_BASE_TOL = 0.002
"""Success: released, centre within 5 mm and 3 deg of the target, base block moved < 2 mm."""
MAX_PEAK_FORCE = 30.0
"""Success also needs the peak normal force (N) the held block (or the gripper) put on the base
block and on the table no greater than this (``max_peak_force`` of the env)."""

TABLE_CENTER = (0.7, 0.0, -0.025)
TABLE_HALF = (0.6, 0.6, 0.025)
"""The place table: a 1.2 m square slab, its top at z = 0, centred 0.7 m in front of the robot."""
FLOOR_CENTER = (0.0, 0.0, -0.75)
FLOOR_HALF = (5.0, 5.0, 0.05)
"""A floor 0.7 m below the table top, to catch what falls off it."""

BLOCK_FRICTION = 0.6
"""Lateral friction coefficient of the blocks and the table (PyBullet multiplies pairs)."""

SOLVER_ITERATIONS = {"rect": 10, "sl": 20}
"""PyBullet solver iterations per block type by default: with fewer, a finger
pressing on the SL block sinks into it by millimetres (measured: 3-6 mm at 10,
< 0.5 mm at 20); the rect block holds at 10 (< 1 mm)."""

ARM_POSITION_GAIN = 0.1
"""Gain of the arm's joint servo on the integrated velocity command (PyBullet units)."""
MAX_TRACKING_LAG = 0.05
"""Bound (rad) of the integrated command's lead over the measured joint angle (anti wind-up)."""

PARK_SWEEPS = 10
"""Collision-detection passes at reset with the arm clear of everything: Bullet's
broadphase drops stale pairs a fraction at a time."""

FINGER_MASS = 0.5
"""Mass (kg) given to each finger link (the URDF's 50 g): it stands for the gripper
drive's inertia and keeps a finger that loses the block from shooting off."""

FINGER_CONTACT = 0.001
"""A finger closer than this (m) to the held block pushes with the grip force."""

SETTLE_SUBSTEPS = 12
"""Physics steps run at reset, arm held, so the grip and the base block settle."""


def held_out_seeds(n: int, start: int = TEST_SEED_START) -> range:
    """Seeds of the first ``n`` held-out test episodes."""
    return range(start, start + n)
