"""PyBullet backend with physics: the arm tracks timed trajectories through its
joint controllers, the gripper closes with a force limit, blocks wait in
pockets on the pickup table.

World frame = UR base frame.  The simulation advances only inside the calls
that move something (``execute_trajectory``, ``command_joint_velocity``,
``set_gripper``, ``settle``), at ``time_step`` (default 1/240 s).

Features (:mod:`tamp.backends.base`): ``ObservesBlocks`` (true poses from
the simulator), ``SensesWrench`` (PyBullet's force/torque sensor on the
joint between the flange and the gripper), ``SteppedPhysics`` (closed-loop
placing steps this client), ``Renders`` and ``RefillsPickup`` (blocks from the
store into their pockets between batches).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import cast

import numpy as np
import pybullet as p

from robots.assembly import RobotHandle, load_robot
from tamp.backends.base import Backend, TimedTrajectory
from tamp.blocks import set_block_pose
from tamp.errors import BackendError
from tamp.geometry import quat_xyzw_from_matrix
from tamp.sim_scene import block_pose, set_anchored

HOME_Q = np.array([0.0, -1.9, 1.9, -1.571, -1.571, 0.0])
"""A safe start configuration: TCP pointing down above the workspace."""

SOLVER_ITERATIONS = 100
"""Most contact-solver iterations per physics step (Bullet stops an island early once it has converged).

