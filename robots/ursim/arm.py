"""Kinematic simulation of the UR10 arm driven by the emulator.

The arm is a pure kinematic integrator: ``actual_q`` equals ``target_q``;
no dynamics, no currents, no tracking error.  Each motion below produces a
joint position and velocity per controller tick and respects the joint
velocity and acceleration limits of :data:`robots.models.UR10`
(``vel_max`` rad/s, ``acc_max`` rad/s^2) -- except the safety stops
(protective and emergency), which decelerate at ``stop_deceleration``
(rad/s^2), as the real controller's stop categories do, faster than the
planning acceleration.

Units: radians, rad/s, rad/s^2, metres, seconds.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import cast

import numpy as np

from robots.kinematics import Vector, fk, ik
from robots.models import UR10, RobotModel

_EPS = 1e-9


# --------------------------------------------------------------------------
# pose helpers: [x, y, z, rx, ry, rz] with a rotation vector (axis * angle)
# --------------------------------------------------------------------------


def rotvec_to_matrix(r: Vector) -> np.ndarray:
    """Rotation matrix of rotation vector ``r`` (radians)."""
    rv = np.asarray(r, dtype=float)
    th = float(np.linalg.norm(rv))
    if th < 1e-12:
        return np.eye(3)
    k = rv / th
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return cast(np.ndarray, np.eye(3) + math.sin(th) * K + (1.0 - math.cos(th)) * (K @ K))


def matrix_to_rotvec(R: np.ndarray) -> np.ndarray:
    """Rotation vector of rotation matrix ``R`` (angle in [0, pi]).

    Goes through the unit quaternion (Shepperd's method), which stays well
    conditioned near 0 and near pi (a tool pointing down is close to pi).
    """
    R = np.asarray(R, dtype=float)
    tr = float(np.trace(R))
    diag = (R[0, 0], R[1, 1], R[2, 2])
    k = int(np.argmax(diag))
    if tr >= diag[k]:
        w = 0.5 * math.sqrt(max(1.0 + tr, 0.0))
        f = 0.25 / w
        x, y, z = (R[2, 1] - R[1, 2]) * f, (R[0, 2] - R[2, 0]) * f, (R[1, 0] - R[0, 1]) * f
    else:
        i, j, m = k, (k + 1) % 3, (k + 2) % 3
        v = [0.0, 0.0, 0.0]
        v[i] = 0.5 * math.sqrt(max(1.0 + R[i, i] - R[j, j] - R[m, m], 0.0))
        f = 0.25 / v[i]
        w = (R[m, j] - R[j, m]) * f
        v[j] = (R[j, i] + R[i, j]) * f
        v[m] = (R[m, i] + R[i, m]) * f
        x, y, z = v
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    s = math.sqrt(x * x + y * y + z * z)
    if s < 1e-15:
        return np.zeros(3)
    angle = 2.0 * math.atan2(s, w)
    return np.array([x * (angle / s), y * (angle / s), z * (angle / s)])


def pose_to_matrix(p: Sequence[float]) -> np.ndarray:
    """4x4 transform of pose ``[x, y, z, rx, ry, rz]`` (metres, rotation vector)."""
    T = np.eye(4)
    T[:3, :3] = rotvec_to_matrix(p[3:6])
    T[:3, 3] = np.asarray(p[:3], dtype=float)
    return T


def matrix_to_pose(T: np.ndarray) -> list[float]:
    """Pose ``[x, y, z, rx, ry, rz]`` of a 4x4 transform."""
    return [float(v) for v in (*T[:3, 3], *matrix_to_rotvec(T[:3, :3]))]


def tcp_pose(q: Vector, tcp_offset: Sequence[float], model: RobotModel = UR10) -> list[float]:
    """TCP pose in the base frame for joints ``q`` and TCP offset (flange frame)."""
    return matrix_to_pose(fk(np.asarray(q, dtype=float), model) @ pose_to_matrix(tcp_offset))


def inverse_tcp(
    pose: Sequence[float], tcp_offset: Sequence[float], seed: Sequence[float], model: RobotModel = UR10
) -> np.ndarray | None:
    """Joint solution nearest ``seed`` putting the TCP at ``pose``; None if unreachable."""
    T = pose_to_matrix(pose) @ np.linalg.inv(pose_to_matrix(tcp_offset))
    res = ik(T, model, seed=np.asarray(seed, dtype=float), tol=1e-6)
    return res.nearest(np.asarray(seed, dtype=float))


# --------------------------------------------------------------------------
# motions
# --------------------------------------------------------------------------


class Motion:
    """One thing the arm is doing.  ``step`` advances it by ``dt`` seconds.

    ``step`` returns True once the motion is finished (the arm is then at
    rest where the motion left it).  ``scaled`` motions run on the speed
    slider's time (``dt * speed_fraction``).
    """

    name = "motion"
    scaled = False

    def step(self, arm: SimulatedArm, dt: float) -> bool:  # pragma: no cover - interface
        raise NotImplementedError

    def target_q(self) -> np.ndarray | None:
        """Final joint target, where the motion has one."""
        return None


def _trapezoid(distance: float, v: float, a: float) -> tuple[float, float, float]:
    """Trapezoidal profile on [0, distance]: (t_acc, t_flat, v_peak)."""
    if distance <= _EPS:
        return 0.0, 0.0, 0.0
    t_acc = v / a
    d_acc = 0.5 * a * t_acc * t_acc
    if 2.0 * d_acc >= distance:  # triangular
        t_acc = math.sqrt(distance / a)
        return t_acc, 0.0, a * t_acc
    return t_acc, (distance - 2.0 * d_acc) / v, v


def _trap_eval(
    t: float, t_acc: float, t_flat: float, v_peak: float, a: float, distance: float
) -> tuple[float, float, float]:
    """(s, sd, sdd) of the trapezoidal profile at time ``t``."""
    if t <= 0.0:
        return 0.0, 0.0, 0.0
    if t < t_acc:
        return 0.5 * a * t * t, a * t, a
    d_acc = 0.5 * a * t_acc * t_acc
    if t < t_acc + t_flat:
        return d_acc + v_peak * (t - t_acc), v_peak, 0.0
    t_end = 2.0 * t_acc + t_flat
    if t < t_end:
        td = t_end - t
        return distance - 0.5 * a * td * td, a * td, -a
    return distance, 0.0, 0.0


class StopMotion(Motion):
    """Decelerate every joint to rest, all joints stopping at the same time.

    ``deceleration`` (rad/s^2) applies to the joint with the largest speed;
    the others are scaled so that the joint-space direction is kept.
    """

    name = "stop"

    def __init__(self, deceleration: float, *, limit: bool = True):
        self.deceleration = float(deceleration)
        self.limit = limit  # clamp to the model's acc_max (False for safety stops)

    def step(self, arm: SimulatedArm, dt: float) -> bool:
        qd = arm.qd
        speed = float(np.max(np.abs(qd)))
        if speed <= 1e-9:
            arm.set_state(arm.q, np.zeros(6), np.zeros(6))
            return True
        dec = self.deceleration
        if self.limit:
            # the fastest joint's acceleration bounds the common deceleration
            i = int(np.argmax(np.abs(qd)))
            dec = min(dec, arm.acc_max[i])
        dec = max(dec, 1e-6)
        t_stop = speed / dec
        if t_stop <= dt:
            q = arm.q + 0.5 * qd * t_stop
            arm.set_state(q, np.zeros(6), -qd / max(dt, _EPS))
            return True
        factor = (t_stop - dt) / t_stop
        qd_new = qd * factor
        q = arm.q + 0.5 * (qd + qd_new) * dt
        arm.set_state(q, qd_new, (qd_new - qd) / dt)
        return False


class JointMove(Motion):
    """``movej``: straight line in joint space, synchronised trapezoidal profile.

    ``v`` and ``a`` (rad/s, rad/s^2) are the leading joint's speed and
    acceleration, as in URScript; each joint is also held to the model's
    limits.  A move that starts while the arm is moving first brings it to
    rest at ``a`` (the real controller would blend instead).
    """

    name = "movej"
    scaled = True

    def __init__(self, q_goal: Vector, v: float, a: float):
        self.q_goal = np.asarray(q_goal, dtype=float)
        self.v = float(v)
        self.a = float(a)
        self._stop: StopMotion | None = None
        self._planned = False
        self.t = 0.0

    def target_q(self) -> np.ndarray | None:
        return self.q_goal

    def _plan(self, arm: SimulatedArm) -> None:
        self.q0 = arm.q.copy()
        self.delta = self.q_goal - self.q0
        ad = np.abs(self.delta)
        m = float(np.max(ad))
        self.distance = 1.0
        if m <= 1e-12:
            self.t_acc = self.t_flat = self.v_peak = 0.0
            self.s_acc = 1.0
            self.total = 0.0
        else:
            with np.errstate(divide="ignore"):
                vs = np.where(ad > 1e-12, np.minimum(self.v, arm.vel_max) / ad, np.inf)
                as_ = np.where(ad > 1e-12, np.minimum(self.a, arm.acc_max) / ad, np.inf)
            v_s = float(np.min(vs))
            a_s = float(np.min(as_))
            self.s_acc = a_s
            self.t_acc, self.t_flat, self.v_peak = _trapezoid(1.0, v_s, a_s)
            self.total = 2.0 * self.t_acc + self.t_flat
        self._planned = True

    def step(self, arm: SimulatedArm, dt: float) -> bool:
        if not self._planned:
            if float(np.max(np.abs(arm.qd))) > 1e-9:
                if self._stop is None:
                    self._stop = StopMotion(self.a)
                if not self._stop.step(arm, dt):
                    return False
            self._plan(arm)
        self.t += dt
        s, sd, sdd = _trap_eval(self.t, self.t_acc, self.t_flat, self.v_peak, self.s_acc, 1.0)
        if self.t >= self.total:
            arm.set_state(self.q_goal, np.zeros(6), np.zeros(6))
            return True
        arm.set_state(self.q0 + s * self.delta, sd * self.delta, sdd * self.delta)
        return False


class LinearMove(Motion):
    """``movel``: straight line of the TCP in the base frame.

    Position is interpolated linearly and orientation by the rotation axis
    between start and goal, with a trapezoidal profile on the path length at
    tool speed ``v`` (m/s) and acceleration ``a`` (m/s^2); a pure rotation
    uses ``v`` and ``a`` as rad/s and rad/s^2.  Joints come from the inverse
    kinematics at every tick (branch nearest the previous tick); a step that
    would need a joint faster than its limit is slowed down.  If the IK has
    no solution the move fails (``error`` is set), as ``movel`` does on the
    controller.
    """

    name = "movel"
    scaled = True

    def __init__(self, pose_goal: Sequence[float], v: float, a: float, tcp_offset: Sequence[float]):
        self.pose_goal = [float(x) for x in pose_goal]
        self.v = float(v)
        self.a = float(a)
        self.tcp_offset = list(tcp_offset)
        self._stop: StopMotion | None = None
        self._planned = False
        self.error = ""
        self.t = 0.0
        self.s_prev = 0.0

    def _plan(self, arm: SimulatedArm) -> None:
        T0 = pose_to_matrix(tcp_pose(arm.q, self.tcp_offset, arm.model))
        T1 = pose_to_matrix(self.pose_goal)
        self.p0, self.p1 = T0[:3, 3], T1[:3, 3]
        self.R0 = T0[:3, :3]
        self.axis_angle = matrix_to_rotvec(self.R0.T @ T1[:3, :3])
        d = float(np.linalg.norm(self.p1 - self.p0))
        ang = float(np.linalg.norm(self.axis_angle))
        self.length = d if d > 1e-6 else ang
        self.t_acc, self.t_flat, self.v_peak = _trapezoid(self.length, self.v, self.a)
        self.total = 2.0 * self.t_acc + self.t_flat
        self._planned = True

    def _pose_at(self, s: float) -> list[float]:
        u = 1.0 if self.length <= _EPS else s / self.length
        T = np.eye(4)
        T[:3, 3] = self.p0 + u * (self.p1 - self.p0)
        T[:3, :3] = self.R0 @ rotvec_to_matrix(u * self.axis_angle)
        return matrix_to_pose(T)

    def step(self, arm: SimulatedArm, dt: float) -> bool:
        if not self._planned:
            if float(np.max(np.abs(arm.qd))) > 1e-9:
                if self._stop is None:
                    self._stop = StopMotion(arm.acc_max.min())
                if not self._stop.step(arm, dt):
                    return False
            self._plan(arm)
            self.q_goal = inverse_tcp(self.pose_goal, self.tcp_offset, arm.q, arm.model)
            if self.q_goal is None:
                self.error = "movel: inverse kinematics failed for the target pose"
                return True
        t_new = min(self.t + dt, self.total)
        for _ in range(8):
            s, _sd, _ = _trap_eval(t_new, self.t_acc, self.t_flat, self.v_peak, self.a, self.length)
            q = inverse_tcp(self._pose_at(s), self.tcp_offset, arm.q, arm.model)
            if q is None:
                self.error = "movel: inverse kinematics failed along the path"
                arm.set_state(arm.q, np.zeros(6), np.zeros(6))
                return True
            qd = (q - arm.q) / max(dt, _EPS)
            ratio = float(np.max(np.abs(qd) / arm.vel_max))
            if ratio <= 1.0 + 1e-9:
                break
            # too fast for a joint: advance less time this tick
            t_new = self.t + (t_new - self.t) / (ratio * 1.05)
        self.t = t_new
        done = self.t >= self.total - 1e-12
        assert q is not None  # the loop ran (8 tries) and returned on None
        if done:
            arm.set_state(q, np.zeros(6), np.zeros(6))
            return True
        arm.set_state(q, qd, (qd - arm.qd) / max(dt, _EPS))
        return False

    def target_q(self) -> np.ndarray | None:
        return getattr(self, "q_goal", None)


@dataclass
class PathEntry:
    """One waypoint of a path: ``kind`` 'movej' (joints) or 'movel'/'movep' (pose)."""

    kind: str
    target: list[float]
    a: float
    v: float
    r: float = 0.0


class PathMove(Motion):
    """A sequence of ``movej``/``movel`` waypoints (ur_rtde's path form).

    Blends (``r``) are not emulated: the arm comes to rest at every
    waypoint.  ``on_waypoint(i)`` is called when waypoint ``i`` starts (the
    control script's ``signal_async_progress(i)``).
    """

    name = "path"
    scaled = True

    def __init__(
        self,
        entries: list[PathEntry],
        tcp_offset: Sequence[float],
        on_waypoint: Callable[[int], None] | None = None,
    ):
        self.entries = entries
        self.tcp_offset = list(tcp_offset)
        self.on_waypoint = on_waypoint
        self.index = -1
        self.current: Motion | None = None
        self.error = ""

    def _next(self) -> bool:
        self.index += 1
        if self.index >= len(self.entries):
            return False
        e = self.entries[self.index]
        if self.on_waypoint is not None:
            self.on_waypoint(self.index)
        if e.kind == "movej":
            self.current = JointMove(e.target, e.v, e.a)
        else:
            self.current = LinearMove(e.target, e.v, e.a, self.tcp_offset)
        return True

    def step(self, arm: SimulatedArm, dt: float) -> bool:
        if self.current is None and not self._next():
            return True
        assert self.current is not None
        if self.current.step(arm, dt):
            err = getattr(self.current, "error", "")
            if err:
                self.error = err
                return True
            self.current = None
            if not self._next():
                return True
        return False

    def target_q(self) -> np.ndarray | None:
        for e in reversed(self.entries):
            if e.kind == "movej":
                return np.asarray(e.target, dtype=float)
            return None
        return None


class SpeedJMotion(Motion):
    """``speedj``: ramp the joint velocities to ``qd_target`` at ``a`` rad/s^2.

    Never finishes by itself (the control script calls ``speedj`` in a loop
    until ``speedStop``).  The leading joint uses ``a``; the others are
    scaled so that all reach their target together.
    """

    name = "speedj"

    def __init__(self, qd_target: Sequence[float], a: float):
        self.update(qd_target, a)

    def update(self, qd_target: Sequence[float], a: float) -> None:
        self.qd_target = np.asarray(qd_target, dtype=float)
        self.a = float(a)

    def step(self, arm: SimulatedArm, dt: float) -> bool:
        target = np.clip(self.qd_target, -arm.vel_max, arm.vel_max)
        diff = target - arm.qd
        m = float(np.max(np.abs(diff)))
        if m > 1e-12:
            i = int(np.argmax(np.abs(diff)))
            acc = min(self.a, float(arm.acc_max[i]))
            step = min(1.0, acc * dt / m)
            qd_new = arm.qd + diff * step
        else:
            qd_new = target
        q = arm.q + 0.5 * (arm.qd + qd_new) * dt
        arm.set_state(q, qd_new, (qd_new - arm.qd) / max(dt, _EPS))
        return False


class ServoJMotion(Motion):
    """``servoj``: follow a streamed joint target.

    Emulated as first-order tracking: the commanded velocity is
    ``(q_target - q) / max(lookahead_time, t)``, clamped to the joint
    velocity and acceleration limits.  ``gain`` is accepted and logged but
    has no further effect.
    """

    name = "servoj"

    def __init__(self, q_target: Sequence[float], t: float, lookahead: float, gain: float):
        self.update(q_target, t, lookahead, gain)

    def update(self, q_target: Sequence[float], t: float, lookahead: float, gain: float) -> None:
        self.q_target = np.asarray(q_target, dtype=float)
        self.t = float(t)
        self.lookahead = float(lookahead)
        self.gain = float(gain)

    def target_q(self) -> np.ndarray | None:
        return self.q_target

    def step(self, arm: SimulatedArm, dt: float) -> bool:
        tau = max(self.lookahead, self.t, dt)
        v_des = np.clip((self.q_target - arm.q) / tau, -arm.vel_max, arm.vel_max)
        dv = np.clip(v_des - arm.qd, -arm.acc_max * dt, arm.acc_max * dt)
        qd_new = arm.qd + dv
        q = arm.q + 0.5 * (arm.qd + qd_new) * dt
        arm.set_state(q, qd_new, dv / max(dt, _EPS))
        return False


class SpeedLMotion(Motion):
    """``speedl``: TCP velocity ``[vx, vy, vz, wx, wy, wz]`` (m/s, rad/s) in the base frame.

    Joint velocities from a numerical Jacobian (pseudo-inverse) at every
    tick, ramped at ``a`` (m/s^2 on the leading component) and clamped to
    the joint limits.
    """

    name = "speedl"

    def __init__(self, xd: Sequence[float], a: float, tcp_offset: Sequence[float]):
        self.update(xd, a)
        self.tcp_offset = list(tcp_offset)
        self.xd_now = np.zeros(6)

    def update(self, xd: Sequence[float], a: float) -> None:
        self.xd_target = np.asarray(xd, dtype=float)
        self.a = float(a)

    def step(self, arm: SimulatedArm, dt: float) -> bool:
        diff = self.xd_target - self.xd_now
        m = float(np.max(np.abs(diff)))
        if m > 1e-12:
            self.xd_now = self.xd_now + diff * min(1.0, self.a * dt / m)
        J = arm.jacobian(self.tcp_offset)
        qd_des = np.linalg.pinv(J, rcond=1e-4) @ self.xd_now
        ratio = float(np.max(np.abs(qd_des) / arm.vel_max))
        if ratio > 1.0:
            qd_des = qd_des / ratio
        dv = np.clip(qd_des - arm.qd, -arm.acc_max * dt, arm.acc_max * dt)
        qd_new = arm.qd + dv
        q = arm.q + 0.5 * (arm.qd + qd_new) * dt
        arm.set_state(q, qd_new, dv / max(dt, _EPS))
        return False


class HoldMotion(Motion):
    """Teach / freedrive mode: the arm holds still unless moved by hand
    (:meth:`SimulatedArm.move_by_hand`)."""

    name = "teach"

    def step(self, arm: SimulatedArm, dt: float) -> bool:
        if float(np.max(np.abs(arm.qd))) > 1e-9:
            StopMotion(arm.acc_max.min()).step(arm, dt)
        return False


# --------------------------------------------------------------------------
# the arm
# --------------------------------------------------------------------------


class SimulatedArm:
    """Joint state of the emulated arm and the motion that drives it.

    ``q``/``qd``/``qdd`` are radians, rad/s, rad/s^2.  ``limit_violation``
    is set (to a message) when a streamed motion would leave the joint
    limits; the arm is then clamped at the limit and stopped, and the
    controller turns it into a protective stop.
    """

    def __init__(self, q0: Sequence[float], model: RobotModel = UR10):
        self.model = model
        self.q = np.asarray(q0, dtype=float).copy()
        if self.q.shape != (6,):
            raise ValueError("q0 must have 6 joint angles")
        self.qd = np.zeros(6)
        self.qdd = np.zeros(6)
        self.vel_max = np.asarray(model.vel_max, dtype=float)
        self.acc_max = np.asarray(model.acc_max, dtype=float)
        self.q_lower = np.asarray(model.q_lower, dtype=float)
        self.q_upper = np.asarray(model.q_upper, dtype=float)
        self.motion: Motion | None = None
        self.limit_violation = ""

    def set_state(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> None:
        self.q = np.asarray(q, dtype=float)
        self.qd = np.asarray(qd, dtype=float)
        self.qdd = np.asarray(qdd, dtype=float)

    def start(self, motion: Motion | None) -> None:
        """Replace the current motion (None: hold, decelerating if moving)."""
        self.motion = motion

    @property
    def moving(self) -> bool:
        return float(np.max(np.abs(self.qd))) > 1e-6

    def step(self, dt: float, speed_fraction: float = 1.0) -> bool:
        """Advance by ``dt`` seconds; returns True when the motion just finished."""
        m = self.motion
        if m is None:
            if self.moving:
                StopMotion(float(self.acc_max.min())).step(self, dt)
            else:
                self.qd = np.zeros(6)
                self.qdd = np.zeros(6)
            return False
        finished = m.step(self, dt * speed_fraction if m.scaled else dt)
        lo_hit = self.q < self.q_lower
        hi_hit = self.q > self.q_upper
        if np.any(lo_hit) or np.any(hi_hit):
            j = int(np.argmax(lo_hit | hi_hit))
            self.q = np.clip(self.q, self.q_lower, self.q_upper)
            self.qd = np.zeros(6)
            self.qdd = np.zeros(6)
            self.limit_violation = f"joint {j} reached its position limit"
            self.motion = None
            return True
        if finished:
            self.motion = None
        return finished

    def move_by_hand(self, q: Sequence[float]) -> None:
        """Set the joints directly (teach mode only; the caller checks)."""
        self.q = np.clip(np.asarray(q, dtype=float), self.q_lower, self.q_upper)
        self.qd = np.zeros(6)
        self.qdd = np.zeros(6)

    def jacobian(self, tcp_offset: Sequence[float], h: float = 1e-6) -> np.ndarray:
        """Numerical geometric Jacobian of the TCP (6x6: linear rows, then angular)."""
        T0 = fk(self.q, self.model) @ pose_to_matrix(tcp_offset)
        J = np.zeros((6, 6))
        for i in range(6):
            dq = self.q.copy()
            dq[i] += h
            T1 = fk(dq, self.model) @ pose_to_matrix(tcp_offset)
            J[:3, i] = (T1[:3, 3] - T0[:3, 3]) / h
            J[3:, i] = matrix_to_rotvec(T1[:3, :3] @ T0[:3, :3].T) / h
        return J
