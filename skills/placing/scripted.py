"""A hand-written placing controller: the baseline a learned policy must beat.

:class:`ScriptedPlacer` reads only the observation (decoded with
:data:`skills.placing.OBS_LAYOUT`) and returns an action in the env's
action space, so evaluation treats it like an SB3 policy
(``predict(obs, deterministic=True) -> (action, None)``).  It is stateless:
the phase follows from the observation, so it also serves as the base
controller of the env's residual mode and handles batches of observations.

Phases: carry the held block to a point ``approach_height`` back along its
approach direction from its target (above it, for the default straight-down
approach) while turning it into the target orientation; move in along the
approach once it is aligned (across the approach within ``align_tol``, in
orientation within ``align_rot_tol``), at most ``near_speed`` over the last
``near_height`` and touching down at ``landing_speed``; open the gripper to
``release_opening`` once the block sits at its target (within
``release_tol`` horizontally, ``seat_tol`` vertically and
``release_rot_tol``), or :data:`LIMIT_RELEASE_STEPS` before the time limit at the latest; move
straight up once the fingers are open (the episode then ends as the TCP gets
0.1 m away).  The defaults are the placing environment's task: a 2 cm
approach from above, the fingers opened fully; the build pipeline sets them
from the structure around the target (:meth:`skills.place.PlaceSkill.run`).
The block is steered as a rigid body (position and rotation errors in the
world frame, speed profile ``min(v_max, sqrt(2 a d), k d)``); the TCP twist
follows from the grasp offset seen in the observation and, for the joint
action space, becomes joint velocities through the arm's Jacobian at the
observed joint angles.  The only other input is the width of the
block where it is grasped (``width``; by default the nominal one of
:data:`skills.placing.targets.GRASPS`), to tell a closed gripper from an
opened one.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from robots.models import RH_P12_RN, UR10
from skills.placing.config import PlaceEnvConfig
from skills.placing.control import tcp_jacobian, twist_to_joint_velocity
from skills.placing.spaces import PlaceObs, layout_for
from skills.placing.targets import GRASPS, block_type
from skills.placing.task import MAX_STEPS


def _rotvec(R: np.ndarray) -> np.ndarray:
    """Rotation vector (axis * angle, rad) of a rotation matrix."""
    c = max(-1.0, min(1.0, (float(np.trace(R)) - 1.0) / 2.0))
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / 2.0
    s = float(np.linalg.norm(w))
    angle = math.atan2(s, c)
    if s < 1e-9:
        return np.zeros(3)
    return np.asarray(w * (angle / s), dtype=float)


APPROACH_HEIGHT = 0.02
"""Default hover height (m): how far back along the approach the block is aligned (the env's task)."""
LIMIT_RELEASE_STEPS = 12
"""Control steps before the time limit at which a block still held is let go: what the fingers need to
open and the retreat to take them 1 cm off the block, the env's test of a release (with 8 mm a side
and the slow retreat of a careful release, 11 steps are not enough: 14 of 200 hooked SL placements under
``cell`` were not let go in time; 3 steps, the earlier value, left 21 of 200 held)."""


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
    block must be before the gripper opens.  ``width`` (m): the grasped width
    (default: the block type's nominal grasp); ``release_opening`` (m): how far
    the fingers open to let go (default: the full stroke); ``approach``: the
    unit direction (world) of the block's last motion into its target
    (default straight down); ``align_tol`` (m) and ``align_rot_tol`` (rad):
    the misalignment across the approach below which the block moves in,
    the clearance held growing to the full ``approach_height`` over a further
    ``align_ramp`` (m) and ``align_rot_ramp`` (rad); ``align_rot_tol`` bounds
    the turn about the approach direction, ``align_tilt_tol`` (rad; default
    None: ``align_rot_tol`` bounds the whole rotation) the tilt away from it (a block hanging a little tilted
    in the fingers, which the arm cannot always take out, lands flat all the
    same); ``near_speed`` (m/s):
    the greatest speed along the approach over its last ``near_height`` (m),
    braking towards it at ``decel``; ``brake_height`` (m; default None: off): the block is down
    to ``landing_speed`` this far from its target along the approach (braking at ``decel``), whatever
    ``near_speed`` (off in the guarded controller too unless asked for: see
    :data:`skills.placing.guarded.BRAKE_MARGIN`); ``release_at_time_limit``: let go
    ``limit_release_steps`` control steps before the episode's time limit whatever the block's pose (the env's
    task; off, the placer keeps going, for a caller that runs it longer);
    ``offset`` (m, world): the block moves in this far off its target (away
    from the faces it must end up flush against) and makes up the offset
    only over the last ``landing_height``, so that it does not scrape down
    a neighbour, all but ``offset_kept`` (m) of it: pressed against a
    neighbour by the arm, a block springs off it when let go;
    ``retreat_clear`` (m): the TCP rises at only ``slow_retreat_speed`` (m/s)
    until it is this far above the released block's frame (where the
    fingertips clear the block: a fast start would swing the opened fingers
    into it sideways); ``leans``: the block will stand by leaning on the faces
    it closes in to (:func:`skills.placing.structure.options_among` says so);
    this controller places it like any other (its ``release_tol`` does the
    work), :class:`skills.placing.guarded.GuardedPlacer` takes a firmer push
    for contact.
    """

    _made_with: dict[str, Any]

    def __new__(cls, *args: Any, **options: Any) -> ScriptedPlacer:
        # The options it was made with, for for_task (a pickled copy gets them back with its state).
        obj = super().__new__(cls)
        obj._made_with = dict(options)
        return obj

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
        approach_height: float = APPROACH_HEIGHT,
        release_tol: float = 0.0015,
        release_rot_tol: float = math.radians(1.0),
        seat_tol: float = 0.0005,
        press: float = 0.0005,
        landing_height: float = 0.003,
        landing_speed: float = 0.008,
        retreat_speed: float = 0.4,
        width: float | None = None,
        release_opening: float | None = None,
        approach: tuple[float, float, float] = (0.0, 0.0, -1.0),
        align_tol: float = 0.002,
        align_ramp: float = 0.006,
        align_rot_tol: float = 0.02,
        align_rot_ramp: float = 0.05,
        align_tilt_tol: float | None = None,
        near_height: float = 0.0,
        near_speed: float = math.inf,
        brake_height: float | None = None,
        release_at_time_limit: bool = True,
        limit_release_steps: int = LIMIT_RELEASE_STEPS,
        offset: tuple[float, float, float] = (0.0, 0.0, 0.0),
        offset_kept: float = 0.0,
        retreat_clear: float = 0.0,
        slow_retreat_speed: float = 0.1,
        leans: bool = False,
    ) -> None:
        block_type(block)
        if action_space not in ("joint", "cartesian"):
            raise ValueError(f"action_space must be 'joint' or 'cartesian', got {action_space!r}")
        self.block = block
        self.action_space = action_space
        self.width = GRASPS[block].width if width is None else float(width)
        self.stroke = RH_P12_RN.stroke
        self.release_opening = self.stroke if release_opening is None else min(float(release_opening), self.stroke)
        if not self.release_opening > self.width:
            raise ValueError(f"release_opening {self.release_opening} m must exceed the grasped width {self.width} m")
        span = self.release_opening - self.width
        # Fingers this much wider than the block: the release has begun / the fingers are open.
        self._releasing = min(0.003, 0.5 * span)
        self._released = min(0.02, 0.75 * span)
        self._release_closure = 1.0 - self.release_opening / self.stroke
        a = np.asarray(approach, dtype=float)
        if a.shape != (3,) or not float(np.linalg.norm(a)) > 0:
            raise ValueError(f"approach must be a non-zero 3-vector, got {approach!r}")
        self.approach = a / float(np.linalg.norm(a))
        self.align_tol = align_tol
        self.align_ramp = align_ramp
        self.align_rot_tol = align_rot_tol
        self.align_rot_ramp = align_rot_ramp
        self.align_tilt_tol = align_tilt_tol
        self.near_height = near_height
        self.near_speed = near_speed
        self.brake_height = brake_height
        self.release_at_time_limit = release_at_time_limit
        self.limit_release_steps = int(limit_release_steps)
        self.offset = np.asarray(offset, dtype=float).reshape(3)
        n_off = float(np.linalg.norm(self.offset))
        self.retreat_clear = retreat_clear
        self.slow_retreat_speed = slow_retreat_speed
        self.leans = bool(leans)
        self.final_offset = self.offset / n_off * min(offset_kept, n_off) if n_off > 0 else np.zeros(3)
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

    def _at_time_limit(self, time: float) -> bool:
        """Whether a block still held must be let go now, ``limit_release_steps`` before the time limit."""
        return self.release_at_time_limit and time >= 1.0 - self.limit_release_steps / MAX_STEPS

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

    def for_task(self, options: dict[str, Any]) -> ScriptedPlacer:
        """This controller for one placement's structure-aware ``options``
        (:attr:`skills.placing.env.PlaceBlockEnv.task_options`, :func:`skills.placing.structure.options_among`):
        itself when there are none, else one of its class made with them, where the options this one was
        made with win (a ``release_lift`` asked for stays; a default gives way to the task's)."""
        if not options:
            return self
        return type(self)(**{**options, **self._made_with})

    def reset(self) -> None:
        """Nothing to reset: the controller is stateless."""

    # -- policy interface ----------------------------------------------------------
    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Action(s) for one observation (shape (84,) or (90,) with the wrench) or a batch (N, 84|90)."""
        o = np.asarray(obs)
        layout = layout_for(o.shape[-1])
        if o.ndim == 2:
            return np.stack([self._act(layout.decode(row)) for row in o])
        return self._act(layout.decode(o))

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
        a = self.approach
        if opening > self.width + self._released:
            # Fingers open: leave straight up; the episode ends 0.1 m away.
            closure = self._release_closure
            slow = float(o.tcp_pos[2] - T_held[2, 3]) < self.retreat_clear
            v[2] = self.slow_retreat_speed if slow else self.retreat_speed
        elif opening > self.width + self._releasing or self._placed(e_p, e_r) or self._at_time_limit(o.time):
            # Release (and keep releasing once the fingers have begun to open).
            closure = self._release_closure
        else:
            closure = 1.0
            s = float(e_p @ a)  # still to go along the approach
            if s >= self.landing_height:
                e_p = e_p + self.offset
                e_across = float(np.linalg.norm(e_p - float(e_p @ a) * a))
            else:
                # Making up the offset: anywhere within it is aligned.
                e_across = max(0.0, float(np.linalg.norm(e_p - s * a)) - float(np.linalg.norm(self.offset)))
                e_p = e_p + self.final_offset
            misalign = max(0.0, (e_across - self.align_tol) / self.align_ramp)
            if self.align_tilt_tol is None:
                misalign += max(0.0, (float(np.linalg.norm(e_r)) - self.align_rot_tol) / self.align_rot_ramp)
            else:
                turn = float(e_r @ a)
                tilt = float(np.linalg.norm(e_r - turn * a))
                misalign += max(0.0, (abs(turn) - self.align_rot_tol) / self.align_rot_ramp)
                misalign += max(0.0, (tilt - self.align_tilt_tol) / self.align_rot_ramp)
            # Hold back along the approach while misaligned; aim ``press`` past the
            # target once aligned so the block seats.
            lift = self.approach_height * min(1.0, misalign)
            goal = e_p - a * lift + a * (self.press * (lift == 0.0))
            d = float(np.linalg.norm(goal))
            if d > 1e-9:
                v = goal / d * _speed(d, self.speed, self.decel, self.gain)
            # Slow in the last stretch (braking at ``decel`` towards it); touch down
            # gently: an impact knocks the block in the grip.
            limit = math.inf
            if lift == 0.0 and s < self.landing_height:
                limit = self.landing_speed
            elif s < self.near_height:
                limit = self.near_speed
            elif math.isfinite(self.near_speed):
                limit = math.sqrt(self.near_speed**2 + 2.0 * self.decel * (s - self.near_height))
            if self.brake_height is not None and lift == 0.0:
                # At landing speed by ``brake_height`` whatever the near speed (braking at ``decel``).
                brake = self.landing_speed**2 + 2.0 * self.decel * max(0.0, s - self.brake_height)
                limit = min(limit, math.sqrt(brake))
            v_in = float(v @ a)
            if v_in > limit:
                v -= (v_in - limit) * a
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