A structure's contacts converge only with enough iterations, and an island that does not converge
creeps to another near-rest pose whenever its contacts or their order change (a contact point made
or dropped, the arm's links entering or leaving the broadphase), by more the taller it is.  Measured
on ``sl_tower`` (its seven SL blocks set on their targets, anchored, 3 s at rest and an arm swing; the
largest movement of a block's centre of mass): with the SL block made of 4 boxes and 50 iterations
(the backend before 2026-12-21) the tower's island used all 50 every step (residual 1.5e-5 against
Bullet's threshold 1e-7) and a block moved 0.28 mm (0.07 mm at 100, 0.004 mm at 200).  With SL as 3
boxes (:func:`tamp.blocks.voxel_type`: fewer contact manifolds and seams) it moves 0.105 mm at 50 and
0.004 mm at 100.  Builds of ``sl_tower`` under ``cell`` with ``guarded``: both seeds tried at 100, none
at 50 (an SL block seating moved the one below 1.2-1.3 mm).  30 random structures
(``benchmarks/random_structures.py --n 30 --seed 10``): 29 built at 100 and at 50, 26 and 28 of them
within 2 mm / 1 deg.  (Before the pocket rims stopped standing inside neighbouring blocks,
:func:`tamp.sim_scene._clip_rim`, 100 had lost more bricks from the fingers than 50.)  200 is not
used: about twice the cost per step of 100.  The option ``solver_iterations`` sets it per backend.
"""


@dataclass(frozen=True)
class TrackingStats:
    """How closely the last trajectory was tracked (rad)."""

    max_error: float
    final_error: float
    duration_s: float


class SimBackend(Backend):
    """The arm, the gripper and the blocks in a PyBullet simulation with physics.

    ``scene_builder(client) -> dict[block_id, body]`` builds the static scene
    and the blocks (see :func:`tamp.pipeline.sim_scene_builder`); the backend
    owns the client and disconnects it on :meth:`close`.
    """

    name = "sim"

    def __init__(
        self,
        *,
        gui: bool = False,
        gripper: str = "rh_p12_rn",
        time_step: float = 1.0 / 240.0,
        q_start: np.ndarray | None = None,
        scene_builder: Callable[[int], dict[str, int]] | None = None,
        solver_iterations: int = SOLVER_ITERATIONS,
    ) -> None:
        self.client = p.connect(p.GUI if gui else p.DIRECT)
        self._closed = False
        self.dt = time_step
        p.setGravity(0, 0, -9.81, physicsClientId=self.client)
        p.setTimeStep(time_step, physicsClientId=self.client)
        p.setPhysicsEngineParameter(numSolverIterations=solver_iterations, physicsClientId=self.client)
        self.robot: RobotHandle = load_robot(self.client, gripper=gripper)
        q0 = HOME_Q if q_start is None else np.asarray(q_start, dtype=float)
        self.robot.set_arm(q0)
        self._hold(q0)
        self.blocks: dict[str, int] = scene_builder(self.client) if scene_builder else {}
        self.sim_time = 0.0
        self.last_tracking: TrackingStats | None = None
        self.frames: list[np.ndarray] = []
        self.record_every: int = 0  # physics steps between recorded frames (0: off)
        self._step_count = 0
        # The wrist sensor: the fixed joint from the flange to the gripper's base link.
        self._ft_joint = self.robot.link_index[f"{self.robot.gripper.name}_base"]
        p.enableJointForceTorqueSensor(self.robot.body, self._ft_joint, True, physicsClientId=self.client)
        self._ft_zero = np.zeros(6)

    @property
    def physics_client(self) -> int:
        """The PyBullet client this backend simulates in."""
        return cast("int", self.client)

    # -- state -----------------------------------------------------------------
    def joint_positions(self) -> np.ndarray:
        return self.robot.arm_state()[0]

    def joint_velocities(self) -> np.ndarray:
        return self.robot.arm_state()[1]

    def gripper_width(self) -> float:
        return self.robot.opening()

    def block_poses(self) -> dict[str, np.ndarray]:
        return {bid: block_pose(self.client, body) for bid, body in self.blocks.items()}

    def block_velocities(self, block_id: str) -> tuple[np.ndarray, np.ndarray]:
        v, w = p.getBaseVelocity(self.blocks[block_id], physicsClientId=self.client)
        return np.array(v), np.array(w)

    def block_body(self, block_id: str) -> int:
        return self.blocks[block_id]

    def set_block_anchored(self, block_id: str, anchored: bool) -> None:
        set_anchored(self.client, self.blocks[block_id], anchored)

    def refill_pickup(self, poses: dict[str, np.ndarray]) -> None:
        """Move blocks from the store into their pickup pockets, at rest (a refill between batches)."""
        for bid, T in poses.items():
            body = self.blocks[bid]
            T = np.asarray(T, dtype=float)
            set_block_pose(self.client, body, [float(v) for v in T[:3, 3]], quat_xyzw_from_matrix(T[:3, :3]))
            p.resetBaseVelocity(body, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], physicsClientId=self.client)
            set_anchored(self.client, body, True)  # contacts made again where the block now is

    # -- wrist force/torque ----------------------------------------------------
    def _raw_wrench(self) -> np.ndarray:
        """The flange joint's reaction (force N, torque N m) turned into the world frame."""
        r = self.robot
        reaction = np.asarray(p.getJointState(r.body, self._ft_joint, physicsClientId=self.client)[2], dtype=float)
        quat = p.getLinkState(r.body, r.flange_link, computeForwardKinematics=1, physicsClientId=self.client)[5]
        R = np.asarray(p.getMatrixFromQuaternion(quat), dtype=float).reshape(3, 3)
        # PyBullet reports what the joint does to the child (the gripper); the gripper's load on
        # the flange is the opposite.
        return np.asarray(-np.concatenate([R @ reaction[:3], R @ reaction[3:]]), dtype=float)

    def wrist_wrench(self) -> np.ndarray:
        return np.asarray(self._raw_wrench() - self._ft_zero, dtype=float)

    def zero_wrench(self) -> None:
        self._ft_zero = self._raw_wrench()

    # -- stepping --------------------------------------------------------------
    def _step(self, n: int = 1) -> None:
        for _ in range(n):
            p.stepSimulation(physicsClientId=self.client)
            self.sim_time += self.dt
            self._step_count += 1
            if self.record_every and self._step_count % self.record_every == 0:
                self.frames.append(self.render())

    def stepped_elsewhere(self, n: int) -> None:
        """Account for ``n`` physics steps someone else ran on this client (the placing
        environment, :meth:`skills.placing.PlaceBlockEnv.attach`): the simulated time and,
        while recording, the frames of the GIF."""
        for _ in range(n):
            self.sim_time += self.dt
            self._step_count += 1
            if self.record_every and self._step_count % self.record_every == 0:
                self.frames.append(self.render())

    def _hold(self, q: np.ndarray, qd: np.ndarray | None = None) -> None:
        r = self.robot
        n = len(r.arm_joints)
        p.setJointMotorControlArray(
            r.body,
            r.arm_joints,
            p.POSITION_CONTROL,
            targetPositions=[float(x) for x in q],
            targetVelocities=[0.0] * n if qd is None else [float(x) for x in qd],
            forces=list(r.robot.effort_max),
            positionGains=[0.6] * n,
            velocityGains=[1.0] * n,
            physicsClientId=self.client,
        )

    def settle(self, seconds: float) -> None:
        """Hold the arm where it is and let the simulation run."""
        self._hold(self.joint_positions())
        self._step(max(1, round(seconds / self.dt)))

    # -- motion ----------------------------------------------------------------
    def execute_trajectory(self, traj: TimedTrajectory) -> None:
        t = np.asarray(traj.t, dtype=float)
        q = np.asarray(traj.q, dtype=float)
        qd = np.asarray(traj.qd, dtype=float)
        if len(t) == 0:
            return
        if np.max(np.abs(q[0] - self.joint_positions())) > 0.05:
            raise BackendError(
                f"trajectory starts {np.max(np.abs(q[0] - self.joint_positions())):.3f} rad away from the arm"
            )
        n = int(np.ceil(t[-1] / self.dt))
        max_err = 0.0
        for k in range(1, n + 1):
            tk = min(k * self.dt, t[-1])
            qk = np.array([np.interp(tk, t, q[:, j]) for j in range(q.shape[1])])
            vk = np.array([np.interp(tk, t, qd[:, j]) for j in range(q.shape[1])])
            self._hold(qk, vk)
            self._step()
            if k % 8 == 0:
                max_err = max(max_err, float(np.max(np.abs(self.joint_positions() - qk))))
        self._hold(q[-1])
        self._step(round(0.1 / self.dt))
        final = float(np.max(np.abs(self.joint_positions() - q[-1])))
        self.last_tracking = TrackingStats(max(max_err, final), final, float(t[-1]))

    def command_joint_velocity(self, qd: np.ndarray, *, duration: float) -> None:
        r = self.robot
        qd = np.clip(np.asarray(qd, dtype=float), -np.asarray(r.robot.vel_max), np.asarray(r.robot.vel_max))
        p.setJointMotorControlArray(
            r.body,
            r.arm_joints,
            p.VELOCITY_CONTROL,
            targetVelocities=[float(x) for x in qd],
            forces=list(r.robot.effort_max),
            physicsClientId=self.client,
        )
        self._step(max(1, round(duration / self.dt)))

    # -- gripper ---------------------------------------------------------------
    def set_gripper(self, width: float, *, force: float | None = None, wait: bool = True) -> None:
        w = float(min(width, self.robot.gripper.stroke))
        self.robot.command_opening(w, force=force)
        if not wait:
            return
        self._hold(self.joint_positions())
        last = self.robot.opening()
        for _ in range(round(1.0 / self.dt / 12)):
            self._step(12)
            now = self.robot.opening()
            if abs(now - last) < 2e-5:
                break
            last = now

    # -- safety ----------------------------------------------------------------
    def stop(self) -> None:
        if not self._closed:
            self._hold(self.joint_positions())

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            p.disconnect(self.client)

    # -- pictures --------------------------------------------------------------
    def start_recording(self, every_s: float) -> None:
        self.record_every = max(1, round(every_s / self.dt))
        self.frames = []

    def stop_recording(self) -> list[np.ndarray]:
        frames, self.frames, self.record_every = self.frames, [], 0
        return frames

    def render(
        self,
        *,
        width: int = 480,
        height: int = 360,
        target: tuple[float, float, float] = (0.35, -0.3, 0.1),
        distance: float = 2.0,
        yaw: float = 50.0,
        pitch: float = -35.0,
    ) -> np.ndarray:
        """An RGB image (H, W, 3, uint8) of the scene from PyBullet's CPU renderer."""
        view = p.computeViewMatrixFromYawPitchRoll(target, distance, yaw, pitch, 0, 2, physicsClientId=self.client)
        proj = p.computeProjectionMatrixFOV(50, width / height, 0.05, 10, physicsClientId=self.client)
        img = p.getCameraImage(width, height, view, proj, renderer=p.ER_TINY_RENDERER, physicsClientId=self.client)
        return np.reshape(np.asarray(img[2], dtype=np.uint8), (height, width, 4))[:, :, :3]
