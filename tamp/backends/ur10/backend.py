"""The real UR10 backend, on ur_rtde (RTDE control, receive and I/O interfaces).

How a trajectory reaches the arm
--------------------------------
1. The measured joint state is read (``getActualQ``) and copied into the
   planning world (the paper's figure 8), with the gripper opening.
2. The trajectory is validated (:func:`tamp.backends.validation.validate_trajectory`):
   joint and velocity limits, continuity with the measured state, and no
   collision in the planning world at the trajectory's margin (its
   ``margin``/``held``/``ignore_fixture`` attributes where it has them, as
   the skills planned it -- see :class:`skills.motion.Trajectory`; a
   trajectory with a ``margin`` also says what it carries, ``held`` None
   meaning nothing; else no contact at all, ``config.margin`` = 0, with the
   world's held block).  A refused
   trajectory raises ``TrajectoryRejected``; nothing is sent.
3. With ``preview`` it is shown in a PyBullet window and, unless ``yes``,
   the operator confirms it on the terminal.
4. It is streamed with ``servoJ`` at the controller rate (125 Hz on a CB3
   UR10, ``frequency``), one target per ``initPeriod``/``waitPeriod``
   cycle, interpolated linearly between the trajectory's samples (the same
   piecewise-linear path the validator checked).  The trajectory clock
   advances by ``dt * getSpeedScalingCombined()`` per cycle, so the stream
   slows down with the pendant's speed slider and the controller's reduced
   mode instead of running ahead of the arm (what ur_robot_driver's scaled
   trajectory controller does).  ``speed_scaling`` from the config is set
   on the slider with ``RTDEIOInterface.setSpeedSlider`` at connection.
   When the last target has been sent, the arm is held at it until it
   settles, then ``servoStop``.
5. Every cycle, before a command is sent, the controller state is checked:
   both RTDE connections up and data fresh, no emergency or protective stop,
   safety mode normal/reduced, robot mode running, the ur_rtde control script
   running, and the tracking error bounded.  The first fault stops the
   stream at once: nothing more is sent, the arm is stopped (the controller
   already stopped it for a safety stop or a stopped script; ``servoStop``
   otherwise) and ``RobotStopped`` / ``ConnectionFailed`` names the fault.
   A ur_rtde watchdog (``watchdog_hz``) makes the controller stop the
   program if the stream stalls, e.g. on a dropped network cable.
   The commands around a stream whose reply ur_rtde waits for without a
   timeout (``setWatchdog``, ``servoStop``, ...) are bounded to
   ``connection.COMMAND_TIMEOUT`` s (:meth:`UR10Backend._command`).

Wrist force/torque and force-guarded placing
--------------------------------------------
:meth:`UR10Backend.wrist_wrench` (the :class:`~tamp.backends.base.SensesWrench`
feature) reads ``getActualTCPForce``: the external wrench on the tool in the
base frame, torques about the controller's TCP (the pendant's TCP); it is
returned in the contract's convention, the wrench the gripper exerts on the
flange, world (= base) frame, torques moved to the flange origin
(``tau_flange = tau_tcp + (p_tcp - p_flange) x F``).  A resting held block
reads its weight (-z); a block pressed onto a surface reads +z.
:meth:`UR10Backend.zero_wrench` is ``zeroFtSensor``.
:meth:`UR10Backend.descend_until_contact` (:class:`~tamp.backends.base.GuardedMotion`)
streams a straight descent with the same servoJ loop and per-cycle fault
checks as a trajectory, reads the force every cycle and stops the stream in
the cycle the force against the motion has risen by
``config.place_force_threshold`` (N); without contact it stops
``config.place_max_push`` (m) past the expected contact.  A reading above
``config.place_force_limit`` (N) is a fault (``RobotStopped``).

Configuration
-------------
:class:`~tamp.backends.ur10_config.UR10Config` (host, speed scaling, gripper
driver, servo and validation settings) from a YAML file, the environment and
the flags of :func:`add_ur10_arguments`; see :mod:`tamp.backends.ur10_config`.
:func:`open_ur10_backend` connects from parsed flags.

Units and frames: metres, radians, seconds; the world frame is the UR base
frame (DH frame 0, the frame of ``actual_TCP_pose``).
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from robots.kinematics import fk, ik
from robots.models import GRIPPERS, UR10
from tamp.backends.base import Backend, Contact, TimedTrajectory
from tamp.backends.grippers import (
    GripperDriver,
)
from tamp.backends.ur10_config import (  # re-exported (see __all__): the CLI imports them from here
    UR10Config,
    load_ur10_config,
    ur10_config_from_args,
)
from tamp.backends.validation import validate_trajectory

if TYPE_CHECKING:  # a type only (the planning world is built on the scene, not on backends)
    from tamp.world import Attachment, PlanningWorld
from tamp.backends.ur10 import connection
from tamp.backends.ur10.connection import (
    ROBOT_MODE_RUNNING,
    ROBOT_MODES,
    RTDE_PORT,
    SAFETY_MODES,
    SCRIPT_STOP_GRACE,
    RtdeInterfaces,
    bounded_wait,
    connect_rtde,
    pose_vector_to_matrix,
    set_speed_slider,
)
from tamp.backends.ur10.gripper import FakeGripper, make_gripper_driver
from tamp.backends.ur10.preview import Confirm, Preview, SimPreview, _ask
from tamp.errors import (
    BackendError,
    ConnectionFailed,
    NotSupported,
    RobotStopped,
    TrajectoryRejected,
)

Validator = Callable[[TimedTrajectory, np.ndarray], None]
Guard = Callable[[], "bool | BackendError"]


@dataclass(frozen=True)
class _Segment:
    """A timed piecewise-linear joint path (a :class:`TimedTrajectory`) built here."""

    t: np.ndarray  # (N,) s
    q: np.ndarray  # (N, 6) rad
    qd: np.ndarray  # (N, 6) rad/s


GRIPPER_CONNECT_TIMEOUT = 5.0
"""How long (s) the gripper driver may take to connect before the gripper counts as stalled."""

_NOTHING: Any = object()  # "nothing held" for UR10Backend.validate (None there means the world's attachment)
_DEFAULT: Any = object()


class UR10Backend(Backend):
    """A UR10 driven by ur_rtde, with a gripper driver (see the module doc for the execution path).

    Connects in the constructor (within about ``config.connect_timeout`` s,
    else ``ConnectionFailed`` naming the host and what to check).
    ``planning_world`` (a :class:`tamp.world.PlanningWorld`) receives the
    measured joint state before every motion and checks collisions during
    validation; it may also be set later (``backend.planning_world = w``).
    ``validator(traj, q_actual)`` replaces the default validation.
    ``gripper`` replaces the configured driver (None: no gripper).
    ``viewer(traj)``/``confirm(prompt) -> bool`` replace the PyBullet window
    and the terminal prompt used with ``config.preview``.  ``interfaces``
    injects already-open ur_rtde interfaces (tests, or a caller's own).
    """

    name = "ur10"
    NOTHING_HELD = _NOTHING  # for validate(held=...): check with nothing in the gripper

    def __init__(
        self,
        config: UR10Config,
        *,
        planning_world: PlanningWorld | None = None,
        validator: Validator | None = None,
        gripper: GripperDriver | None = _DEFAULT,
        viewer: Preview | None = None,
        confirm: Confirm | None = None,
        interfaces: RtdeInterfaces | None = None,
    ):
        self.config = config
        self.planning_world = planning_world
        self._validator = validator
        self._preview = viewer
        self._confirm = confirm or _ask
        self._closed = False
        self._teach = False
        self._mode = "idle"  # "idle" | "servo" | "speed"
        self.commands_sent = 0  # motion commands (servoJ/speedJ) sent, for diagnostics and tests
        self.gripper: GripperDriver | None = None
        self._rtde = interfaces if interfaces is not None else connect_rtde(config)
        self._c, self._r, self._io = self._rtde.control, self._rtde.receive, self._rtde.io
        try:
            if self._io is not None and config.speed_scaling is not None:
                try:
                    set_speed_slider(self._io, config)
                except RuntimeError as exc:
                    raise self._lost("setting the speed slider", str(exc).strip()) from None
                finally:
                    self._io = self._rtde.io = None
            if gripper is _DEFAULT:
                g = config.gripper
                who = f"the {g.driver} gripper of the UR10 at {self.host}"
                hint = "check the gripper's power, cable and the gripper section of the robot config"
                with bounded_wait(GRIPPER_CONNECT_TIMEOUT, f"connecting the gripper ({g.driver})", who=who, hint=hint):
                    self.gripper = make_gripper_driver(config)
            else:
                self.gripper = gripper
        except BaseException:
            self._rtde.disconnect()
            raise
        gm = self.gripper.model if isinstance(self.gripper, FakeGripper) else GRIPPERS.get(config.gripper.driver)
        self._T_flange_tcp = gm.T_flange_tcp if gm is not None else np.eye(4)

    # -- low level -------------------------------------------------------------
    @property
    def host(self) -> str:
        return self.config.host

    def _lost(self, during: str, detail: str = "") -> ConnectionFailed:
        more = f" ({detail})" if detail else ""
        return ConnectionFailed(
            f"lost the connection to the UR controller at {self.host}:{RTDE_PORT} during {during}{more}; "
            "nothing more was sent, so the arm stops at its last target (and the ur_rtde watchdog stops the "
            "program) — check the network cable and the controller, then run the build again"
        )

    def _call(self, iface: str, method: str, *args: Any, during: str = "a command") -> Any:
        """``self._<iface>.<method>(*args)``, turning ur_rtde's exceptions into ConnectionFailed.

        The interface is looked up at call time and never kept in a local
        variable, so a traceback that outlives the call does not keep the
        ur_rtde object (and its threads) alive after :meth:`close`.
        """
        try:
            return getattr(getattr(self, iface), method)(*args)
        except RuntimeError as exc:
            raise self._lost(during, f"{method}: {str(exc).strip()}") from None

    def _command(self, method: str, *args: Any, during: str = "a command") -> Any:
        """``self._c.<method>(*args)`` for a command whose reply ur_rtde waits for, bounded in time.

        ur_rtde waits without a timeout for the control script's answer to
        these (``setWatchdog``, ``servoStop``, ``speedStop``, ``stopJ``,
        ``stopScript``, ``teachMode``, ``endTeachMode``, ``zeroFtSensor``), and
        blocks for minutes when the connection goes silent meanwhile; the
        streamed ``servoJ``/``speedJ`` do not wait.  After
        ``connection.COMMAND_TIMEOUT`` s: ``ConnectionFailed`` naming the host
        and the command; the control interface is then abandoned
        (:func:`~tamp.backends.ur10.connection.call_bounded`): nothing is sent
        through it any more, :meth:`fault` reports the lost connection and
        :meth:`close` leaves it alone.
        """
        if connection.abandoned(self._c):
            raise self._lost(during, f"{method}: an earlier command is still waiting for its answer")
        try:
            return connection.call_bounded(
                getattr(self._c, method), *args, seconds=connection.COMMAND_TIMEOUT, owner=self._c,
                what=f"to ur_rtde's {method} during {during}", who=f"UR controller at {self.host}:{RTDE_PORT}",
                hint="the connection went silent or the controller stalled; nothing more is sent through it "
                "(the ur_rtde watchdog stops the program if it is armed) — check the network cable and the "
                "controller, then run the build again",
            )  # fmt: skip
        except ConnectionFailed:
            self._mode = "idle"
            raise
        except RuntimeError as exc:
            raise self._lost(during, f"{method}: {str(exc).strip()}") from None

    def fault(self, during: str = "a command") -> BackendError | None:
        """The controller fault that forbids motion now, as the error to raise, or None.

        In order: a lost or silent RTDE connection, an emergency stop, a
        protective stop, another non-normal safety mode, a robot mode other
        than running, the ur_rtde control script not running.
        """
        r, c = self._r, self._c
        if connection.abandoned(c):  # a command through it never got its answer
            return self._lost(during, "the control interface stopped answering")
        try:
            if not (r.isConnected() and c.isConnected()):
                return self._lost(during)
            err = self._safety_fault(during)
            if err is not None:
                return err
            rmode = int(r.getRobotMode())
            if rmode != ROBOT_MODE_RUNNING:
                name = ROBOT_MODES.get(rmode, f"robot mode {rmode}")
                return RobotStopped(
                    f"UR10 at {self.host}: the robot is not running ({name}) during {during}; power it on and "
                    "release the brakes on the pendant"
                )
            if not c.isProgramRunning():
                # A safety stop also ends the script, and the control interface may see that
                # before the receive interface's next package carries the safety status: wait
                # a few packages so the cause, not the consequence, is reported.
                deadline = time.monotonic() + SCRIPT_STOP_GRACE
                while time.monotonic() < deadline:
                    time.sleep(0.01)
                    err = self._safety_fault(during)
                    if err is not None:
                        return err
                return RobotStopped(
                    f"UR10 at {self.host}: the ur_rtde control script stopped running during {during} "
                    "(program stopped on the pendant or by another client?); the arm is stopped — run the build again"
                )
        except RuntimeError as exc:
            return self._lost(during, str(exc).strip())
        return None

    def _safety_fault(self, during: str) -> BackendError | None:
        """An emergency stop, a protective stop or another non-normal safety mode, as the error; or None."""
        r = self._r
        if r.isEmergencyStopped():
            return RobotStopped(
                f"UR10 at {self.host}: emergency stop during {during}; the arm is stopped — release the "
                "emergency stop button and re-enable the arm on the pendant, then run the build again"
            )
        if r.isProtectiveStopped():
            return RobotStopped(
                f"UR10 at {self.host}: protective stop during {during}; the arm is stopped — find the cause "
                "(a collision? a limit?), unlock the protective stop on the pendant, then run the build again"
            )
        mode = int(r.getSafetyMode())
        if mode not in (1, 2):
            name = SAFETY_MODES.get(mode, f"safety mode {mode}")
            return RobotStopped(
                f"UR10 at {self.host}: {name} during {during}; the arm is stopped — clear it on the pendant"
            )
        return None

    def check(self, during: str = "a command") -> None:
        """Raise the current controller fault (see :meth:`fault`), if any."""
        err = self.fault(during)
        if err is not None:
            raise err

    def _halt(self) -> None:
        """Stop a motion we are commanding (best effort; the arm may already be stopped).

        Nothing is sent over a lost connection: ur_rtde would try to reconnect
        inside the call and block for good when the controller is gone (the
        watchdog stops the arm then).
        """
        a = self.config.stop_deceleration
        with contextlib.suppress(Exception):
            if connection.abandoned(self._c) or not self._c.isConnected():
                pass
            elif self._mode == "servo":
                self._command("servoStop", a, during="stopping the arm")
            elif self._mode == "speed":
                self._command("speedStop", a, during="stopping the arm")
            else:
                self._command("stopJ", a, during="stopping the arm")
        self._mode = "idle"

    def _stop_for(self, err: BackendError) -> BackendError:
        """Leave the arm stopped after ``err``; returns it for raising.

        A safety stop, a stopped script or a lost connection already stopped
        the arm (or leave us no way to command it), so nothing is sent then.
        """
        if isinstance(err, ConnectionFailed) or (isinstance(err, RobotStopped) and self.fault() is not None):
            self._mode = "idle"
        else:
            self._halt()
        return err

    # -- state -----------------------------------------------------------------
    def joint_positions(self) -> np.ndarray:
        """Measured joint positions (rad), shape (6,)."""
        return np.asarray(self._call("_r", "getActualQ"), dtype=float)

    def joint_velocities(self) -> np.ndarray:
        """Measured joint velocities (rad/s), shape (6,)."""
        return np.asarray(self._call("_r", "getActualQd"), dtype=float)

    def tcp_pose(self) -> np.ndarray:
        """TCP pose (4x4, base frame, m) from the measured joints and the gripper model's TCP offset.

        Computed with this library's kinematics (the planning world's), so it
        does not depend on the TCP configured on the pendant.
        """
        return self.tcp_pose_at(self.joint_positions())

    def tcp_pose_at(self, q: np.ndarray) -> np.ndarray:
        """TCP pose (4x4, base frame, m) at joints ``q`` (rad), with the configured gripper's TCP offset."""
        return cast("np.ndarray", fk(np.asarray(q, dtype=float), UR10) @ self._T_flange_tcp)

    def still_joint_positions(self, *, samples: int = 10, timeout: float = 2.0, tol: float = 1e-3) -> np.ndarray:
        """Mean of the next ``samples`` fresh RTDE joint readings (rad), for measuring with the arm at rest.

        Waits for new packages (distinct timestamps), so a motion just before
        the call is not missed.  Raises ``RobotStopped`` when a joint moved more
        than ``tol`` rad meanwhile, ``ConnectionFailed`` when no data arrives
        within ``timeout`` s.
        """
        readings = [
            self.joint_positions() for _ in self._fresh_packages(samples, during="a measurement", timeout=timeout)
        ]
        q = np.array(readings)
        spread = q.max(axis=0) - q.min(axis=0)
        if np.any(spread > tol):
            j = int(np.argmax(spread))
            raise RobotStopped(
                f"UR10 at {self.host}: the arm moved while measuring (joint {j} by {spread[j]:.4f} rad); hold it still"
            )
        return cast("np.ndarray", q.mean(axis=0))

    def controller_tcp_pose(self) -> np.ndarray:
        """TCP pose (4x4, base frame) as the controller reports it (``getActualTCPPose``, pendant TCP)."""
        return pose_vector_to_matrix(self._call("_r", "getActualTCPPose"))

    def gripper_width(self) -> float:
        if self.gripper is None:
            raise NotSupported(f"the ur10 backend at {self.host} has no gripper driver (gripper.driver: none)")
        return self.gripper.width()

    def use_planning_world(self, world: PlanningWorld) -> None:
        """Validate every trajectory against ``world`` from now on (the build keeps it in sync)."""
        self.planning_world = world

    def sync_planning_world(self) -> np.ndarray:
        """Copy the measured joint state (and finger opening) into the planning world; returns q (rad)."""
        q = self.joint_positions()
        w = self.planning_world
        if w is not None:
            if hasattr(w, "sync") and hasattr(w, "state"):
                w.sync(w.state.with_q(tuple(float(x) for x in q)))
            else:
                w.set_q(q)
            if self.gripper is not None and hasattr(w, "set_opening"):
                w.set_opening(self.gripper.width())
        return q

    # -- validation -------------------------------------------------------------
    def validate(
        self,
        traj: TimedTrajectory,
        q_actual: np.ndarray,
        *,
        held: Attachment | None = None,
        margin: float | None = None,
        ignore_fixture: bool = False,
        check_collisions: bool = True,
    ) -> None:
        """Raise ``TrajectoryRejected`` unless ``traj`` may be sent from ``q_actual`` (rad).

        ``held`` None means the planning world's attachment; pass
        ``UR10Backend.NOTHING_HELD`` to check with nothing held.
        """
        if self._validator is not None:
            self._validator(traj, q_actual)
            return
        w = self.planning_world
        m = self.config.margin if margin is None else margin
        in_collision = explain = None
        if w is not None and check_collisions:
            if held is None:
                held = getattr(w, "attachment", None)
            elif held is _NOTHING:
                held = None

            def in_collision(q: np.ndarray, *, margin: float) -> bool:
                return w.in_collision(q, margin=margin, held=held, ignore_fixture=ignore_fixture)

            if hasattr(w, "describe_collisions"):

                def explain(q: np.ndarray, *, margin: float) -> str:
                    return w.describe_collisions(q, margin=margin, held=held, ignore_fixture=ignore_fixture)

        validate_trajectory(
            traj,
            q_actual,
            model=UR10,
            in_collision=in_collision,
            explain=explain,
            margin=m,
            tol_start=self.config.tol_start,
        )

    # -- motion ----------------------------------------------------------------
    def execute_trajectory(
        self,
        traj: TimedTrajectory,
        *,
        held: Attachment | None = None,
        margin: float | None = None,
        ignore_fixture: bool = False,
        check_collisions: bool = True,
    ) -> None:
        """Validate, optionally preview and confirm, then stream ``traj`` with servoJ; blocks until done.

        ``held``/``margin``/``ignore_fixture``/``check_collisions`` select the
        collision check; each defaults to the trajectory's attribute of that
        name where it has one, else to the planning world's attachment,
        ``config.margin``, False and True.  A trajectory that states its
        ``margin`` (:meth:`skills.motion.Trajectory.checked_with`) states what
        it carries too: its ``held`` None then means nothing held, not the
        world's attachment.
        Raises ``TrajectoryRejected`` (nothing sent), ``RobotStopped`` or
        ``ConnectionFailed`` (the stream stopped at once, the arm stopped).
        """
        self._ensure_open()
        annotated = getattr(traj, "margin", None) is not None
        if margin is None:
            margin = getattr(traj, "margin", None)
        if held is None:
            held = getattr(traj, "held", None)
        ignore_fixture = ignore_fixture or bool(getattr(traj, "ignore_fixture", False))
        check_collisions = check_collisions and bool(getattr(traj, "check_collisions", True))
        self.check("the check before a trajectory")
        q_actual = self.sync_planning_world()
        self.validate(
            traj, q_actual, held=held if held is not None or not annotated else _NOTHING, margin=margin,
            ignore_fixture=ignore_fixture, check_collisions=check_collisions,
        )  # fmt: skip
        if self.config.preview:
            (self._preview or self._default_preview())(traj)
            if not self.config.yes:
                dur = float(np.asarray(traj.t)[-1])
                if not self._confirm(f"Execute this trajectory ({dur:.2f} s) on the UR10 at {self.host}? [y/N] "):
                    raise TrajectoryRejected(
                        "trajectory not confirmed by the operator after the preview; nothing was sent"
                    )
            # The arm may have been moved while the operator looked: check the start again.
            self.check("the check before a trajectory")
            validate_trajectory(traj, self.joint_positions(), model=UR10, tol_start=self.config.tol_start)
        if self._mode == "speed":
            self._halt()
        self._stream(np.asarray(traj.t, dtype=float), np.asarray(traj.q, dtype=float), np.asarray(traj.qd, dtype=float))

    def _default_preview(self) -> Preview:
        w = self.planning_world
        if w is not None and hasattr(w, "preview"):
            return cast("Callable[[TimedTrajectory], None]", w.preview)
        if not isinstance(self._preview, SimPreview):
            g = self.gripper
            self._preview = SimPreview(g.model.name if isinstance(g, FakeGripper) else self.config.gripper.driver)
        return self._preview

    def _stream(self, t: np.ndarray, q: np.ndarray, qd: np.ndarray, *, until: Guard | None = None) -> bool:
        """Stream a timed joint path with servoJ (module doc, steps 4-5); True when ``until`` stopped it.

        ``until()`` is asked every cycle after the fault checks, before the
        next target is sent: True ends the stream there (servoStop), an error
        stops the arm and is raised.
        """
        cfg = self.config
        stopped = False
        dt = 1.0 / cfg.frequency
        T = float(t[-1])
        during = f"a {T:.2f} s trajectory"
        q_end = q[-1]
        vmax = np.asarray(UR10.vel_max)
        s = 0.0  # trajectory time, s
        stalled_since: float | None = None
        last_stamp, last_fresh = None, time.monotonic()
        settle_deadline: float | None = None
        watchdog = cfg.watchdog_hz > 0
        # Every servoJ rewrites the watched command register, so while we stream the
        # watchdog stays quiet; if the stream stops (a crash, a pulled cable) for
        # 1/watchdog_hz s the controller stops the program and with it the arm.
        if watchdog and not self._command("setWatchdog", cfg.watchdog_hz, during=during):
            raise self._stop_for(
                self.fault(during) or RobotStopped(f"UR10 at {self.host}: ur_rtde rejected setWatchdog")
            )
        c, r = self._c, self._r  # cleared in `finally`: see _call
        try:
            while True:
                cycle = c.initPeriod()
                now = time.monotonic()
                err = self.fault(f"{during} at t={s:.2f} s")
                if err is None:
                    stamp = float(r.getTimestamp())
                    if stamp != last_stamp:
                        last_stamp, last_fresh = stamp, now
                    elif now - last_fresh > cfg.stale_data_s:
                        err = self._lost(f"{during} at t={s:.2f} s", f"no RTDE data for {now - last_fresh:.2f} s")
                q_meas = np.asarray(r.getActualQ(), dtype=float) if err is None else None
                if err is None and until is not None:
                    verdict = until()
                    if isinstance(verdict, BackendError):
                        err = verdict
                    elif verdict:
                        stopped = True
                        break
                if err is None and s < T:
                    target = np.array([np.interp(s, t, q[:, j]) for j in range(6)])
                    speed = np.abs([np.interp(s, t, qd[:, j]) for j in range(6)])
                    allowed = cfg.path_tolerance + cfg.lookahead_time * np.minimum(speed, vmax) * 1.5
                    dev = np.abs(q_meas - target)
                    if self._mode == "servo" and np.any(dev > allowed):
                        j = int(np.argmax(dev - allowed))
                        err = RobotStopped(
                            f"UR10 at {self.host}: tracking error {dev[j]:.3f} rad at joint {j} "
                            f"({UR10.joint_names[j]}) exceeds {allowed[j]:.3f} rad during {during} at t={s:.2f} s; "
                            "the arm was stopped — is the arm blocked or in reduced mode?"
                        )
                elif err is None:
                    assert q_meas is not None  # measured whenever err is None
                    target = q_end
                    if settle_deadline is None:
                        settle_deadline = now + cfg.settle_timeout
                    elif np.max(np.abs(q_meas - q_end)) <= cfg.settle_tolerance:
                        break  # q_end has been commanded at least once and the arm is there
                    if now > settle_deadline:
                        j = int(np.argmax(np.abs(q_meas - q_end)))
                        err = RobotStopped(
                            f"UR10 at {self.host}: the arm did not settle at the end of {during} within "
                            f"{cfg.settle_timeout:g} s (joint {j} ({UR10.joint_names[j]}) is "
                            f"{q_meas[j] - q_end[j]:+.4f} rad off); the arm was stopped"
                        )
                if err is None and not (c.isConnected() and r.isConnected()):
                    # Checked again just before sending: nothing goes into a connection ur_rtde knows
                    # is lost.  It cannot close the window where the controller has closed it and
                    # ur_rtde has not noticed yet (docs/real_cell.md, "A dropped connection").
                    err = self._lost(f"{during} at t={s:.2f} s")
                if err is not None:
                    raise self._stop_for(err)
                try:
                    ok = c.servoJ(target.tolist(), 0.0, 0.0, dt, cfg.lookahead_time, cfg.gain)
                except ValueError as exc:  # ur_rtde checks its arguments (std::invalid_argument)
                    raise self._stop_for(
                        RobotStopped(
                            f"UR10 at {self.host}: ur_rtde rejected servoJ during {during}: {exc}; the arm was stopped"
                        )
                    ) from None
                self.commands_sent += 1
                if not ok:
                    err = self.fault(f"{during} at t={s:.2f} s") or RobotStopped(
                        f"UR10 at {self.host}: ur_rtde rejected servoJ during {during} at t={s:.2f} s; "
                        "the arm was stopped"
                    )
                    raise self._stop_for(err)
                self._mode = "servo"
                scale = float(r.getSpeedScalingCombined())
                if scale <= 1e-3:
                    stalled_since = stalled_since or now
                    if now - stalled_since > 60.0:
                        raise self._stop_for(
                            RobotStopped(f"UR10 at {self.host}: speed scaling at 0 for 60 s during {during}; stopped")
                        )
                else:
                    stalled_since = None
                s = min(T, s + dt * min(max(scale, 0.0), 1.0))
                c.waitPeriod(cycle)
        except RuntimeError as exc:  # ur_rtde lost its connection inside a call
            raise self._stop_for(self._lost(f"{during} at t={s:.2f} s", str(exc).strip())) from None
        except KeyboardInterrupt:
            self._halt()
            raise
        finally:
            c = r = None
        self._finish_servo(watchdog)
        return stopped

    def _finish_servo(self, watchdog: bool) -> None:
        during = "the end of a trajectory"
        ok = self._command("servoStop", self.config.stop_deceleration, during=during)
        self._mode = "idle"
        if watchdog:
            # Frequency 0 turns the controller's RTDE watchdog off (idle: no commands stream).
            self._command("setWatchdog", 0.0, during=during)
        if not ok:
            raise self._stop_for(
                self.fault("the end of a trajectory")
                or RobotStopped(f"UR10 at {self.host}: ur_rtde rejected servoStop at the end of a trajectory")
            )

    def command_joint_velocity(self, qd: np.ndarray, *, duration: float) -> None:
        """Hold joint velocities ``qd`` (rad/s) for ``duration`` s with speedJ, then stop.

        Refused (``TrajectoryRejected``, nothing sent) if a velocity exceeds
        the joint's limit or the motion would leave the position limits.
        """
        self._ensure_open()
        qd = np.asarray(qd, dtype=float)
        vmax = np.asarray(UR10.vel_max)
        if qd.shape != (6,) or not np.all(np.isfinite(qd)):
            raise TrajectoryRejected(f"velocity command rejected: qd must be 6 finite values, got {qd!r}")
        if np.any(np.abs(qd) > vmax):
            j = int(np.argmax(np.abs(qd) - vmax))
            raise TrajectoryRejected(
                f"velocity command rejected: joint {j} ({UR10.joint_names[j]}) {qd[j]:.4f} rad/s "
                f"exceeds its limit {vmax[j]:.4f} rad/s"
            )
        self.check("a velocity command")
        q_end = self.sync_planning_world() + qd * duration
        if not UR10.within_limits(q_end):
            raise TrajectoryRejected("velocity command rejected: it would leave the joint position limits")
        if self._mode == "servo":
            self._halt()
        c, dt = self._c, 1.0 / self.config.frequency
        acc = float(np.max(np.asarray(UR10.acc_max)))
        end = time.monotonic() + duration
        try:
            while time.monotonic() < end:
                cycle = c.initPeriod()
                err = self.fault("a velocity command")
                if err is not None:
                    raise self._stop_for(err)
                ok = self._call("_c", "speedJ", qd.tolist(), acc, dt, during="a velocity command")
                self.commands_sent += 1
                self._mode = "speed"
                if not ok:
                    raise self._stop_for(
                        self.fault("a velocity command")
                        or RobotStopped(f"UR10 at {self.host}: ur_rtde rejected speedJ; the arm was stopped")
                    )
                c.waitPeriod(cycle)
        except RuntimeError as exc:  # ur_rtde lost its connection inside a call
            raise self._stop_for(self._lost("a velocity command", str(exc).strip())) from None
        finally:
            c = None
            if self._mode == "speed":
                self._halt()

    # -- wrist force/torque and guarded motion --------------------------------
    def wrist_wrench(self) -> np.ndarray:
        """(6,) force (N) and torque (N m) the gripper exerts on the flange, base frame, about the flange origin.

        From ``getActualTCPForce`` (external wrench on the tool, base frame,
        about the controller's TCP; minus the bias of the last
        :meth:`zero_wrench`), torques moved to the flange origin with the
        controller's TCP pose and this library's flange kinematics.
        """
        raw = np.asarray(self._call("_r", "getActualTCPForce", during="reading the wrist wrench"), dtype=float)
        p_tcp = np.asarray(self._call("_r", "getActualTCPPose", during="reading the wrist wrench"), dtype=float)[:3]
        p_flange = fk(self.joint_positions(), UR10)[:3, 3]
        force = raw[:3]
        return np.concatenate([force, raw[3:] + np.cross(p_tcp - p_flange, force)])

    def zero_wrench(self) -> None:
        """Take the present reading as zero (``zeroFtSensor``; hold the arm still)."""
        self._ensure_open()
        self.check("zeroing the force/torque sensor")
        if not self._command("zeroFtSensor", during="zeroing the force/torque sensor"):
            raise self.fault("zeroing the force/torque sensor") or RobotStopped(
                f"UR10 at {self.host}: ur_rtde rejected zeroFtSensor"
            )
        # The reading arrives on the receive stream, a package or two after the command took
        # effect: wait for two fresh packages so that the next wrist_wrench() is relative to now.
        for _ in self._fresh_packages(2, during="zeroing the force/torque sensor"):
            pass

    def _fresh_packages(self, n: int, *, during: str, timeout: float = 1.0) -> Iterator[None]:
        """Yield once as each of the next ``n`` RTDE packages (newer than now, distinct timestamps) arrives;
        ``ConnectionFailed`` when none arrives within ``timeout`` s of the call."""
        last = self._call("_r", "getTimestamp", during=during)
        deadline = time.monotonic() + timeout
        while n > 0:
            stamp = self._call("_r", "getTimestamp", during=during)
            if stamp != last:
                last, n = stamp, n - 1
                yield
            elif time.monotonic() > deadline:
                raise self._lost(during, f"no RTDE data for {timeout:g} s")
            else:
                time.sleep(0.2 / self.config.frequency)

    def descend_until_contact(
        self,
        q_start: np.ndarray,
        q_contact: np.ndarray,
        *,
        held: Attachment | None = None,
        margin: float = 0.0,
        force_threshold: float | None = None,
        max_push: float | None = None,
        speed: float | None = None,
    ) -> Contact:
        """Descend from ``q_start`` towards ``q_contact`` and up to ``max_push`` m beyond, until contact.

        The TCP goes in a straight line (joint-space interpolation between
        ``q_start``, ``q_contact`` and the IK solution ``max_push`` further
        along the same line: the few millimetres of a place) at ``speed`` m/s
        (default ``config.place_speed``).  Contact: the force against the
        motion direction has risen by ``force_threshold`` N (default
        ``config.place_force_threshold``) over the reading at the start.
        Validated before anything is sent, like a trajectory: the path to
        ``q_contact`` at ``margin`` with ``held`` (None: the planning world's
        attachment), the push beyond it at ``margin - max_push`` (it may go
        that much deeper into what it expects to touch, no deeper); refusals
        raise ``TrajectoryRejected``.  A reading above
        ``config.place_force_limit`` stops the arm (``RobotStopped``); faults
        as for :meth:`execute_trajectory`.  ``NotSupported`` (nothing sent)
        when ``config.place_force_threshold`` is None, or with the ``fake`` gripper driver (a dry run holds
        no block: there is nothing to feel, and the place goes down blind as the arm-only rehearsal it is).
        """
        self._ensure_open()
        cfg = self.config
        if cfg.gripper.driver == "fake":
            raise NotSupported(f"the ur10 backend at {self.host} rehearses with the fake gripper: no block to feel")
        threshold = cfg.place_force_threshold if force_threshold is None else float(force_threshold)
        if threshold is None:
            raise NotSupported(
                f"the ur10 backend at {self.host} has guarded motion turned off (place_force_threshold: null "
                "in the robot config)"
            )
        push = cfg.place_max_push if max_push is None else float(max_push)
        v = cfg.place_speed if speed is None else float(speed)
        limit = cfg.place_force_limit
        if not (0.0 < threshold < limit and push >= 0.0 and v > 0.0):
            raise TrajectoryRejected(
                f"guarded descent rejected: threshold {threshold:g} N (must be in (0, {limit:g}) N), max push "
                f"{push:g} m, speed {v:g} m/s"
            )
        q_start, q_contact = np.asarray(q_start, dtype=float), np.asarray(q_contact, dtype=float)
        T0, T1 = self.tcp_pose_at(q_start), self.tcp_pose_at(q_contact)
        d = T1[:3, 3] - T0[:3, 3]
        length = float(np.linalg.norm(d))
        if length < 1e-4:
            raise TrajectoryRejected("guarded descent rejected: start and expected contact are less than 0.1 mm apart")
        u = d / length
        T2 = T1.copy()
        T2[:3, 3] += u * push
        q_deep = ik(T2 @ np.linalg.inv(self._T_flange_tcp), UR10, seed=q_contact).nearest(q_contact)
        if q_deep is None or float(np.max(np.abs(q_deep - q_contact))) > 0.1:
            raise TrajectoryRejected(
                f"guarded descent rejected: no IK near the expected contact for the {push * 1000:.1f} mm push beyond it"
            )
        during = "a guarded descent"
        self.check(f"the check before {during}")
        q_actual = self.sync_planning_world()
        approach = _segment([q_start, q_contact], [0.0, length / v])
        beyond = _segment([q_contact, q_deep], [0.0, max(push, 1e-4) / v])
        self.validate(approach, q_actual, held=held, margin=margin)
        self.validate(beyond, q_contact, held=held, margin=margin - push)
        path = _segment([q_start, q_contact, q_deep], [0.0, length / v, (length + push) / v])
        f0 = np.asarray(self._call("_r", "getActualTCPForce", during=during), dtype=float)[:3]
        peak = [0.0]

        def rise() -> float:
            f = np.asarray(self._r.getActualTCPForce(), dtype=float)[:3]
            return float(-(f - f0) @ u)

        def guard() -> bool | BackendError:
            f = rise()
            peak[0] = max(peak[0], f)
            if f > limit:
                return RobotStopped(
                    f"UR10 at {self.host}: the wrist force rose by {f:.1f} N during {during}, over the "
                    f"limit of {limit:g} N (place_force_limit); the arm was stopped"
                )
            return f >= threshold

        if self._mode == "speed":
            self._halt()
        contact = self._stream(path.t, path.q, path.qd, until=guard)
        deadline = time.monotonic() + 1.0
        while time.monotonic() < deadline and float(np.max(np.abs(self.joint_velocities()))) > 1e-4:
            time.sleep(1.0 / cfg.frequency)
        q = self.joint_positions()
        T = self.tcp_pose_at(q)
        f = rise()
        return Contact(
            contact=bool(contact), q=q, T_tcp=T, push=float((T[:3, 3] - T1[:3, 3]) @ u), force=f,
            peak_force=max(peak[0], f), wrench=self.wrist_wrench(),
        )  # fmt: skip

    # -- gripper ---------------------------------------------------------------
    def set_gripper(self, width: float, *, force: float | None = None, wait: bool = True) -> None:
        """Move the fingers to ``width`` (m; inf = fully open), pressing at most ``force`` (N)."""
        self._ensure_open()
        if self.gripper is None:
            raise NotSupported(f"the ur10 backend at {self.host} has no gripper driver (gripper.driver: none)")
        self.check("a gripper command")
        if math.isinf(width):
            self.gripper.open(wait=wait)
        else:
            self.gripper.move(width, force, wait=wait)

    # -- teach mode (calibration) ---------------------------------------------
    @contextlib.contextmanager
    def teach_mode(self) -> Iterator[None]:
        """Free-drive the arm by hand inside the block (``teachMode`` / ``endTeachMode``)."""
        self._ensure_open()
        self.check("teach mode")
        if not self._command("teachMode", during="teach mode"):
            raise self.fault("teach mode") or RobotStopped(f"UR10 at {self.host}: ur_rtde refused teach mode")
        self._teach = True
        try:
            yield
        finally:
            self._teach = False
            with contextlib.suppress(Exception):
                self._command("endTeachMode", during="leaving teach mode")

    # -- safety / lifetime -----------------------------------------------------
    def stop(self) -> None:
        """Stop any motion now (servoStop/speedStop/stopJ at ``stop_deceleration``)."""
        if not self._closed:
            self._halt()

    def _ensure_open(self) -> None:
        if self._closed:
            raise BackendError(f"the ur10 backend for {self.host} is closed")

    def close(self) -> None:
        """Stop, end teach mode, disconnect the gripper and ur_rtde (which stops its control script); idempotent."""
        if self._closed:
            return
        self._closed = True
        if self._mode != "idle":
            self._halt()
        if self._teach:
            with contextlib.suppress(Exception):
                self._command("endTeachMode", during="leaving teach mode")
        if self.gripper is not None:
            with contextlib.suppress(Exception):
                self.gripper.disconnect()
        if connection.abandoned(self._c):
            # A command through it never got its answer: ur_rtde may still be inside that call, so the
            # interface is neither disconnected nor destroyed (connection.call_bounded keeps it).
            self._rtde.control = None
        else:
            with contextlib.suppress(Exception):
                if self._c.isConnected() and self._c.isProgramRunning():
                    self._command("stopScript", during="closing the connection")
        self._rtde.disconnect()
        # Drop our references now, so ur_rtde's destructors (which join its threads) run here
        # rather than at some later garbage collection.
        self._rtde = RtdeInterfaces(None, None, None)
        self._c = self._r = self._io = None
        if isinstance(self._preview, SimPreview):
            self._preview.close()


