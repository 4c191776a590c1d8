"""A hand-written placing controller: the baseline a learned policy must beat.

:class:`ScriptedPlacer` reads only the observation (decoded with
:data:`skills.place_env.OBS_LAYOUT`) and returns an action in the env's
action space, so evaluation treats it like an SB3 policy
(``predict(obs, deterministic=True) -> (action, None)``).  It is stateless:
the phase follows from the observation, so it also serves as the base
controller of the env's residual mode and handles batches of observations.

Phases: carry the held block to a point ``approach_height`` above its target
while turning it into the target orientation; descend once it is aligned,
touching down at ``landing_speed``; open the gripper once the block sits at
its target (within ``release_tol`` horizontally, ``seat_tol`` vertically and
``release_rot_tol``), or 3 steps before the time limit at the latest; move
straight up once the fingers are open (the episode then ends as the TCP gets
0.1 m away).  The block is steered as a rigid body (position and rotation
errors in the world frame, speed profile ``min(v_max, sqrt(2 a d), k d)``);
the TCP twist follows from the grasp offset seen in the observation and, for
the joint action space, becomes joint velocities through the arm's Jacobian
at the observed joint angles.  The only other input is the nominal width of
the block where it is grasped (:data:`skills.place_targets.GRASPS`), to tell
a closed gripper from an opened one.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from robots.models import RH_P12_RN, UR10
from skills.place_env import (
    MAX_STEPS,
    OBS_LAYOUT,
    PlaceEnvConfig,
    PlaceObs,
    tcp_jacobian,
    twist_to_joint_velocity,
)
from skills.place_targets import GRASPS, block_type


def _rotvec(R: np.ndarray) -> np.ndarray:
    """Rotation vector (axis * angle, rad) of a rotation matrix."""
    c = max(-1.0, min(1.0, (float(np.trace(R)) - 1.0) / 2.0))
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / 2.0
    s = float(np.linalg.norm(w))
    angle = math.atan2(s, c)
    if s < 1e-9:
        return np.zeros(3)
    return w / s * angle


def _speed(d: float, v_max: float, a_max: float, gain: float) -> float:
    return min(v_max, math.sqrt(2.0 * a_max * d), gain * d)


class ScriptedPlacer:
    """Move above the target, descend, release, retreat; see the module docstring.

    Options: ``block`` and ``action_space`` as the env's; ``max_joint_velocity``
    (rad/s), ``max_tcp_speed`` (m/s), ``max_tcp_rate`` (rad/s) the env's
    action scales.  ``speed`` (m/s) and ``decel`` (m/s^2) shape the carry,
    ``approach_height`` (m) is the clearance held above the target until the
    block is aligned, ``press`` (m) how far below its target the aligned block
    is aimed so that it seats, ``landing_speed`` (m/s) its greatest sinking
    speed over the last ``landing_height`` (m), ``release_tol`` (m, horizontal), ``seat_tol``
    (m, vertical) and ``release_rot_tol`` (rad) how close to its target the
    block must be before the gripper opens.
    """

    def __init__(
        self,
        *,
        block: str = "rect",
        action_space: str = "joint",
        max_joint_velocity: float = 1.0,
        max_tcp_speed: float = 0.5,
        max_tcp_rate: float = 1.0,
        speed: float = 0.5,
        decel: float = 2.0,
        gain: float = 8.0,
        rot_gain: float = 6.0,
        approach_height: float = 0.02,
        release_tol: float = 0.0015,
        release_rot_tol: float = math.radians(1.0),
        seat_tol: float = 0.0005,
        press: float = 0.0005,
        landing_height: float = 0.003,
        landing_speed: float = 0.008,
        retreat_speed: float = 0.4,
    ) -> None:
        block_type(block)
        if action_space not in ("joint", "cartesian"):
            raise ValueError(f"action_space must be 'joint' or 'cartesian', got {action_space!r}")
        self.block = block
        self.action_space = action_space
        self.width = GRASPS[block].width
        self.stroke = RH_P12_RN.stroke
        self.tcp_offset = RH_P12_RN.tcp_offset
        self.max_joint_velocity = max_joint_velocity
        self.max_tcp_speed = max_tcp_speed
        self.max_tcp_rate = max_tcp_rate
        self.vel_cap = np.minimum(np.asarray(UR10.vel_max), max_joint_velocity)
        self.speed = min(speed, max_tcp_speed) if action_space == "cartesian" else speed
        self.decel = decel
        self.gain = gain
        self.rot_gain = rot_gain
        self.approach_height = approach_height
        self.release_tol = release_tol
        self.release_rot_tol = release_rot_tol
        self.seat_tol = seat_tol
        self.press = press
        self.landing_height = landing_height
        self.landing_speed = landing_speed
        self.retreat_speed = retreat_speed

    @classmethod
    def for_config(cls, config: PlaceEnvConfig, **options: Any) -> ScriptedPlacer:
        """A placer matching an env's options (block, action space, scales)."""
        return cls(
            block=config.block,
            action_space=config.action_space,
            max_joint_velocity=config.max_joint_velocity,
            max_tcp_speed=config.max_tcp_speed,
            max_tcp_rate=config.max_tcp_rate,
            **options,
        )

    @classmethod
    def for_env(cls, env: Any, **options: Any) -> ScriptedPlacer:
        """A placer matching a (possibly wrapped) :class:`PlaceBlockEnv`."""
        return cls.for_config(env.unwrapped.config, **options)

    def reset(self) -> None:
        """Nothing to reset: the controller is stateless."""

    # -- policy interface ----------------------------------------------------------
    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Action(s) for one observation (shape (84,)) or a batch (N, 84)."""
        o = np.asarray(obs)
        if o.ndim == 2:
            return np.stack([self._act(OBS_LAYOUT.decode(row)) for row in o])
        return self._act(OBS_LAYOUT.decode(o))

    def predict(
        self, observation: np.ndarray, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, None]:
        """SB3-style: ``(action, None)``."""
        return self(observation), None

    # -- control -------------------------------------------------------------------
    def _act(self, o: PlaceObs) -> np.ndarray:
        opening = (1.0 - o.gripper_closure) * self.stroke
        T_held, T_goal = o.pose("held"), o.pose("held_target")
        e_p = T_goal[:3, 3] - T_held[:3, 3]
        e_r = _rotvec(T_goal[:3, :3] @ T_held[:3, :3].T)
        v = np.zeros(3)
        w = np.zeros(3)
        if opening > self.width + 0.02:
            # Fingers open: leave straight up; the episode ends 0.1 m away.
            closure = 0.0
            v[2] = self.retreat_speed
        elif opening > self.width + 0.003 or self._placed(e_p, e_r) or o.time >= 1.0 - 3.0 / MAX_STEPS:
            # Release (and keep releasing once the fingers have begun to open).
            closure = 0.0
        else:
            closure = 1.0
            e_xy = float(np.linalg.norm(e_p[:2]))
            misalign = max(0.0, (e_xy - 0.002) / 0.006) + max(0.0, (float(np.linalg.norm(e_r)) - 0.02) / 0.05)
            # Aim ``press`` below the target once aligned so the block seats.
            lift = self.approach_height * min(1.0, misalign)
            goal = e_p + np.array([0.0, 0.0, lift - self.press * (lift == 0.0)])
            d = float(np.linalg.norm(goal))
            if d > 1e-9:
                v = goal / d * _speed(d, self.speed, self.decel, self.gain)
            if lift == 0.0 and e_p[2] > -self.landing_height:
                # Touch down gently: an impact knocks the block in the grip.
                v[2] = max(v[2], -self.landing_speed)
            w = self.rot_gain * e_r
            n = float(np.linalg.norm(w))
            if n > self.max_tcp_rate:
                w *= self.max_tcp_rate / n
        # Rigid grasp: the TCP moves with the block.
        v_tcp = v + np.cross(w, o.tcp_pos - T_held[:3, 3])
        return self._to_action(o, v_tcp, w, closure)

    def _placed(self, e_p: np.ndarray, e_r: np.ndarray) -> bool:
        # Let go only once the block sits on its support (z error ~0): a block
        # dropped from a millimetre lands on one edge and may tip.
        return (
            float(np.linalg.norm(e_p[:2])) < self.release_tol
            and abs(float(e_p[2])) < self.seat_tol
            and float(np.linalg.norm(e_r)) < self.release_rot_tol
        )

    def _to_action(self, o: PlaceObs, v: np.ndarray, w: np.ndarray, closure: float) -> np.ndarray:
        if self.action_space == "cartesian":
            a = np.concatenate([v / self.max_tcp_speed, w / self.max_tcp_rate])
            over = float(np.max(np.abs(a)))
            if over > 1.0:
                a /= over
        else:
            J = tcp_jacobian(o.q, self.tcp_offset)
            qd = twist_to_joint_velocity(J, np.concatenate([v, w]), self.vel_cap)
            a = qd / self.max_joint_velocity
        return np.append(np.clip(a, -1.0, 1.0), closure).astype(np.float32)
