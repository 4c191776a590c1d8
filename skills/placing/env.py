"""The placing task of the paper (section III) as a gymnasium environment.

A UR10 with an RH-P12-RN gripper holds a block 0.3 m above the place table and
must set it on a block already lying there, in a target configuration drawn
from :func:`skills.placing.targets.target_configs`, without moving that block.
Registered as ``tamp/PlaceBlock-v0`` (``import skills`` registers it)::

    env = gymnasium.make("tamp/PlaceBlock-v0", block="rect")

Task (III-A): the base block lies at a uniform position in a 0.6 m square
centred 0.7 m in front of the robot, with a uniform yaw; the held block spawns
uniformly in a 2 cm cube 0.3 m above the square's centre, its orientation the
target's perturbed by Euler angles uniform in +-5 deg; the grasp is sampled
along the block's ridge and up axis (:data:`skills.placing.targets.GRASPS`;
a hooked target's own, ``TargetConfig.grasp``).  The option
``targets`` picks the family drawn from (``"resting"``, the default;
``"hooked"``: the SL column hook of a build; ``"all"``); a hooked episode's
structure-aware options for a hand-written controller are
:attr:`PlaceBlockEnv.task_options`.
The arm starts at the inverse-kinematics solution nearest :data:`Q_REF` that
puts the TCP at that grasp (of the two equivalent gripper turns), the fingers
closed on the block; 12 physics steps with the grip force ramped up let the
contacts settle before the first observation.

Control (III-A, III-B): 20 Hz, 12 physics steps at 240 Hz each; an episode
lasts at most 60 steps (3 s) and ends early when the TCP is more than 0.1 m
from the held block's centre.  Both endings are terminal states
(``terminated=True``): the time step is part of the observation and the final
cost is charged there, so nothing is to be bootstrapped past it.

Action (``action_space="joint"``, the paper's): 7 numbers; the first 6 in
[-1, 1] are the arm's target joint velocities as fractions of
``max_joint_velocity`` (rad/s), the 7th in [0, 1] is the gripper's target
closure (1 closed, 0 open).  The arm follows the velocity command like a UR's
``speedj``: joint velocities change by at most ``max_joint_acceleration``
(rad/s^2) and a position servo tracks their integral at every physics step.
The gripper is a position servo limited to ``grip_force`` (N) and its finger
speed: a finger pressing on the block pushes with ``grip_force``.
``action_space="cartesian"`` reads the first 6 as the TCP's linear (fractions
of ``max_tcp_speed``, m/s) and angular (fractions of ``max_tcp_rate``, rad/s)
velocity in the world frame, turned into joint velocities through the
Jacobian.  ``residual=True`` adds the action's first 6 entries, times
``residual_scale``, to :class:`skills.placing.scripted.ScriptedPlacer`'s (or to those
of the controller set as :attr:`PlaceBlockEnv.residual_base`); the gripper
command is the base controller's (the 7th entry is ignored, unless
``residual_release``).  ``residual_base`` picks that controller:
``"scripted"`` (:class:`skills.placing.scripted.ScriptedPlacer`, the
default) or ``"guarded"`` (:class:`skills.placing.guarded.GuardedPlacer`;
needs ``wrench_obs``).  ``residual_release=True`` (guarded base only) gives
the policy a say on letting go through its 7th entry: below
:data:`RELEASE_BELOW` (0.1) it lets go at once (heard only during the guarded
descent, within ``guard_height`` of the believed target), above
:data:`VETO_ABOVE` (0.9) it vetoes letting go this step (not at the time
limit), between (0.5 is a zero-initialised actor's output) the base decides.
``residual_lift`` (m; 0: off; needs ``residual_release``): the guarded base backs a
block off this far before letting go on felt contact (its ``release_lift``)
only where the policy's 7th entry is at least :data:`LIFT_FROM` (0.5) in that
step, so the policy decides per placement whether the block is let go on
its seat or just clear of it.
``prev_action_obs=True`` appends the policy's previous action to the
observation (:data:`skills.placing.spaces.OBS_LAYOUT_RESIDUAL` with the
wrench).  ``residual_gate=(inner, outer)``
(m) fades the residual out near the target: it is multiplied by
``clip((d - inner) / (outer - inner), 0, 1)``, ``d`` the observed distance
of the held block's centre from its target, so that within ``inner`` the
scripted controller alone lands and releases the block.  A feedback
controller with gain ``k`` and a constant added velocity ``b`` settles
``b / k`` off its goal (8 mm for the full residual range at the script's
gain): without the gate a learned residual's small bias became millimetres
of placing error.

Observation: a flat float32 vector laid out by :data:`OBS_LAYOUT` (decode it
with ``OBS_LAYOUT.decode(obs)``); orientations are the first two columns of
the rotation matrix, joint angles their sine and cosine.  ``obs_noise`` adds
Gaussian noise to the sensed entries (not to the targets nor the time).

Uncertainty (issue 12): ``uncertainty`` (a preset name ``none`` |
``cell`` | ``cell_camera``, a dict of fields, or an
:class:`skills.placing.uncertainty.Uncertainty`; default ``none``) is drawn
per episode from the episode seed: it corrupts what the controller
observes (table height, in-hand error, pose-estimate bias, noise), delays
the actions by its latency and scales the blocks' friction and masses.
Cost, ``pos_err`` and success always use the true poses.  With ``none``
nothing is drawn and every rollout is bit for bit the env's before the
option existed.

State estimate: ``estimator="kalman"`` replaces the observed TCP, held and
base positions by their estimates from :class:`skills.placing.estimate.PoseFilter`
(the previous estimate moved by the observed velocity over the step, blended
with the new noisy reading); every controller, a residual policy's base
controller included, reads them.  The default ``"none"`` gives the readings.

Wrist wrench: every step ``info["wrench"]`` holds the force (N) and torque
(N m, about the flange origin) the tool's load puts on the flange, world
axes, averaged over the control step's physics steps, the tool's own weight
tared (at rest: the held block's weight, z < 0; a contact from below makes
z rise), plus white noise of std ``wrench_force_noise`` (N, default 1; 3.6
for a CB3-like sensor) and ``wrench_torque_noise`` (N m, default 0.05)
from the episode seed's own stream.  It is computed from the contacts'
normal forces and the held block's weight and inertia (see
:meth:`PlaceBlockEnv._end_sensing` and :func:`tool_links` for why not
PyBullet's joint sensor).  ``wrench_obs=True`` appends it to the
observation (:data:`skills.placing.spaces.OBS_LAYOUT_WRENCH`, 90 entries);
the default layout (84) is unchanged, so policies trained without it keep
working.

Base cost: ``base_cost=w`` (default 0: off) adds ``w * min(base_disp / SUCCESS_BASE_TOL, 1)`` to the
final cost (``phi_f``, so the last reward), ``base_disp`` the true distance the base block was moved.
Not in the paper's cost: there the base never moves.  In a cell it does, and a base moved 2 mm fails
the placement however well the held block sits.

Contact forces: every episode records the peak (over physics steps) summed
normal force that the held block and the robot put on the base block
(``info["peak_force_base_n"]``) and on anything else, the table
(``info["peak_force_table_n"]``), and their maximum ``info["peak_force_n"]``;
success also needs it no greater than ``max_peak_force`` (N, default 30).
``contact_stiffness`` (N/m; default None: PyBullet's contacts, as before)
makes the blocks' and the table's contacts that stiff, critically damped
for a block's mass.

Reward = -cost (III-B): ``-phi_i / T`` every step (``T`` = 60) and
``-phi_f`` at the final step; see :class:`CostParams` and the ``phi_*``
functions.  ``info`` carries every cost term and the placement errors
(``pos_err`` m, ``rot_err`` rad, ``base_disp`` m, ``released``, ``is_success``).

Seeds: ``reset(seed=s)`` builds episode ``s`` exactly (scene, grasp, start
configuration, noise).  ``reset()`` without a seed draws the episode from
``range(train_structures)``.  The held-out test set is :func:`held_out_seeds`
(from 1,000,000 on), never drawn in training.  A rollout is bit-for-bit the
same for the same calls on a new env.  Between episodes PyBullet keeps some
solver state in the robot that no API call resets, so in a long-lived env the
same seed's rollout can differ at solver precision (seen with the sl block;
contact events can grow that into a different outcome); ``exact_reset=True``
rebuilds the simulation at every reset (about 10 ms) for bit-for-bit
repeatable episodes whatever came before.

Simulation choices beyond the paper (each a module constant): the place table
is a finite slab and a floor catches what falls off it; blocks and table have
friction 0.6; each finger link weighs :data:`FINGER_MASS` to stand for the
gripper drive's inertia; :data:`SOLVER_ITERATIONS` per block type.

Frames: world = robot base frame, z up, the table top at z = 0.  Units:
metres, radians, seconds.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, cast

import gymnasium
import numpy as np
import pybullet as p
from gymnasium import spaces

from robots.assembly import RobotHandle, load_robot
from robots.kinematics import ik_tcp
from skills.placing.config import PlaceEnvConfig
from skills.placing.control import tcp_jacobian, twist_to_joint_velocity
from skills.placing.cost import CostParams, phi_acc, phi_pose, phi_vel
from skills.placing.estimate import PoseFilter
from skills.placing.guarded import NO_SAY, RELEASE_NOW, VETO_RELEASE, GuardedPlacer
from skills.placing.scripted import ScriptedPlacer
from skills.placing.spaces import ACTION_HIGH, ACTION_LOW, OBS_LAYOUT, ObsLayout, layout_of, rot6
from skills.placing.structure import options_among, release_options
from skills.placing.targets import GRASPS, TargetConfig, block_type, collision_boxes, target_configs
from skills.placing.task import (
    AREA_CENTER,
    AREA_SIZE,
    ARM_POSITION_GAIN,
    BLOCK_FRICTION,
    CONTROL_HZ,
    DT,
    FINGER_CONTACT,
    FINGER_MASS,
    FLOOR_CENTER,
    FLOOR_HALF,
    MAX_GRIPPER_DISTANCE,
    MAX_STEPS,
    MAX_TRACKING_LAG,
    PARK_SWEEPS,
    PHYSICS_HZ,
    Q_REF,
    RELEASE_DISTANCE,
    SETTLE_SUBSTEPS,
    SOLVER_ITERATIONS,
    SPAWN_CUBE,
    SPAWN_HEIGHT,
    SPAWN_TILT,
    SUBSTEPS,
    SUCCESS_BASE_TOL,
    SUCCESS_POS_TOL,
    SUCCESS_ROT_TOL,
    TABLE_CENTER,
    TABLE_HALF,
    TEST_SEED_START,
)
from skills.placing.uncertainty import Uncertainty, UncertaintyDraw
from tamp.blocks import BlockType
from tamp.errors import PlanningError, did_you_mean
from tamp.geometry import quat_xyzw_from_matrix

GRAVITY = 9.81
"""Gravity (m/s^2), along -z of the world."""
_WRENCH_STREAM = 0xF7_12
"""Mixed into the episode seed for the wrist sensor's noise (its own stream: the observation's is untouched)."""


@dataclass
class _Episode:
    seed: int
    config: TargetConfig
    T_base: np.ndarray
    T_held_target: np.ndarray
    T_spawn: np.ndarray
    grasp: np.ndarray  # T_block_tcp at the start
    q0: np.ndarray
    width: float  # between the faces the fingers squeeze


class PlaceBlockEnv(gymnasium.Env):
    """Place a held block on a base block (paper, section III); see the module docstring.

    Keyword options (all JSON-able, see :class:`PlaceEnvConfig`; every default
    is the paper's choice or off): ``block`` ("rect" | "sl"),
    ``action_space`` ("joint" | "cartesian"), ``residual`` (bool),
    ``residual_scale`` and ``residual_gate`` ((inner, outer) m or None),
    ``obs_noise`` (std of Gaussian noise on the sensed
    entries, in their units), ``max_joint_velocity`` (rad/s),
    ``max_joint_acceleration`` (rad/s^2), ``max_tcp_speed`` (m/s),
    ``max_tcp_rate`` (rad/s), ``grip_force`` (N), ``configurations`` (names of
    the target configurations to draw from, of any family; all of ``targets`` by
    default), ``targets`` (the family drawn from: ``"resting"``, the default and
    every figure before 2026-12-25, ``"hooked"`` (SL: leaning on the base block's
    side, as the second block of every SL column of a build) or ``"all"``;
    :func:`skills.placing.targets.target_configs`),
    ``train_structures`` (how many distinct episodes ``reset()`` draws from;
    the paper trained on 10,000), ``solver_iterations`` (PyBullet; default
    :data:`SOLVER_ITERATIONS`), ``exact_reset`` (rebuild the simulation at
    every reset), ``cost`` (:class:`CostParams` or a dict of its fields),
    ``uncertainty`` (preset name, dict or :class:`Uncertainty`),
    ``wrench_obs`` (append the wrist wrench to the observation),
    ``wrench_force_noise`` (N) and ``wrench_torque_noise`` (N m),
    ``contact_stiffness`` (N/m or None), ``max_peak_force`` (N).
    ``render_mode="rgb_array"`` renders with PyBullet's software renderer.
    Raises ValueError (KeyError for the block type) naming a bad option.

    ``info`` (every step and at reset): ``episode_seed``, ``target`` (the
    configuration's name), ``step``; the held block's ``pos_err`` (m, centre
    to target centre) and ``rot_err`` (rad), the base block's ``base_disp``
    (m) and ``base_rot_err`` (rad) from where it started; ``released``
    (a finger > 1 cm from the held block), ``is_success`` (released, within
    5 mm and 3 deg, base moved < 2 mm; meaningful at the end); the cost
    terms ``phi_pose``, ``phi_rel``, ``phi_acc``, ``cost_intermediate``
    (phi_i), ``cost_final`` (phi_f, non-zero at the last step only); and why
    the episode ended, ``too_far`` or ``time_limit``; ``wrench`` (6,: N,
    N m, world axes, see the module docstring), ``peak_force_n``,
    ``peak_force_base_n``, ``peak_force_table_n`` (N, peaks so far).
    ``is_success`` also needs ``peak_force_n <= max_peak_force``.
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": CONTROL_HZ}

    def __init__(
        self,
        *,
        block: str = "rect",
        action_space: str = "joint",
        residual: bool = False,
        residual_scale: float = 1.0,
        residual_gate: Sequence[float] | None = None,
        residual_base: str = "scripted",
        residual_release: bool = False,
        residual_lift: float = 0.0,
        prev_action_obs: bool = False,
        obs_noise: float = 0.0,
        max_joint_velocity: float = 1.0,
        max_joint_acceleration: float = 10.0,
        max_tcp_speed: float = 0.5,
        max_tcp_rate: float = 1.0,
        grip_force: float = 60.0,
        configurations: Sequence[str] | None = None,
        targets: str = "resting",
        train_structures: int = TEST_SEED_START,
        solver_iterations: int | None = None,
        exact_reset: bool = False,
        cost: CostParams | Mapping[str, float] | None = None,
        uncertainty: Uncertainty | str | Mapping[str, Any] | None = "none",
        wrench_obs: bool = False,
        wrench_force_noise: float = 1.0,
        wrench_torque_noise: float = 0.05,
        contact_stiffness: float | None = None,
        max_peak_force: float = PlaceEnvConfig.max_peak_force,
        estimator: str = "none",
        base_cost: float = 0.0,
        render_mode: str | None = None,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self.config = PlaceEnvConfig(
            block=block,
            action_space=action_space,
            residual=bool(residual),
            residual_scale=float(residual_scale),
            residual_gate=None
            if residual_gate is None
            else cast("tuple[float, float]", tuple(float(x) for x in residual_gate)),
            residual_base=str(residual_base),
            residual_release=bool(residual_release),
            residual_lift=float(residual_lift),
            prev_action_obs=bool(prev_action_obs),
            obs_noise=float(obs_noise),
            max_joint_velocity=float(max_joint_velocity),
            max_joint_acceleration=float(max_joint_acceleration),
            max_tcp_speed=float(max_tcp_speed),
            max_tcp_rate=float(max_tcp_rate),
            grip_force=float(grip_force),
            configurations=tuple(configurations) if configurations is not None else None,
            targets=str(targets),
            train_structures=int(train_structures),
            solver_iterations=None if solver_iterations is None else int(solver_iterations),
            exact_reset=bool(exact_reset),
            cost=cost if isinstance(cost, CostParams) else CostParams(**(cost or {})),
            uncertainty=Uncertainty.parse(uncertainty).to_json(),
            wrench_obs=bool(wrench_obs),
            wrench_force_noise=float(wrench_force_noise),
            wrench_torque_noise=float(wrench_torque_noise),
            contact_stiffness=None if contact_stiffness is None else float(contact_stiffness),
            max_peak_force=float(max_peak_force),
            estimator=str(estimator),
            base_cost=float(base_cost),
        )
        cfg = self.config
        self.uncertainty: Uncertainty = cfg.uncertainty_model
        self.obs_layout: ObsLayout = layout_of(wrench=cfg.wrench_obs, prev_action=cfg.prev_action_obs)
        self._noise_std: np.ndarray | None = None  # the episode's (_begin_sensing)
        self._estimator = PoseFilter(self.obs_layout) if cfg.estimator == "kalman" else None
        self._draw: UncertaintyDraw | None = None
        self.block_type = block_type(cfg.block)
        self.grasp_region = GRASPS[cfg.block]
        names = cfg.configurations
        self.targets: tuple[TargetConfig, ...] = (
            target_configs(cfg.block, cfg.targets)
            if names is None
            else tuple(c for c in target_configs(cfg.block, "all") if c.name in names)
        )
        self._task_options: dict[str, Any] = {}

        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(self.obs_layout.size,), dtype=np.float32)
        self.action_space = spaces.Box(
            np.array(ACTION_LOW, dtype=np.float32), np.array(ACTION_HIGH, dtype=np.float32), dtype=np.float32
        )

        self._client = p.connect(p.DIRECT)
        self._build_world()
        self._scripted: Any = None
        self._own_base: Any = None  # the env's own residual base, before its episode's task options
        if cfg.residual:
            base = GuardedPlacer if cfg.residual_base == "guarded" else ScriptedPlacer
            self._scripted = self._own_base = base.for_config(cfg)
        self._prev_action = np.zeros(7)
        self._ep: _Episode | None = None
        self._attached: tuple[Any, ...] | None = None
        self._t = 0
        self._done = True
        self._restore: list[tuple[int, int, dict[str, Any]]] = []
        self._attach_restore: list[tuple[int, int, dict[str, Any]]] = []
        self._begin_sensing(0, None)
        self._wrench = np.zeros(6)

    # -- world ----------------------------------------------------------------
    def _build_world(self) -> None:
        c = self._client
        cfg = self.config
        p.setGravity(0.0, 0.0, -9.81, physicsClientId=c)
        p.setPhysicsEngineParameter(
            fixedTimeStep=1.0 / PHYSICS_HZ,
            numSubSteps=0,
            numSolverIterations=cfg.solver_iterations or SOLVER_ITERATIONS[cfg.block],
            deterministicOverlappingPairs=1,
            physicsClientId=c,
        )
        # Finite boxes, not planes: a plane's infinite bounding box would keep a
        # contact manifold with every block alive across episodes.
        statics = []
        for centre, half in ((TABLE_CENTER, TABLE_HALF), (FLOOR_CENTER, FLOOR_HALF)):
            shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=c)
            body = p.createMultiBody(0.0, shape, basePosition=centre, physicsClientId=c)
            p.changeDynamics(body, -1, lateralFriction=BLOCK_FRICTION, physicsClientId=c)
            statics.append(body)
        self._table = statics[0]
        if cfg.contact_stiffness is not None:
            k = cfg.contact_stiffness
            p.changeDynamics(self._table, -1, contactStiffness=k, contactDamping=_damping(k, self.block_type.mass),
                             physicsClientId=c)  # fmt: skip
        self.robot: RobotHandle = load_robot(c)
        r = self.robot
        # A multibody that moves little for 2 s falls asleep in Bullet, and its
        # sleep timer would carry from one episode into the next.
        p.changeDynamics(r.body, -1, activationState=p.ACTIVATION_STATE_DISABLE_SLEEPING, physicsClientId=c)
        _tune_fingers(c, r)
        bt = self.block_type
        # One collision shape for both blocks, made once; the bodies are made
        # anew every episode (see _make_blocks).
        boxes = collision_boxes(self.config.block)
        col = p.createCollisionShapeArray(
            [p.GEOM_BOX] * len(boxes),
            halfExtents=[list(h) for _, h in boxes],
            collisionFramePositions=[list(ctr) for ctr, _ in boxes],
            physicsClientId=c,
        )
        vis = [-1, -1]
        if self.render_mode is not None:
            vis = [
                p.createVisualShapeArray(
                    [p.GEOM_BOX] * len(boxes),
                    halfExtents=[list(h) for _, h in boxes],
                    visualFramePositions=[list(ctr) for ctr, _ in boxes],
                    rgbaColors=[rgba] * len(boxes),
                    physicsClientId=c,
                )
                for rgba in ((0.8, 0.2, 0.2, 1.0), (0.2, 0.35, 0.85, 1.0))
            ]
        self._block_shapes = (col, vis)
        self._base = self._held = -1
        self._virtual_base: np.ndarray | None = None
        self._com = self._com_base = np.asarray(bt.com, dtype=float)
        self._width = self.grasp_region.width
        self._bind_blocks(bt)
        self._bind_robot(r)

    def _bind_blocks(self, bt: BlockType) -> None:
        self._vertices = bt.bbox_vertices()
        self._v_moment_diag = np.mean(self._vertices**2, axis=0)

    def _bind_robot(self, r: RobotHandle) -> None:
        """Cache the robot's indices and limits used at every step."""
        self.robot = r
        self._arm = list(r.arm_joints)
        self._joints = list(r.arm_joints) + list(r.finger_joints)
        self._fingers = tuple(r.finger_joints)
        self._tcp_link = r.tcp_link
        self._effort = list(r.robot.effort_max)
        self._kp = [ARM_POSITION_GAIN] * 6
        self._kd = [1.0] * 6
        self._vel_cap = np.minimum(np.asarray(r.robot.vel_max), self.config.max_joint_velocity)
        self._stroke = r.gripper.stroke
        # Largest velocity change (rad/s) from the last command at each physics step of a control step.
        self._dv_ramp = np.arange(1, SUBSTEPS + 1)[:, None] * (DT / SUBSTEPS) * self.config.max_joint_acceleration
        self._tcp_offset = r.gripper.tcp_offset
        self._T_flange_tcp = r.gripper.T_flange_tcp
        self._tool_set = frozenset(tool_links(self._client, r))

    def _make_blocks(self, T_base: np.ndarray, T_held: np.ndarray) -> None:
        """Replace both block bodies by new ones at the given block-frame poses.

        Removing the bodies is the one way to drop every contact manifold and
        broadphase pair they had: kept, those would carry warm-start impulses
        and an order of constraints from one episode into the next and make
        an episode depend on the ones before it.  The bodies are what
        :meth:`tamp.blocks.BlockType.create_body` makes (same shape, mass,
        centre of mass, inertia), from a collision shape made once.
        """
        c, bt = self._client, self.block_type
        col, vis = self._block_shapes
        for b in (self._held, self._base):
            if b >= 0:
                p.removeBody(b, physicsClientId=c)
        # Let the broadphase drop the robot's stale pairs too (a fraction of
        # the pairs per pass) while nothing is near the arm.
        self.robot.set_arm(np.array(Q_REF))
        for _ in range(PARK_SWEEPS):
            p.performCollisionDetection(physicsClientId=c)
        bodies = []
        for T, v in ((T_base, vis[0]), (T_held, vis[1])):
            # createMultiBody takes the block (link) frame; the inertial frame
            # sits at com in it (tamp.blocks.BlockType.create_body does the same).
            b = p.createMultiBody(
                baseMass=bt.mass,
                baseCollisionShapeIndex=col,
                baseVisualShapeIndex=v,
                basePosition=list(T[:3, 3]),
                baseOrientation=list(quat_xyzw_from_matrix(T[:3, :3])),
                baseInertialFramePosition=list(bt.com),
                physicsClientId=c,
            )
            p.changeDynamics(
                b, -1, localInertiaDiagonal=[bt.inertia[i][i] for i in range(3)], lateralFriction=BLOCK_FRICTION,
                activationState=p.ACTIVATION_STATE_DISABLE_SLEEPING, physicsClientId=c,
            )  # fmt: skip
            if self.config.contact_stiffness is not None:
                k = self.config.contact_stiffness
                p.changeDynamics(b, -1, contactStiffness=k, contactDamping=_damping(k, bt.mass), physicsClientId=c)
            bodies.append(b)
        self._base, self._held = bodies

    def _set_block(self, body: int, T: np.ndarray) -> None:
        # PyBullet poses a base by its centre-of-mass frame (block frame shifted by com).
        pos = T[:3, :3] @ self._com + T[:3, 3]
        p.resetBasePositionAndOrientation(body, pos, quat_xyzw_from_matrix(T[:3, :3]), physicsClientId=self._client)
        p.resetBaseVelocity(body, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), physicsClientId=self._client)

    def _block_state(self, body: int, com: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Block-frame origin (m), rotation, and that point's linear and angular velocity.

        ``com``: the centre of mass in the block frame (PyBullet reports the
        centre-of-mass frame).
        """
        c = self._client
        pos, orn = p.getBasePositionAndOrientation(body, physicsClientId=c)
        v, w = p.getBaseVelocity(body, physicsClientId=c)
        R = np.array(p.getMatrixFromQuaternion(orn)).reshape(3, 3)
        r = R @ com
        w = np.array(w)
        return np.array(pos) - r, R, np.array(v) - _cross(w, r), w

    # -- episodes ---------------------------------------------------------------
    def _sample_episode(self, seed: int, target: TargetConfig | None = None) -> _Episode:
        rng = np.random.default_rng(seed)
        bt = self.block_type
        cfg = self.targets[int(rng.integers(len(self.targets)))]
        cfg = target if target is not None else cfg
        grasp = cfg.grasp or self.grasp_region
        xy = np.array(AREA_CENTER) + rng.uniform(-AREA_SIZE / 2, AREA_SIZE / 2, size=2)
        T_base = _pose(np.array([xy[0], xy[1], bt.extents[2] / 2]), _rot_z(rng.uniform(-math.pi, math.pi)))
        T_target = T_base @ cfg.T_base_held
        spawn = np.array([*AREA_CENTER, SPAWN_HEIGHT]) + rng.uniform(-SPAWN_CUBE / 2, SPAWN_CUBE / 2, size=3)
        rpy = rng.uniform(-SPAWN_TILT, SPAWN_TILT, size=3)
        R_tilt = np.array(p.getMatrixFromQuaternion(p.getQuaternionFromEuler(rpy))).reshape(3, 3)
        T_spawn = _pose(spawn, R_tilt @ T_target[:3, :3])
        s = rng.uniform(*grasp.ridge_range)
        h = rng.uniform(*grasp.up_range)
        q_ref = np.array(Q_REF)
        sols = ik_tcp(T_spawn @ grasp.T_block_tcp(s, h), self._T_flange_tcp, seed=q_ref).solutions
        if not sols:
            raise PlanningError(f"episode {seed}: no arm configuration holds the block at its spawn pose")
        # The flipped grasp (gripper turned by pi about the TCP z axis) has
        # the same solutions with the last joint turned by pi.  Take the
        # configuration nearest the reference over both grasps.
        cands = []
        for q in sols:
            cands.append((q, False))
            qf = q.copy()
            qf[5] += -math.pi if qf[5] > q_ref[5] else math.pi
            cands.append((qf, True))
        q, flip = min(cands, key=lambda c: float(np.max(np.abs(c[0] - q_ref))))
        T_bt = grasp.T_block_tcp(s, h, flip=flip)
        return _Episode(seed, cfg, T_base, T_target, T_spawn, T_bt, q, grasp.width)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode; ``seed`` picks it exactly (see the module docstring).

        ``options`` may hold ``"target"``: the name of the configuration to use.
        """
        if self._attached is not None:
            raise RuntimeError("reset() on an attached env; call detach() first")
        super().reset(seed=seed)
        ep_seed = int(seed) if seed is not None else int(self.np_random.integers(self.config.train_structures))
        forced = None
        if options and "target" in options:
            name = options["target"]
            known = {c.name: c for c in target_configs(self.config.block, "all")}
            if name not in known:
                raise ValueError(f"unknown target configuration '{name}'{did_you_mean(name, known)}")
            forced = known[name]
        ep = self._sample_episode(ep_seed, forced)
        self._ep = ep
        self._task_options = self._options_for(ep)
        if self._own_base is not None:
            # The env's own residual base gets this target's options (a base set from outside keeps its own).
            self._scripted = self._own_base.for_task(self._task_options)
        self._reset_sim(ep)
        self._t = 0
        self._prev_action = np.zeros(7)
        self._done = False
        if self._scripted is not None and hasattr(self._scripted, "reset"):
            self._scripted.reset()
        obs = self._observe()
        info = self._info(self._phi_pose(self.config.cost), 0.0, 0.0, 0.0, 0.0)
        info["too_far"] = info["time_limit"] = False
        return obs, info

    def _reset_sim(self, ep: _Episode) -> None:
        if self.config.exact_reset:
            p.resetSimulation(physicsClientId=self._client)
            self._build_world()
        c, r = self._client, self.robot
        if self.config.exact_reset:
            self._restore = []  # the bodies are new
        self._undo_dynamics()
        draw = None if self.uncertainty.is_none else self.uncertainty.draw(ep.seed)
        # The in-hand error: the block truly sits in_hand_dz along its up axis from the planned grasp.
        T_spawn = ep.T_spawn if draw is None else ep.T_spawn @ _pose(np.array([0.0, 0.0, draw.in_hand_dz]), np.eye(3))
        self._make_blocks(ep.T_base, T_spawn)
        changed = self._perturb(draw, self._held, self._base, [(self._table, 1.0)])
        self._restore = [(b, link, kw) for b, link, kw in changed if b == self._table or b == r.body]
        self._begin_sensing(ep.seed, draw)
        r.set_arm(ep.q0)
        self._width = width = ep.width
        for j in self._fingers:
            p.resetJointState(r.body, j, width / 2, 0.0, physicsClientId=c)
        # The fingers touch the block: they squeeze from the first physics step.
        self._finger_force = [False, False]
        self._finger_dist = [0.0, 0.0]
        self._q_fingers = np.full(2, width / 2)
        self._closure_cmd = -1.0
        self._command_gripper(1.0)
        self._q_cmd = ep.q0.copy()
        self._qd_cmd = np.zeros(6)
        p.setJointMotorControlArray(
            r.body, self._arm, p.POSITION_CONTROL, targetPositions=list(ep.q0), targetVelocities=[0.0] * 6,
            forces=self._effort, positionGains=self._kp, velocityGains=self._kd, physicsClientId=c,
        )  # fmt: skip
        # Ramp the grip force up: all of it at once would push the fingers into
        # the block before the contact builds up its force.
        squeeze = self._squeeze()
        for k in range(1, SETTLE_SUBSTEPS + 1):
            squeeze(k / SETTLE_SUBSTEPS)
            p.stepSimulation(physicsClientId=c)
            self._sense()
        self._read_state()
        self._end_sensing(SETTLE_SUBSTEPS)
        self._prev_tcp_vel = (self._tcp_v.copy(), self._tcp_w.copy())

    # -- uncertainty and sensing -------------------------------------------------------
    def _perturb(
        self, draw: UncertaintyDraw | None, held: int, base: int, others: Sequence[tuple[int, float]]
    ) -> list[tuple[int, int, dict[str, Any]]]:
        """Scale the blocks' masses and every block contact's friction by ``draw``.

        Each block's mass and inertia get its factor (``others``: ``(body, mass
        factor)``, the table at 1 and, in a build, the other placed blocks); the
        friction factor is split as its square root over the held and base
        blocks, ``others`` and the fingers, so that every pair among them
        (PyBullet multiplies the two coefficients) gets the whole factor.
        Returns what was changed, as ``(body, link, original values)``, for
        :meth:`_undo_dynamics`.
        """
        saved: list[tuple[int, int, dict[str, Any]]] = []
        if draw is None:
            return saved
        c = self._client
        fk = math.sqrt(draw.friction)
        items = [(held, -1, draw.mass_held)] + ([(base, -1, draw.mass_base)] if base >= 0 else [])
        items += [(b, -1, float(m)) for b, m in others] + [(self.robot.body, j, 1.0) for j in self._fingers]
        for body, link, m in items:
            info = p.getDynamicsInfo(body, link, physicsClientId=c)
            new: dict[str, Any] = {}
            old: dict[str, Any] = {}
            if m != 1.0:
                old.update(mass=info[0], localInertiaDiagonal=list(info[2]))
                new.update(mass=info[0] * m, localInertiaDiagonal=[x * m for x in info[2]])
            if fk != 1.0:
                old["lateralFriction"] = info[1]
                new["lateralFriction"] = info[1] * fk
            if new:
                p.changeDynamics(body, link, physicsClientId=c, **new)
                saved.append((body, link, old))
        return saved

    def _undo_dynamics(self) -> None:
        """Put back what :meth:`_perturb` changed on bodies that outlive the episode."""
        for body, link, old in self._restore:
            p.changeDynamics(body, link, physicsClientId=self._client, **old)
        self._restore = []

    def _begin_sensing(self, seed: int, draw: UncertaintyDraw | None) -> None:
        """Start an episode's draw, latency queue, sensor noise streams and force peaks."""
        self._draw = draw
        # This cell's model: attached in a build under a cell, the env's own options name no cell but the
        # draw does (before 2026-12-24 such builds had the cell's errors without its sensing noise).
        model = draw.model if draw is not None else self.uncertainty
        self._noise_std = _noise_std(model)
        if self._estimator is not None:
            # Tuned to the sensors' noise figures of this cell (the model's, not the draw's errors).
            self._estimator.set_noise(model.obs_pos_noise, model.obs_noise)
            self._estimator.reset()
        self._wrench_rng = np.random.default_rng([int(seed) & 0xFFFF_FFFF_FFFF_FFFF, _WRENCH_STREAM])
        self._noise_rng = np.random.default_rng(draw.noise_seed) if draw is not None else None
        lat = model.latency_steps
        hold = np.array([0.0] * 6 + [1.0])  # no motion, gripper closed
        self._pending: deque[np.ndarray] | None = (
            deque([hold.copy() for _ in range(lat)]) if draw is not None and lat > 0 else None
        )
        self._peak_base = self._peak_other = 0.0
        self._ft_sum = np.zeros(6)
        self._ft_gripped = 0
        if self._held >= 0:
            c = self._client
            self._held_mass = p.getDynamicsInfo(self._held, -1, physicsClientId=c)[0]
            self._held_v = np.array(p.getBaseVelocity(self._held, physicsClientId=c)[0])

    def _sense(self) -> None:
        """After a physics step: add up the wrist's load, update the contact-force peaks.

        Wrist (see :meth:`_end_sensing`): the normal forces (N) of the held
        block's and the tool's contacts with everything else and their
        moments about the world origin, summed, and how many physics steps
        the held block touched the fingers.  Peaks: the summed normal force
        (N) of the held block's and the robot's contacts on the base block,
        and on anything else that is not the robot or the held block (the
        table; other blocks on a backend).
        """
        c, body, held, base, tool = self._client, self.robot.body, self._held, self._base, self._tool_set
        on_base = on_other = 0.0
        fx = fy = fz = mx = my = mz = 0.0
        gripped = False
        for a_body, other, pts in (
            (held, body, p.getContactPoints(bodyA=held, physicsClientId=c)),
            (body, held, p.getContactPoints(bodyA=body, physicsClientId=c)),
        ):
            for pt in pts:
                b = pt[2]
                if b == other:
                    gripped = True
                    continue
                if b == base:
                    on_base += pt[9]
                else:
                    on_other += pt[9]
                if a_body == body and pt[3] not in tool:
                    continue
                # The normal force on A (PyBullet's normal points from B towards A).
                fn, n = pt[9], pt[7]
                gx, gy, gz = fn * n[0], fn * n[1], fn * n[2]
                x, y, z = pt[5]
                fx += gx
                fy += gy
                fz += gz
                mx += y * gz - z * gy
                my += z * gx - x * gz
                mz += x * gy - y * gx
        acc = self._ft_sum
        acc[0] += fx
        acc[1] += fy
        acc[2] += fz
        acc[3] += mx
        acc[4] += my
        acc[5] += mz
        self._ft_gripped += gripped
        self._peak_base = max(self._peak_base, on_base)
        self._peak_other = max(self._peak_other, on_other)

    def _end_sensing(self, n: int) -> None:
        """The control step's wrist wrench from ``n`` summed physics steps.

        ``self._wrench``: force (N) and torque (N m, about the flange origin
        at the end of the step) that the tool's load exerts on it, world
        axes, averaged over the step: what a tared force/torque sensor at
        the flange reads, less the tool's own inertia.  The load is the
        held block while it touches the fingers (its weight and inertia,
        ``m (g - a)`` at its centre of mass, ``a`` its mean acceleration
        over the step, plus the normal forces of its contacts with anything
        but the robot) and the normal forces of the tool's own contacts.
        At rest it reads the held block's weight (z = -m g); a contact from
        below makes z rise.  Friction of those contacts is left out
        (PyBullet's reported friction directions were found to flip sign
        between pairs).  Plus the sensor noise (``wrench_force_noise`` N,
        ``wrench_torque_noise`` N m, white).
        """
        raw = self._ft_sum / n
        share = self._ft_gripped / n
        self._ft_sum = np.zeros(6)
        self._ft_gripped = 0
        c, body = self._client, self.robot.body
        o = np.array(p.getLinkState(body, self.robot.flange_link, computeForwardKinematics=1, physicsClientId=c)[4])
        F = raw[:3].copy()
        T = raw[3:] - _cross(o, F)
        v = np.array(p.getBaseVelocity(self._held, physicsClientId=c)[0])
        if share > 0:
            com = np.array(p.getBasePositionAndOrientation(self._held, physicsClientId=c)[0])
            load = self._held_mass * (np.array([0.0, 0.0, -GRAVITY]) - (v - self._held_v) / (n * DT / SUBSTEPS))
            F += share * load
            T += share * _cross(com - o, load)
        self._held_v = v
        noise = self._wrench_rng.standard_normal(6)
        noise[:3] *= self.config.wrench_force_noise
        noise[3:] *= self.config.wrench_torque_noise
        self._wrench = np.concatenate([F, T]) + noise

    # -- stepping -------------------------------------------------------------------
    def _joint_velocity(self, a: np.ndarray) -> np.ndarray:
        cfg = self.config
        if cfg.action_space == "joint":
            return cast("np.ndarray", np.clip(a[:6], -1.0, 1.0) * cfg.max_joint_velocity)
        twist = np.concatenate([a[:3] * cfg.max_tcp_speed, a[3:6] * cfg.max_tcp_rate])
        J = tcp_jacobian(self._q, self._tcp_offset)
        return twist_to_joint_velocity(J, twist, self._vel_cap)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Apply one 20 Hz action; returns (obs, reward, terminated, truncated, info)."""
        if self._done:
            raise RuntimeError("step() called on a finished episode; call reset() first")
        a = np.asarray(action, dtype=float).reshape(7)
        box = cast(spaces.Box, self.action_space)
        self._prev_action = np.clip(np.nan_to_num(a), box.low, box.high)
        if self._scripted is not None:
            if self.config.residual_release:
                # The policy's 7th entry, 0.5 meaning "no say": near 0 it lets go now, near 1 it
                # vetoes letting go this step; the base controller decides in between.
                u = float(self._prev_action[6])
                say = RELEASE_NOW if u < RELEASE_BELOW else VETO_RELEASE if u > VETO_ABOVE else NO_SAY
                if not isinstance(self._scripted, GuardedPlacer):
                    raise TypeError("residual_release needs a GuardedPlacer as the residual base")
                lift = u >= LIFT_FROM if self.config.residual_lift > 0 else None
                base = np.asarray(self._scripted.act(self._last_obs, release=say, lift=lift), dtype=float).reshape(7)
            else:
                base = np.asarray(self._scripted(self._last_obs), dtype=float).reshape(7)
            # The residual steers the arm; when to let go stays the base controller's call
            # (with residual_release, after the policy's say).
            a = np.append(base[:6] + self.residual_weight(self._last_obs) * a[:6], base[6])
        a = np.clip(np.nan_to_num(a), box.low, box.high)
        if self._pending is not None:
            # Actuation latency: what runs now was decided latency_steps control steps ago.
            self._pending.append(a)
            a = self._pending.popleft()
        qd = np.clip(self._joint_velocity(a), -self._vel_cap, self._vel_cap)
        self._apply(qd, float(a[6]))
        self._t += 1
        self._read_state()
        self._end_sensing(SUBSTEPS)
        return self._evaluate()

    @property
    def task_options(self) -> dict[str, Any]:
        """The structure-aware options of this episode's target for a hand-written controller
        (:meth:`skills.placing.scripted.ScriptedPlacer.for_task`): what a build's placing skill gives the same
        placement (:func:`skills.placing.structure.options_among`: hover above the base block's top, tight
        alignment, slow in, off the faces it ends up flush against, let go against a face it leans on).
        ``{}`` for a target that rests on the base block, which is every ``"resting"`` one."""
        return dict(self._task_options)

    def _options_for(self, ep: _Episode) -> dict[str, Any]:
        bt = self.block_type
        base = [part.transformed(ep.T_base) for part in bt.parts]
        opts = options_among(bt, ep.T_held_target, np.array([0.0, 0.0, -1.0]), base, 0.0)
        if not opts:
            return {}
        # Beside the base block: the careful release a build gives it (fingers open 8 mm a side, slow up
        # until their tips clear), not the full 106 mm stroke that would sweep it.
        return {**release_options(bt, ep.T_held_target, ep.config.grasp or self.grasp_region), **opts}

    @property
    def residual_base(self) -> Any:
        """The controller a residual action adds to (``None`` unless ``residual=True``).

        A :class:`skills.placing.scripted.ScriptedPlacer` for the env's options by
        default; :class:`skills.place.PlaceSkill` sets the one it configured
        for the structure around the target (grasp width, approach, release
        opening).  Anything called as ``controller(obs) -> action`` will do.
        """
        return self._scripted

    @residual_base.setter
    def residual_base(self, controller: Any) -> None:
        if not self.config.residual:
            raise ValueError("residual_base is only used with residual=True")
        self._scripted = controller
        self._own_base = None

    def residual_weight(self, obs: np.ndarray) -> float:
        """What the residual action is multiplied by for observation ``obs``.

        ``residual_scale``, faded to 0 within ``residual_gate[0]`` (m) of the
        held block's target (see the module docstring).
        """
        cfg = self.config
        if cfg.residual_gate is None:
            return cfg.residual_scale
        o = np.asarray(obs, dtype=float)
        d = float(np.linalg.norm(o[OBS_LAYOUT["held_pos"]] - o[OBS_LAYOUT["held_target_pos"]]))
        inner, outer = cfg.residual_gate
        return cfg.residual_scale * min(1.0, max(0.0, (d - inner) / (outer - inner)))

    def _apply(self, qd: np.ndarray, closure: float) -> None:
        c, body = self._client, self.robot.body
        self._command_gripper(closure)
        squeeze = self._squeeze()
        # Integrate the velocity command into a position ramp the joint servo
        # tracks at every physics step (like the UR's speedj): velocity motors
        # alone drift under the grip's contact forces.
        q0 = self._q + np.clip(self._q_cmd - self._q, -MAX_TRACKING_LAG, MAX_TRACKING_LAG)
        # Joint velocities move towards the command at most max_joint_acceleration.
        v = self._qd_cmd + np.clip(qd - self._qd_cmd, -self._dv_ramp, self._dv_ramp)
        q = q0 + np.cumsum(v, axis=0) * (DT / SUBSTEPS)
        arm, eff, kp, kd = self._arm, self._effort, self._kp, self._kd
        ctrl, mode, step = p.setJointMotorControlArray, p.POSITION_CONTROL, p.stepSimulation
        sense = self._sense
        for target, tv in zip(q.tolist(), v.tolist(), strict=False):
            ctrl(body, arm, mode, targetPositions=target, targetVelocities=tv, forces=eff,
                 positionGains=kp, velocityGains=kd, physicsClientId=c)  # fmt: skip
            squeeze()
            step(physicsClientId=c)
            sense()
        self._q_cmd = q[-1]
        self._qd_cmd = v[-1]

    def _command_gripper(self, closure: float) -> None:
        """Servo the fingers to the opening ``(1 - closure) * stroke``, force-limited.

        Like a current-limited gripper servo: in free motion the fingers are
        position-controlled (PyBullet's motor, at most ``finger_speed``); a
        finger that touches the held block (< 1 mm) and is told to close
        further pushes with ``grip_force`` instead.  PyBullet's position motor
        would hold a blocked finger by a velocity constraint that the contact
        fights, and the finger creeps into the block (mm per step at 10
        solver iterations); a plain force does not.
        """
        c, body = self._client, self.robot.body
        half = (1.0 - closure) * self._stroke / 2
        force = [
            d < FINGER_CONTACT and half < q - 5e-4 for d, q in zip(self._finger_dist, self._q_fingers, strict=False)
        ]
        if closure == self._closure_cmd and force == self._finger_force:
            return
        g = self.robot.gripper
        if 2 * half > sum(self._q_fingers) + 1e-3 and closure < self._closure_cmd:
            # Letting go: drop the grip's cached contacts (they can hold the fingers shut; see
            # RobotHandle.forget_finger_contacts).
            self.robot.forget_finger_contacts()
        for j, f in zip(self._fingers, force, strict=False):
            if f:
                p.setJointMotorControl2(body, j, p.VELOCITY_CONTROL, force=0.0, physicsClientId=c)
            else:
                p.setJointMotorControl2(
                    body, j, p.POSITION_CONTROL, targetPosition=half, force=self.config.grip_force,
                    maxVelocity=g.finger_speed, physicsClientId=c,
                )  # fmt: skip
        self._closure_cmd = closure
        self._finger_force = force

    def _squeeze(self) -> Callable[..., None]:
        """A per-physics-step callable applying the grip force to fingers in force mode.

        Called as ``squeeze()`` (full force) or ``squeeze(fraction)``.  A
        finger that closes faster than ``finger_speed`` (it lost the block)
        gets no force for that physics step.
        """
        joints = [j for j, f in zip(self._fingers, self._finger_force, strict=False) if f]
        if not joints:
            return _nothing
        c, body, force = self._client, self.robot.body, -self.config.grip_force
        v_max = self.robot.gripper.finger_speed
        ctrl, mode, states = p.setJointMotorControlArray, p.TORQUE_CONTROL, p.getJointStates

        def squeeze(fraction: float = 1.0) -> None:
            f = [force * fraction if s[1] > -v_max else 0.0 for s in states(body, joints, physicsClientId=c)]
            ctrl(body, joints, mode, forces=f, physicsClientId=c)

        return squeeze

    def _read_state(self) -> None:
        c, r = self._client, self.robot
        js = p.getJointStates(r.body, self._joints, physicsClientId=c)
        self._q = np.array([s[0] for s in js[:6]])
        self._qd = np.array([s[1] for s in js[:6]])
        self._opening = js[6][0] + js[7][0]
        self._opening_rate = js[6][1] + js[7][1]
        ls = p.getLinkState(
            r.body, self._tcp_link, computeLinkVelocity=1, computeForwardKinematics=1, physicsClientId=c
        )
        self._tcp_p = np.array(ls[4])
        self._tcp_R = np.array(p.getMatrixFromQuaternion(ls[5])).reshape(3, 3)
        self._tcp_v = np.array(ls[6])
        self._tcp_w = np.array(ls[7])
        self._held_s = self._block_state(self._held, self._com)
        if self._virtual_base is None:
            self._base_s = self._block_state(self._base, self._com_base)
        else:
            T, z = self._virtual_base, np.zeros(3)
            self._base_s = (T[:3, 3].copy(), T[:3, :3].copy(), z, z)
        self._q_fingers = np.array([js[6][0], js[7][0]])
        dist = []
        for f in self._fingers:
            pts = p.getClosestPoints(self._held, r.body, RELEASE_DISTANCE, -1, f, physicsClientId=c)
            dist.append(min(pt[8] for pt in pts) if pts else math.inf)
        self._finger_dist = dist
        self._released = max(dist) > RELEASE_DISTANCE

    def _evaluate(self) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        cp = self.config.cost
        ep = self._ep
        assert ep is not None
        hp, _, hv, hw = self._held_s
        # Intermediate cost (eq. 2), entering as its mean over T steps.
        f_rel = phi_vel(hv, hw, cp) if self._released else 0.0
        pv, pw = self._prev_tcp_vel
        f_acc = phi_acc(self._tcp_v - pv, self._tcp_w - pw, cp)
        self._prev_tcp_vel = (self._tcp_v, self._tcp_w)
        phi_i = cp.alpha_time + cp.alpha_rel * f_rel + cp.alpha_acc * f_acc
        too_far = float(np.linalg.norm(self._tcp_p - hp)) > MAX_GRIPPER_DISTANCE
        time_up = self._t >= MAX_STEPS
        terminated = too_far or time_up
        f_pose = self._phi_pose(cp)
        phi_f = cp.alpha_pose * f_pose if terminated else 0.0
        if terminated and self.config.base_cost > 0.0:
            phi_f += self.config.base_cost * min(self._base_disp() / SUCCESS_BASE_TOL, 1.0)
        reward = -phi_i / MAX_STEPS - phi_f
        self._done = terminated
        info = self._info(f_pose, f_rel, f_acc, phi_i, phi_f)
        info["too_far"] = too_far
        info["time_limit"] = time_up
        obs = self._observe()
        return obs, float(reward), terminated, False, info

    def _phi_pose(self, cp: CostParams) -> float:
        ep = self._ep
        assert ep is not None
        d_held = self._bbox_d2(self._held_s[0], self._held_s[1], ep.T_held_target)
        d_base = self._bbox_d2(self._base_s[0], self._base_s[1], ep.T_base)
        self._d2 = (d_held, d_base)
        return phi_pose(self._d2, cp)

    def _bbox_d2(self, pos: np.ndarray, R: np.ndarray, T_target: np.ndarray) -> float:
        # bbox_sq_error in closed form: the box is centred on the block frame,
        # so the vertices' mean is 0 and their second moment diag(e^2), e the
        # half extents: mean |dR v + dp|^2 = |dp|^2 + sum_j e_j^2 |dR[:, j]|^2.
        dR = R - T_target[:3, :3]
        dp = pos - T_target[:3, 3]
        return float(dp @ dp + (dR * dR).sum(axis=0) @ self._v_moment_diag)

    def _base_disp(self) -> float:
        """How far (m) the base block's true position is from where the episode put it."""
        assert self._ep is not None
        return float(np.linalg.norm(self._base_s[0] - self._ep.T_base[:3, 3]))

    def _info(self, f_pose: float, f_rel: float, f_acc: float, phi_i: float, phi_f: float) -> dict[str, Any]:
        ep = self._ep
        assert ep is not None
        hp, hR = self._held_s[0], self._held_s[1]
        bR = self._base_s[1]
        pos_err = float(np.linalg.norm(hp - ep.T_held_target[:3, 3]))
        rot_err = _angle(hR, ep.T_held_target[:3, :3])
        base_disp = self._base_disp()
        base_rot = _angle(bR, ep.T_base[:3, :3])
        peak = max(self._peak_base, self._peak_other)
        success = (
            self._released
            and pos_err < SUCCESS_POS_TOL
            and rot_err < SUCCESS_ROT_TOL
            and base_disp < SUCCESS_BASE_TOL
            and peak <= self.config.max_peak_force
        )
        return {
            "episode_seed": ep.seed,
            "target": ep.config.name,
            "step": self._t,
            "pos_err": pos_err,
            "rot_err": rot_err,
            "base_disp": base_disp,
            "base_rot_err": base_rot,
            "released": bool(self._released),
            "is_success": bool(success),
            "phi_pose": f_pose,
            "phi_rel": f_rel,
            "phi_acc": f_acc,
            "cost_intermediate": phi_i,
            "cost_final": phi_f,
            "wrench": self._wrench.copy(),
            "peak_force_n": peak,
            "peak_force_base_n": self._peak_base,
            "peak_force_table_n": self._peak_other,
        }

    def _observe(self) -> np.ndarray:
        ep = self._ep
        assert ep is not None
        hp, hR, hv, hw = self._held_s
        bp, bR, bv, bw = self._base_s
        T_ht, T_bt = ep.T_held_target, ep.T_base
        draw = self._draw
        if draw is not None and draw.observation_shifted:
            # What the controller believes (see skills.placing.uncertainty); the truth stays in _held_s/_base_s.
            hp, hR, bp, bR, T_ht, T_bt = _believed(draw, hp, hR, bp, bR, T_ht, T_bt)
        parts = [
            np.sin(self._q),
            np.cos(self._q),
            self._qd,
            [1.0 - self._opening / self._stroke, -self._opening_rate / self._stroke],
            self._tcp_p,
            rot6(self._tcp_R),
            self._tcp_v,
            self._tcp_w,
            hp,
            rot6(hR),
            hv,
            hw,
            bp,
            rot6(bR),
            bv,
            bw,
            T_ht[:3, 3],
            rot6(T_ht[:3, :3]),
            T_bt[:3, 3],
            rot6(T_bt[:3, :3]),
            [self._t / MAX_STEPS],
        ]
        if self.config.wrench_obs:
            parts.append(self._wrench)
        if self.config.prev_action_obs:
            parts.append(self._prev_action)
        o = np.concatenate(parts)
        n = OBS_LAYOUT.slices["held_target_pos"].start
        if self._noise_std is not None:
            o[:n] += self._noise_rng.standard_normal(n) * self._noise_std  # type: ignore[union-attr]  # set with it
        if self.config.obs_noise > 0:
            # Sensed quantities only: the targets come from the plan, the time is exact.
            o[:n] += self.np_random.normal(0.0, self.config.obs_noise, size=n)
        if self._estimator is not None:
            # The sensing side's state estimate (skills.placing.estimate): what every controller reads.
            o = self._estimator.update(o)
        obs = o.astype(np.float32)
        self._last_obs = obs
        return obs

    # -- a world that is not the env's (the simulation backend) ---------------------
    def attach(
        self,
        *,
        client: int,
        robot: RobotHandle,
        held_body: int,
        held_type: BlockType,
        T_held_target: np.ndarray,
        base_body: int | None = None,
        T_base: np.ndarray | None = None,
        uncertainty: Uncertainty | UncertaintyDraw | str | Mapping[str, Any] | None = None,
        seed: int = 0,
        others: Sequence[tuple[int, float]] = (),
    ) -> np.ndarray:
        """Run this env's control, observation and cost on another PyBullet world.

        For placing on a simulation backend with a trained policy: the robot
        ``robot`` (holding ``held_body``, a block of ``held_type``) in client
        ``client`` is driven exactly as in training; ``step`` works as usual
        and ``reset`` is refused until :meth:`detach`.  ``T_held_target`` is
        the held block's target pose (world, block frame).  ``base_body`` is
        the block the observation takes as the base one; without it a
        *virtual* base block rests at ``T_base`` (observed, never moving).
        The world must step at 240 Hz.  The fingers get this env's dynamics
        (mass, no spinning friction) until :meth:`detach` restores them.
        ``uncertainty`` (an :class:`Uncertainty`, a preset name or dict, or a
        ready :class:`UncertaintyDraw`; default the env's ``uncertainty``)
        is drawn from ``seed`` (the build's seed for this place) and acts as
        in an episode: the held block is moved along its up axis in the
        fingers by the in-hand error (it stays there), the held and base
        blocks' masses and the blocks' and fingers' friction are scaled
        until :meth:`detach`, the observation is corrupted and the actions
        delayed.  ``others``: ``(body, mass factor)`` of the world's other
        blocks, whose masses and friction the cell changes too until
        :meth:`detach` (a build's other placed blocks).  Returns the first observation.  Raises
        ValueError for a world at another time step or a missing ``T_base``.
        """
        if self._attached is not None:
            raise RuntimeError("already attached; call detach() first")
        dt = p.getPhysicsEngineParameters(physicsClientId=client)["fixedTimeStep"]
        if abs(dt - 1.0 / PHYSICS_HZ) > 1e-9:
            raise ValueError(f"the world steps at {1.0 / dt:.1f} Hz; placing needs {PHYSICS_HZ} Hz")
        if base_body is None and T_base is None:
            raise ValueError("give base_body or T_base (the pose of a virtual base block)")
        fingers = [p.getDynamicsInfo(robot.body, j, physicsClientId=client) for j in robot.finger_joints]
        self._attached = (
            self._client, self.robot, self._held, self._base, self._com, self._com_base, self._width,
            self._vertices, self._v_moment_diag, self._ep, self._done, self._t,
            [(f[0], f[7]) for f in fingers],
        )  # fmt: skip
        self._client = client
        self._bind_robot(robot)
        _tune_fingers(client, robot)
        self._bind_blocks(held_type)
        self._held = held_body
        self._com = np.asarray(held_type.com, dtype=float)
        if base_body is None:
            self._base, self._virtual_base = -1, np.asarray(T_base, dtype=float)
        else:
            self._base, self._virtual_base = base_body, None
            self._com_base = np.asarray(p.getDynamicsInfo(base_body, -1, physicsClientId=client)[3], dtype=float)
        grasp = GRASPS.get(held_type.name)
        self._width = grasp.width if grasp is not None else robot.opening()
        self._read_state()
        q = self._q.copy()
        T_held = _pose(self._held_s[0], self._held_s[1])
        T_b = _pose(self._base_s[0], self._base_s[1]) if T_base is None else np.asarray(T_base, dtype=float)
        T_tcp = _pose(self._tcp_p, self._tcp_R)
        self._ep = _Episode(
            -1, TargetConfig("attached", (0.0, 0.0, 0.0), 0.0), T_b, np.asarray(T_held_target, dtype=float),
            T_held, np.linalg.inv(T_held) @ T_tcp, q, self._width,
        )  # fmt: skip
        self._closure_cmd = -1.0
        self._finger_force = [False, False]
        self._command_gripper(1.0)
        self._q_cmd, self._qd_cmd = q, np.zeros(6)
        p.setJointMotorControlArray(
            robot.body, self._arm, p.POSITION_CONTROL, targetPositions=list(q), targetVelocities=[0.0] * 6,
            forces=self._effort, positionGains=self._kp, velocityGains=self._kd, physicsClientId=client,
        )  # fmt: skip
        self._prev_tcp_vel = (self._tcp_v.copy(), self._tcp_w.copy())
        self._t, self._done = 0, False
        self._prev_action = np.zeros(7)
        if isinstance(uncertainty, UncertaintyDraw):
            draw: UncertaintyDraw | None = uncertainty
        else:
            model = self.uncertainty if uncertainty is None else Uncertainty.parse(uncertainty)
            draw = None if model.is_none else model.draw(seed)
        if draw is not None and draw.in_hand_dz != 0.0:
            T_held = T_held @ _pose(np.array([0.0, 0.0, draw.in_hand_dz]), np.eye(3))
            self._set_block(held_body, T_held)
            self._read_state()
        self._attach_restore = self._perturb(draw, held_body, self._base, list(others))
        self._begin_sensing(seed, draw)
        self._sense()  # a first wrist reading, without stepping the world
        self._end_sensing(1)
        self._peak_base = self._peak_other = 0.0
        return self._observe()

    def detach(self) -> None:
        """Give the world of :meth:`attach` back (fingers as they were) and return to the env's own."""
        if self._attached is None:
            return
        client, robot = self._client, self.robot
        for body, link, old in self._attach_restore:
            p.changeDynamics(body, link, physicsClientId=client, **old)
        self._attach_restore = []
        # The fingers keep their last command; a finger in force mode gets a position hold.
        for j, f in zip(self._fingers, self._finger_force, strict=False):
            if f:
                q = p.getJointState(robot.body, j, physicsClientId=client)[0]
                p.setJointMotorControl2(
                    robot.body, j, p.POSITION_CONTROL, targetPosition=q, force=self.config.grip_force,
                    maxVelocity=robot.gripper.finger_speed, physicsClientId=client,
                )  # fmt: skip
        (
            own_client, own_robot, self._held, self._base, self._com, self._com_base, self._width,
            self._vertices, self._v_moment_diag, self._ep, self._done, self._t, finger_dyn,
        ) = self._attached  # fmt: skip
        for j, (mass, spin) in zip(robot.finger_joints, finger_dyn, strict=False):
            p.changeDynamics(robot.body, j, mass=mass, spinningFriction=spin, physicsClientId=client)
        self._client = own_client
        self._bind_robot(own_robot)
        self._virtual_base = None
        self._attached = None
        self._finger_force = [False, False]
        self._begin_sensing(0, None)

    # -- inspection (tests, analysis) -------------------------------------------------
    def set_block_pose(self, which: str, T: np.ndarray) -> None:
        """Teleport the ``"held"`` or ``"base"`` block's frame to pose ``T`` (world), at rest.

        For tests and analysis: the next observation and :meth:`pose_cost`
        see the new state; nothing is simulated.
        """
        bodies = {"held": self._held, "base": self._base}
        if which not in bodies:
            raise ValueError(f"which must be 'held' or 'base', got {which!r}")
        self._set_block(bodies[which], np.asarray(T, dtype=float))
        self._read_state()

    def pose_cost(self) -> dict[str, float]:
        """The final-cost terms of the current state: ``d2_held``, ``d2_base`` (m^2), ``phi_pose``."""
        f = self._phi_pose(self.config.cost)
        return {"d2_held": self._d2[0], "d2_base": self._d2[1], "phi_pose": f}

    # -- misc -------------------------------------------------------------------------
    @property
    def episode(self) -> _Episode | None:
        """The current episode's sampled scene (seed, target, poses, start configuration)."""
        return self._ep

    @property
    def uncertainty_draw(self) -> UncertaintyDraw | None:
        """The current episode's drawn cell errors (friction, masses, in-hand offset, noise seeds; see
        :class:`skills.placing.uncertainty.UncertaintyDraw`), or None where nothing was drawn (the exact cell)."""
        return self._draw

    def render(self) -> np.ndarray | None:
        """An RGB image (240x320x3, uint8) of the scene for ``render_mode="rgb_array"``."""
        if self.render_mode != "rgb_array":
            return None
        view = p.computeViewMatrixFromYawPitchRoll(
            (0.7, 0.0, 0.1), 1.2, 60.0, -30.0, 0.0, 2, physicsClientId=self._client
        )
        proj = p.computeProjectionMatrixFOV(50.0, 320 / 240, 0.05, 5.0, physicsClientId=self._client)
        img = p.getCameraImage(320, 240, view, proj, renderer=p.ER_TINY_RENDERER, physicsClientId=self._client)
        return np.asarray(img[2], dtype=np.uint8).reshape(240, 320, 4)[:, :, :3]

    def close(self) -> None:
        if getattr(self, "_client", None) is not None and p.isConnected(self._client):
            p.disconnect(self._client)
        self._client = None


def tool_links(client: int, robot: RobotHandle) -> list[int]:
    """The links below the flange of ``robot`` (the gripper's base, its fingers, its TCP frame).

    The placing env's wrist reading (:meth:`PlaceBlockEnv._end_sensing`)
    counts the contacts on these links as loading the wrist.  PyBullet's
    joint force/torque sensor on the mount joint (flange to gripper) was
    tried first: at rest it read the held block's weight 11.5 % high (rect
    and sl alike, from 10 to 200 solver iterations) while the block's
    contacts carried the weight exactly, so the env does not use it; a
    backend that does should check it against the held weight.
    """
    n = p.getNumJoints(robot.body, physicsClientId=client)
    parents = [p.getJointInfo(robot.body, j, physicsClientId=client)[16] for j in range(n)]
    tool = [robot.flange_link]
    for j in range(n):
        if parents[j] in tool:
            tool.append(j)
    return tool[1:]


def _damping(k: float, mass: float) -> float:
    """Contact damping (N s/m) of a block of ``mass`` (kg) on a contact of stiffness ``k`` (N/m): critical."""
    return 2.0 * math.sqrt(k * mass)


def _noise_std(u: Uncertainty) -> np.ndarray | None:
    """Per-entry std of the uncertainty's observation noise over the sensed entries (None: none)."""
    if u.obs_pos_noise == 0.0 and u.obs_noise == 0.0:
        return None
    n = OBS_LAYOUT.slices["held_target_pos"].start
    std = np.full(n, u.obs_noise)
    for name in ("tcp_pos", "held_pos", "base_pos"):
        std[OBS_LAYOUT.slices[name]] = u.obs_pos_noise
    return std


def _believed(
    draw: UncertaintyDraw,
    hp: np.ndarray,
    hR: np.ndarray,
    bp: np.ndarray,
    bR: np.ndarray,
    T_ht: np.ndarray,
    T_bt: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The held and base block poses and the two targets as the controller believes them.

    The held block where the planned grasp puts it (``in_hand_dz`` back
    along its up axis), the base block and targets shifted by minus the
    table's height error, then each block's pose-estimate bias (the
    targets follow the base block's: they are placed relative to it,
    turned about the base target's vertical).
    """
    hp = hp - draw.in_hand_dz * hR[:, 2]
    dz = np.array([0.0, 0.0, draw.table_dz])
    bp = bp - dz
    T_ht, T_bt = T_ht.copy(), T_bt.copy()
    T_ht[:3, 3] -= dz
    T_bt[:3, 3] -= dz
    bx, by, byaw = draw.bias_base
    if bx or by or byaw:
        Rz, shift, pivot = _rot_z(byaw), np.array([bx, by, 0.0]), T_bt[:3, 3].copy()
        bp, bR = pivot + Rz @ (bp - pivot) + shift, Rz @ bR
        for T in (T_ht, T_bt):
            T[:3, 3] = pivot + Rz @ (T[:3, 3] - pivot) + shift
            T[:3, :3] = Rz @ T[:3, :3]
    hx, hy, hyaw = draw.bias_held
    if hx or hy or hyaw:
        hp, hR = hp + np.array([hx, hy, 0.0]), _rot_z(hyaw) @ hR
    return hp, hR, bp, bR, T_ht, T_bt


def _tune_fingers(client: int, robot: RobotHandle) -> None:
    """The fingers' simulation dynamics (see :data:`FINGER_MASS`).

    Torsion about a finger's normal is carried by the pad's contact patch;
    spinning friction would add solver rows at no gain.
    """
    for j in robot.finger_joints:
        p.changeDynamics(robot.body, j, spinningFriction=0.0, mass=FINGER_MASS, physicsClientId=client)


def _nothing(fraction: float = 1.0) -> None:
    return None


RELEASE_BELOW = 0.1
"""``residual_release``: a 7th action entry below this lets go now (during the guarded descent)."""
VETO_ABOVE = 0.9
"""``residual_release``: a 7th action entry above this vetoes letting go this step."""
LIFT_FROM = 0.5
"""``residual_lift``: a 7th entry at least this, in the step the wrist feels contact, backs the block off first."""


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    # np.cross costs ~20 us per call on 3-vectors; this is the hot path.
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _pose(pos: np.ndarray, R: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = pos
    return T


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _angle(Ra: np.ndarray, Rb: np.ndarray) -> float:
    """Angle (rad) between two rotations (stable near 0, like tamp.geometry.rotation_angle)."""
    Rr = Ra.T @ Rb
    c = max(-1.0, min(1.0, (Rr[0, 0] + Rr[1, 1] + Rr[2, 2] - 1.0) / 2.0))
    s = 0.5 * math.sqrt((Rr[2, 1] - Rr[1, 2]) ** 2 + (Rr[0, 2] - Rr[2, 0]) ** 2 + (Rr[1, 0] - Rr[0, 1]) ** 2)
    return math.atan2(s, c)