def _segment(q: list[np.ndarray], t: list[float]) -> _Segment:
    """The piecewise-linear joint path through ``q`` (rad) at times ``t`` (s); qd each sample's mean slope."""
    tt, qq = np.asarray(t, dtype=float), np.asarray(q, dtype=float)
    slopes = np.diff(qq, axis=0) / np.diff(tt)[:, None]
    qd = (
        np.vstack([slopes[:1], (slopes[:-1] + slopes[1:]) / 2, slopes[-1:]])
        if len(slopes) > 1
        else np.vstack([slopes, slopes])
    )
    return _Segment(tt, qq, qd)


def open_ur10_backend(
    args_or_config: argparse.Namespace | UR10Config | None = None,
    *,
    planning_world: PlanningWorld | None = None,
    env: Mapping[str, str] = os.environ,
) -> UR10Backend:
    """Connect a :class:`UR10Backend` from parsed CLI flags (see :func:`add_ur10_arguments`) or a config.

    None reads the config file and the environment only.  Raises
    ``ConnectionFailed`` (one line naming the host and what to check) within
    about ``connect_timeout`` s when the controller is unreachable.
    """
    if isinstance(args_or_config, UR10Config):
        config = args_or_config
    elif args_or_config is None:
        config = load_ur10_config(env=env)
    else:
        config = ur10_config_from_args(args_or_config, env=env)
    return UR10Backend(config, planning_world=planning_world)
