"""The emulated controller's state, without any networking.

:class:`ControllerCore` holds what the RTDE, script and dashboard services
read and write: the arm, the RTDE registers and I/O, the robot, safety and
program states, the running program, the watchdog and the injected faults.
It advances in fixed ticks (:meth:`ControllerCore.tick`), as the real
controller's 125 Hz (CB3) / 500 Hz (e-Series) loop does.

All public methods take ``self.lock``; the network loop holds it while it
applies a batch of packages and runs a tick, so tests may call the fault
and query methods from any thread.

Units: seconds, radians, rad/s, rad/s^2, metres, kilograms.
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any

import numpy as np

from robots.kinematics import fk_all
from robots.models import UR10, RobotModel
from robots.ursim.arm import SimulatedArm, StopMotion, matrix_to_rotvec, rotvec_to_matrix, tcp_pose
from robots.ursim.contact import CONTACT_STIFFNESS, ContactModel
from robots.ursim.script import make_program

log = logging.getLogger("robots.ursim")


class RuntimeState(IntEnum):
    """RTDE ``runtime_state`` (program state)."""

    STOPPING = 0
    STOPPED = 1
    PLAYING = 2
    PAUSING = 3
    PAUSED = 4
    RESUMING = 5


class RobotMode(IntEnum):
    """RTDE ``robot_mode``."""

    NO_CONTROLLER = -1
    DISCONNECTED = 0
    CONFIRM_SAFETY = 1
    BOOTING = 2
    POWER_OFF = 3
    POWER_ON = 4
    IDLE = 5
    BACKDRIVE = 6
    RUNNING = 7
    UPDATING_FIRMWARE = 8


class SafetyMode(IntEnum):
    """RTDE ``safety_mode``."""

    NORMAL = 1
    REDUCED = 2
    PROTECTIVE_STOP = 3
    RECOVERY = 4
    SAFEGUARD_STOP = 5
    SYSTEM_EMERGENCY_STOP = 6
    ROBOT_EMERGENCY_STOP = 7
    VIOLATION = 8
    FAULT = 9


# bit numbers of RTDE safety_status_bits
SAFETY_BIT_NORMAL = 0
SAFETY_BIT_REDUCED = 1
SAFETY_BIT_PROTECTIVE_STOPPED = 2
SAFETY_BIT_RECOVERY = 3
SAFETY_BIT_SAFEGUARD_STOPPED = 4
SAFETY_BIT_SYSTEM_EMERGENCY_STOPPED = 5
SAFETY_BIT_ROBOT_EMERGENCY_STOPPED = 6
SAFETY_BIT_EMERGENCY_STOPPED = 7
SAFETY_BIT_VIOLATION = 8
SAFETY_BIT_FAULT = 9
SAFETY_BIT_STOPPED_DUE_TO_SAFETY = 10

# bit numbers of RTDE robot_status_bits
ROBOT_BIT_POWER_ON = 0
ROBOT_BIT_PROGRAM_RUNNING = 1
ROBOT_BIT_TEACH_BUTTON_PRESSED = 2
ROBOT_BIT_POWER_BUTTON_PRESSED = 3

JOINT_MODE_RUNNING = 253
JOINT_MODE_POWER_OFF = 239
JOINT_MODE_IDLE = 255

#: Names of the ur_rtde control-script command ids (``input_int_register_0``).
COMMAND_NAMES: dict[int, str] = {
    0: "NO_CMD",
    1: "MOVEJ",
    2: "MOVEJ_IK",
    3: "MOVEL",
    4: "MOVEL_FK",
    5: "MOVEC",
    6: "FORCE_MODE",
    7: "FORCE_MODE_STOP",
    8: "ZERO_FT_SENSOR",
    9: "SPEEDJ",
    10: "SPEEDL",
    11: "SERVOJ",
    12: "SERVOC",
    13: "SET_STD_DIGITAL_OUT",
    14: "SET_TOOL_DIGITAL_OUT",
    15: "SPEED_STOP",
    16: "SERVO_STOP",
    17: "SET_PAYLOAD",
    18: "TEACH_MODE",
    19: "END_TEACH_MODE",
    20: "FORCE_MODE_SET_DAMPING",
    21: "FORCE_MODE_SET_GAIN_SCALING",
    22: "SET_SPEED_SLIDER",
    23: "SET_STD_ANALOG_OUT",
    24: "SERVOL",
    25: "TOOL_CONTACT",
    26: "GET_STEPTIME",
    27: "GET_ACTUAL_JOINT_POSITIONS_HISTORY",
    28: "GET_TARGET_WAYPOINT",
    29: "SET_TCP",
    30: "GET_INVERSE_KINEMATICS_ARGS",
    31: "PROTECTIVE_STOP",
    32: "MOVEP",
    33: "STOPL",
    34: "STOPJ",
    35: "SET_WATCHDOG",
    36: "IS_POSE_WITHIN_SAFETY_LIMITS",
    37: "IS_JOINTS_WITHIN_SAFETY_LIMITS",
    38: "GET_JOINT_TORQUES",
    39: "POSE_TRANS",
    40: "GET_TCP_OFFSET",
    41: "JOG_START",
    42: "JOG_STOP",
    43: "GET_FORWARD_KINEMATICS_DEFAULT",
    44: "GET_FORWARD_KINEMATICS_ARGS",
    45: "MOVE_PATH",
    46: "GET_INVERSE_KINEMATICS_DEFAULT",
    47: "IS_STEADY",
    48: "SET_CONF_DIGITAL_OUT",
    49: "SET_INPUT_INT_REGISTER",
    50: "SET_INPUT_DOUBLE_REGISTER",
    51: "MOVE_UNTIL_CONTACT",
    52: "FREEDRIVE_MODE",
    53: "END_FREEDRIVE_MODE",
    54: "GET_FREEDRIVE_STATUS",
    55: "SET_EXTERNAL_FORCE_TORQUE",
    56: "FT_RTDE_INPUT_ENABLE",
    57: "ENABLE_EXTERNAL_FT_SENSOR",
    58: "GET_ACTUAL_TOOL_FLANGE_POSE",
    59: "SET_GRAVITY",
    60: "GET_INVERSE_KINEMATICS_HAS_SOLUTION_DEFAULT",
    61: "GET_INVERSE_KINEMATICS_HAS_SOLUTION_ARGS",
    62: "START_CONTACT_DETECTION",
    63: "STOP_CONTACT_DETECTION",
    64: "READ_CONTACT_DETECTION",
    65: "SET_TARGET_PAYLOAD",
    66: "DIRECT_TORQUE",
    67: "GET_MASS_MATRIX",
    68: "GET_CORIOLIS_AND_CENTRIFUGAL_TORQUES",
    69: "GET_TARGET_JOINT_ACCELERATIONS",
    70: "GET_JACOBIAN",
    71: "GET_JACOBIAN_TIME_DERIVATIVE",
    99: "WATCHDOG",
    254: "INTERNAL",
    255: "STOP_SCRIPT",
}


@dataclass(frozen=True)
class CommandRecord:
    """One command the emulated control script took from the registers.

    ``t`` is controller time (s); ``args`` the decoded register values.
    """

    t: float
    cmd: int
    name: str
    args: dict[str, Any] = field(default_factory=dict)


@dataclass
class Trigger:
    """A fault armed to fire at a controller time and/or joint position.

    With both ``at_time`` and ``at_q`` the fault fires when both hold.
    ``at_q`` fires when the arm passes within ``tol`` (rad, max-norm) of it.
    """

    kind: str
    action: Callable[[], None]
    at_time: float | None = None
    at_q: np.ndarray | None = None
    tol: float = 0.02
    fired: bool = False

    def due(self, t: float, q_prev: np.ndarray, q: np.ndarray) -> bool:
        if self.at_time is not None and t + 1e-12 < self.at_time:
            return False
        if self.at_q is not None:
            # closest point of the tick's segment [q_prev, q] to at_q
            d = q - q_prev
            dd = float(d @ d)
            u = 0.0 if dd < 1e-18 else min(1.0, max(0.0, float((self.at_q - q_prev) @ d) / dd))
            if float(np.max(np.abs(q_prev + u * d - self.at_q))) > self.tol:
                return False
        return True


class ControllerCore:
    """State of the emulated UR controller (see module doc).

    Parameters are documented on :class:`robots.ursim.URControllerEmulator`.
    """

    def __init__(
        self,
        q0: Sequence[float],
        *,
        model: RobotModel = UR10,
        rate: float = 125.0,
        controller_version: tuple[int, int, int, int] = (3, 15, 7, 106331),
        tcp_offset: Sequence[float] = (0.0,) * 6,
        stop_deceleration: float = 15.0,
        script_start_delay: float = 0.05,
        protective_stop_unlock_delay: float = 0.0,
        serial_number: str = "2018300001",
        robot_model_name: str = "UR10",
        remote_control: bool = True,
        contact_stiffness: float = CONTACT_STIFFNESS,
    ):
        self.lock = threading.RLock()
        self.model = model
        self.rate = float(rate)
        self.dt = 1.0 / self.rate
        self.controller_version = tuple(int(v) for v in controller_version)
        self.stop_deceleration = float(stop_deceleration)
        self.script_start_delay = float(script_start_delay)
        self.protective_stop_unlock_delay = float(protective_stop_unlock_delay)
        self.serial_number = serial_number
        self.robot_model_name = robot_model_name
        self.remote_control = remote_control

        self.arm = SimulatedArm(q0, model)
        self.tcp_offset = [float(v) for v in tcp_offset]
        self.time = 0.0
        self.tick_count = 0

        self.in_int = [0] * 48
        self.in_double = [0.0] * 48
        self.out_int = [0] * 48
        self.out_double = [0.0] * 48
        self.in_bits = 0  # input bit registers 0..127
        self.out_bits = 0  # output bit registers 0..127
        self.external_force_torque = [0.0] * 6
        self.digital_out = 0  # bits 0-7 standard, 8-15 configurable, 16-17 tool
        self.digital_in = 0
        self.analog_out = [0.0, 0.0]
        self.analog_io_types = 0
        self.speed_fraction = 1.0
        self.payload_mass = 0.0
        self.payload_cog = [0.0, 0.0, 0.0]
        self.payload_inertia = [0.0] * 6

        self.robot_mode = RobotMode.RUNNING
        self.safety_mode = SafetyMode.NORMAL
        self.runtime_state = RuntimeState.STOPPED
        self.teach_mode = False
        self.protective_stop_time: float | None = None
        self._estop_pending_power_off = False

        self.program: Any = None  # robots.ursim.script.Program
        self.program_name = "<none>"
        self.last_program_text: str | None = None
        self._pending_program: tuple[float, Any] | None = None

        self.commands: list[CommandRecord] = []
        self.events: list[tuple[float, str]] = []
        self.scripts: list[str] = []
        self.triggers: list[Trigger] = []
        self.watchdog: tuple[str, float, float] | None = None  # (field, min_freq, armed_at)
        #: command name -> action run (once, under the lock) when the control script next takes it,
        #: before it answers; see ``URControllerEmulator.go_silent``.
        self.command_hooks: dict[str, Callable[[], None]] = {}
        self.field_updates: dict[str, float] = {}
        self.history: collections.deque[np.ndarray] = collections.deque(maxlen=int(self.rate * 10) + 1)
        self._q_prev = self.arm.q.copy()
        self._tcp_prev = np.asarray(tcp_pose(self.arm.q, self.tcp_offset, model))
        self._tcp_speed = np.zeros(6)
        #: Contact surfaces, tool box and the wrist reading (:mod:`robots.ursim.contact`).
        self.contact = ContactModel(contact_stiffness)
        self.contact.update(self._tcp_prev[:3])

    # ------------------------------------------------------------------ log

    def event(self, msg: str) -> None:
        """Record (and log) something that happened, stamped with controller time."""
        self.events.append((self.time, msg))
        log.info("[%8.3f] %s", self.time, msg)

    def record_command(self, cmd: int, args: dict[str, Any]) -> None:
        name = COMMAND_NAMES.get(cmd, f"CMD_{cmd}")
        self.commands.append(CommandRecord(self.time, cmd, name, args))
        hook = self.command_hooks.pop(name, None)
        if hook is not None:
            hook()

    # ---------------------------------------------------------- RTDE inputs

    def write_inputs(self, values: dict[str, Any]) -> None:
        """Apply one RTDE input data package (variable name -> value)."""
        with self.lock:
            now = self.time
            for name, v in values.items():
                self.field_updates[name] = now
                if name.startswith("input_int_register_"):
                    self.in_int[int(name.rsplit("_", 1)[1])] = int(v)
                elif name.startswith("input_double_register_"):
                    self.in_double[int(name.rsplit("_", 1)[1])] = float(v)
                elif name.startswith("input_bit_register_"):
                    i = int(name.rsplit("_", 1)[1])
                    self.in_bits = (self.in_bits | (1 << i)) if v else (self.in_bits & ~(1 << i))
                elif name == "input_bit_registers0_to_31":
                    self.in_bits = (self.in_bits & ~0xFFFFFFFF) | (int(v) & 0xFFFFFFFF)
                elif name == "input_bit_registers32_to_63":
                    self.in_bits = (self.in_bits & ~(0xFFFFFFFF << 32)) | ((int(v) & 0xFFFFFFFF) << 32)
                elif name == "external_force_torque":
                    self.external_force_torque = [float(x) for x in v]
            self._apply_io(values)

    def _apply_io(self, v: dict[str, Any]) -> None:
        def masked(mask_name: str, value_name: str, shift: int, width: int) -> None:
            if mask_name in v and value_name in v:
                mask = (int(v[mask_name]) & ((1 << width) - 1)) << shift
                val = (int(v[value_name]) << shift) & mask
                self.digital_out = (self.digital_out & ~mask) | val

        masked("standard_digital_output_mask", "standard_digital_output", 0, 8)
        masked("configurable_digital_output_mask", "configurable_digital_output", 8, 8)
        masked("tool_digital_output_mask", "tool_digital_output", 16, 2)
        if int(v.get("speed_slider_mask", 0)) == 1 and "speed_slider_fraction" in v:
            self.speed_fraction = min(1.0, max(0.0, float(v["speed_slider_fraction"])))
        if "standard_analog_output_mask" in v:
            mask = int(v["standard_analog_output_mask"])
            typ = int(v.get("standard_analog_output_type", 0))
            for i in (0, 1):
                if mask & (1 << i):
                    key = f"standard_analog_output_{i}"
                    if key in v:
                        self.analog_out[i] = float(v[key])
                    # analog_io_types bits 2,3: standard outputs 0,1 (1 = voltage)
                    bit = 1 << (2 + i)
                    if typ & (1 << i):
                        self.analog_io_types |= bit
                    else:
                        self.analog_io_types &= ~bit

    # ------------------------------------------------------------- programs

    def load_program(self, text: str, source: str = "script") -> None:
        """A script arrived on a script port: replace the running program.

        The running program is stopped at once; the new one starts
        ``script_start_delay`` seconds later (the controller compiles it),
        provided the arm is powered, brakes released and safety normal.
        """
        with self.lock:
            self.scripts.append(text)
            prog = make_program(text, self)
            if prog.secondary:
                self.event(f"secondary program '{prog.name}' received on {source}")
                prog.run_secondary()
                return
            self.event(f"program '{prog.name}' received on {source} ({len(text)} bytes)")
            if self.program is not None and self.runtime_state in (RuntimeState.PLAYING, RuntimeState.PAUSED):
                self.stop_program("replaced by a new program")
            self.last_program_text = text
            self._pending_program = (self.time + self.script_start_delay, prog)

    def _start_pending(self) -> None:
        if self._pending_program is None or self.time + 1e-12 < self._pending_program[0]:
            return
        _, prog = self._pending_program
        self._pending_program = None
        if self.robot_mode != RobotMode.RUNNING or self.safety_mode != SafetyMode.NORMAL:
            self.event(
                f"program '{prog.name}' not started: robot not ready "
                f"(robot mode {self.robot_mode.name}, safety {self.safety_mode.name})"
            )
            self.program = prog
            self.program_name = prog.name
            self.runtime_state = RuntimeState.STOPPED
            return
        self.program = prog
        self.program_name = prog.name
        self.runtime_state = RuntimeState.PLAYING
        self.event(f"program '{prog.name}' running")
        prog.on_start()

    def stop_program(self, reason: str) -> None:
        """Stop the running program (the arm decelerates to rest)."""
        with self.lock:
            self._pending_program = None
            if self.runtime_state == RuntimeState.STOPPED and self.program is None:
                return
            was = self.runtime_state
            if self.program is not None:
                self.program.on_stop()
            self.runtime_state = RuntimeState.STOPPED
            self.teach_mode = False
            self.watchdog = None
            if self.arm.motion is not None or self.arm.moving:
                self.arm.start(StopMotion(self.stop_deceleration, limit=False))
            if was != RuntimeState.STOPPED:
                self.event(f"program stopped: {reason}")

    def program_finished(self, reason: str = "program ended") -> None:
        """The program reached its end (or hit a runtime error)."""
        self.stop_program(reason)

    def pause_program(self, reason: str) -> None:
        with self.lock:
            if self.runtime_state != RuntimeState.PLAYING:
                return
            if self.program is not None:
                self.program.on_pause()
            self.runtime_state = RuntimeState.PAUSED
            self.event(f"program paused: {reason}")

    def play_program(self) -> bool:
        """Dashboard ``play``: resume a paused program or restart the last one."""
        with self.lock:
            if self.robot_mode != RobotMode.RUNNING or self.safety_mode != SafetyMode.NORMAL:
                return False
            if self.runtime_state == RuntimeState.PAUSED and self.program is not None:
                self.runtime_state = RuntimeState.PLAYING
                self.program.on_resume()
                self.event("program resumed")
                return True
            if self.runtime_state == RuntimeState.PLAYING:
                return True
            if self.last_program_text is None:
                return False
            self._pending_program = (self.time, make_program(self.last_program_text, self))
            self._start_pending()
            # _start_pending() sets runtime_state, which mypy still narrows from the checks above.
            return self.runtime_state == RuntimeState.PLAYING  # type: ignore[comparison-overlap]

    # --------------------------------------------------------------- safety

    def protective_stop(self, reason: str = "protective stop") -> None:
        """Enter a protective stop: the arm stops, the program pauses."""
        with self.lock:
            if self.safety_mode == SafetyMode.PROTECTIVE_STOP:
                return
            if self.safety_mode in (SafetyMode.ROBOT_EMERGENCY_STOP, SafetyMode.SYSTEM_EMERGENCY_STOP):
                return
            self.safety_mode = SafetyMode.PROTECTIVE_STOP
            self.protective_stop_time = self.time
            self.teach_mode = False
            self.arm.start(StopMotion(self.stop_deceleration, limit=False))
            self.event(f"PROTECTIVE STOP: {reason}")
            self.pause_program("protective stop")

    def unlock_protective_stop(self) -> tuple[bool, str]:
        """Dashboard ``unlock protective stop``; returns (ok, reply)."""
        with self.lock:
            if self.safety_mode != SafetyMode.PROTECTIVE_STOP:
                return True, "Protective stop releasing"
            assert self.protective_stop_time is not None
            if self.time - self.protective_stop_time < self.protective_stop_unlock_delay:
                return False, (
                    f"Cannot unlock protective stop until {self.protective_stop_unlock_delay:g}s after "
                    "occurrence. Always inspect cause of protective stop before unlocking"
                )
            self.safety_mode = SafetyMode.NORMAL
            self.protective_stop_time = None
            self.event("protective stop released (the program stays paused)")
            return True, "Protective stop releasing"

    def emergency_stop(self, reason: str = "emergency stop button pressed") -> None:
        """Robot emergency stop: arm stops (category 1), program stops, power off."""
        with self.lock:
            self.safety_mode = SafetyMode.ROBOT_EMERGENCY_STOP
            self.teach_mode = False
            self.arm.start(StopMotion(self.stop_deceleration, limit=False))
            self.event(f"EMERGENCY STOP: {reason}")
            if self.runtime_state != RuntimeState.STOPPED or self.program is not None:
                if self.program is not None:
                    self.program.on_stop()
                self.runtime_state = RuntimeState.STOPPED
                self.watchdog = None
                self.event("program stopped: emergency stop")
            self._estop_pending_power_off = True

    def release_emergency_stop(self) -> None:
        """Release the e-stop button: safety normal, arm stays powered off."""
        with self.lock:
            if self.safety_mode in (SafetyMode.ROBOT_EMERGENCY_STOP, SafetyMode.SYSTEM_EMERGENCY_STOP):
                self.safety_mode = SafetyMode.NORMAL
                self.event("emergency stop released (power on and brake release needed)")

    def power_on(self) -> None:
        with self.lock:
            if self.robot_mode in (RobotMode.POWER_OFF, RobotMode.POWER_ON):
                self.robot_mode = RobotMode.IDLE
                self.event("power on")

    def power_off(self) -> None:
        with self.lock:
            self.stop_program("power off")
            self.robot_mode = RobotMode.POWER_OFF
            self.event("power off")

    def brake_release(self) -> None:
        with self.lock:
            if self.robot_mode in (RobotMode.IDLE, RobotMode.POWER_ON):
                self.robot_mode = RobotMode.RUNNING
                self.event("brake release")

    def set_watchdog(self, field_name: str, min_frequency: float) -> None:
        """``rtde_set_watchdog(field, min_frequency, "stop")``."""
        with self.lock:
            if min_frequency <= 0:
                self.watchdog = None
                self.event("RTDE watchdog disabled")
                return
            self.watchdog = (field_name, float(min_frequency), self.time)
            self.event(f"RTDE watchdog on {field_name}: at least {min_frequency:g} Hz, action stop")

    # ----------------------------------------------------------------- tick

    def add_trigger(self, trig: Trigger) -> None:
        with self.lock:
            self.triggers.append(trig)

    def tick(self, dt: float | None = None) -> None:
        """Advance the controller by one cycle of ``dt`` seconds (default 1/rate)."""
        dt = self.dt if dt is None else float(dt)
        with self.lock:
            q_before = self.arm.q.copy()
            self._start_pending()
            if self.runtime_state == RuntimeState.PLAYING and self.program is not None:
                self.program.tick()
            motion = self.arm.motion
            self.arm.step(dt, self.speed_fraction)
            err = getattr(motion, "error", "") if motion is not None else ""
            if err and self.arm.motion is None:
                motion.error = ""  # type: ignore[union-attr]  # err is set: a motion with an error
                self.event(f"runtime error: {err}")
                self.stop_program(err)
            if self.arm.limit_violation:
                msg = self.arm.limit_violation
                self.arm.limit_violation = ""
                self.protective_stop(msg)
            if self._estop_pending_power_off and not self.arm.moving:
                self._estop_pending_power_off = False
                self.robot_mode = RobotMode.POWER_OFF
            self._check_watchdog()
            self.time += dt
            self.tick_count += 1
            for trig in self.triggers:
                if not trig.fired and trig.due(self.time, q_before, self.arm.q):
                    trig.fired = True
                    self.event(f"fault injected: {trig.kind}")
                    trig.action()
            self.triggers = [t for t in self.triggers if not t.fired]
            self.history.append(self.arm.q.copy())
            tcp = np.asarray(tcp_pose(self.arm.q, self.tcp_offset, self.model))
            lin = (tcp[:3] - self._tcp_prev[:3]) / dt
            dR = rotvec_to_matrix(tcp[3:]) @ rotvec_to_matrix(self._tcp_prev[3:]).T
            self._tcp_speed = np.concatenate([lin, matrix_to_rotvec(dR) / dt])
            self._tcp_prev = tcp
            self._q_prev = q_before
            self.contact.update(tcp[:3])

    def _check_watchdog(self) -> None:
        if self.watchdog is None or self.runtime_state != RuntimeState.PLAYING:
            return
        field_name, freq, armed = self.watchdog
        last = max(self.field_updates.get(field_name, armed), armed)
        if self.time - last > 1.0 / freq:
            self.event(f"RTDE watchdog: {field_name} not updated for {self.time - last:.3f} s (minimum {freq:g} Hz)")
            self.stop_program("RTDE input watchdog timeout")

    # ------------------------------------------------------------- outputs

    def safety_status_bits(self) -> int:
        m = self.safety_mode
        bits = 0
        if m == SafetyMode.NORMAL:
            bits |= 1 << SAFETY_BIT_NORMAL
        elif m == SafetyMode.REDUCED:
            bits |= 1 << SAFETY_BIT_REDUCED
        elif m == SafetyMode.PROTECTIVE_STOP:
            bits |= (1 << SAFETY_BIT_PROTECTIVE_STOPPED) | (1 << SAFETY_BIT_STOPPED_DUE_TO_SAFETY)
        elif m == SafetyMode.RECOVERY:
            bits |= 1 << SAFETY_BIT_RECOVERY
        elif m == SafetyMode.SAFEGUARD_STOP:
            bits |= (1 << SAFETY_BIT_SAFEGUARD_STOPPED) | (1 << SAFETY_BIT_STOPPED_DUE_TO_SAFETY)
        elif m == SafetyMode.SYSTEM_EMERGENCY_STOP:
            bits |= (1 << SAFETY_BIT_SYSTEM_EMERGENCY_STOPPED) | (1 << SAFETY_BIT_EMERGENCY_STOPPED)
            bits |= 1 << SAFETY_BIT_STOPPED_DUE_TO_SAFETY
        elif m == SafetyMode.ROBOT_EMERGENCY_STOP:
            bits |= (1 << SAFETY_BIT_ROBOT_EMERGENCY_STOPPED) | (1 << SAFETY_BIT_EMERGENCY_STOPPED)
            bits |= 1 << SAFETY_BIT_STOPPED_DUE_TO_SAFETY
        elif m == SafetyMode.VIOLATION:
            bits |= 1 << SAFETY_BIT_VIOLATION
        elif m == SafetyMode.FAULT:
            bits |= 1 << SAFETY_BIT_FAULT
        return bits

    def robot_status_bits(self) -> int:
        bits = 0
        if self.robot_mode in (RobotMode.POWER_ON, RobotMode.IDLE, RobotMode.RUNNING, RobotMode.BACKDRIVE):
            bits |= 1 << ROBOT_BIT_POWER_ON
        if self.runtime_state == RuntimeState.PLAYING:
            bits |= 1 << ROBOT_BIT_PROGRAM_RUNNING
        return bits

    def outputs(self) -> dict[str, Any]:
        """Values of the non-register RTDE outputs at the current tick."""
        arm = self.arm
        q = [float(v) for v in arm.q]
        qd = [float(v) for v in arm.qd]
        qdd = [float(v) for v in arm.qdd]
        tcp = [float(v) for v in self._tcp_prev]
        powered = self.robot_mode in (RobotMode.RUNNING, RobotMode.IDLE, RobotMode.POWER_ON, RobotMode.BACKDRIVE)
        jm = (
            JOINT_MODE_RUNNING
            if self.robot_mode == RobotMode.RUNNING
            else (JOINT_MODE_IDLE if powered else JOINT_MODE_POWER_OFF)
        )
        frames = fk_all(arm.q, self.model)
        elbow = [float(v) for v in frames[2][:3, 3]]
        zeros6 = [0.0] * 6
        speed = [float(v) for v in self._tcp_speed]
        return {
            "timestamp": self.time,
            "target_q": q,
            "target_qd": qd,
            "target_qdd": qdd,
            "target_current": zeros6,
            "target_moment": zeros6,
            "actual_q": q,
            "actual_qd": qd,
            "actual_qdd": qdd,
            "actual_current": zeros6,
            "actual_moment": zeros6,
            "joint_control_output": zeros6,
            "actual_TCP_pose": tcp,
            "actual_TCP_speed": speed,
            "actual_TCP_force": self.contact.reading(),
            "target_TCP_pose": tcp,
            "target_TCP_speed": speed,
            "actual_digital_input_bits": self.digital_in,
            "joint_temperatures": [30.0] * 6,
            "actual_execution_time": 0.5,
            "robot_mode": int(self.robot_mode),
            "joint_mode": [jm] * 6,
            "safety_mode": int(self.safety_mode),
            "safety_status": int(self.safety_mode),
            "actual_tool_accelerometer": [0.0, 0.0, 9.81],
            "speed_scaling": 1.0,  # the trajectory limiter; the slider is target_speed_fraction
            "target_speed_fraction": self.speed_fraction,
            "actual_momentum": 0.0,
            "actual_main_voltage": 48.0,
            "actual_robot_voltage": 48.0 if powered else 0.0,
            "actual_robot_current": 0.5 if powered else 0.0,
            "actual_joint_voltage": [48.0 if powered else 0.0] * 6,
            "actual_digital_output_bits": self.digital_out,
            "runtime_state": int(self.runtime_state),
            "elbow_position": elbow,
            "elbow_velocity": [0.0, 0.0, 0.0],
            "robot_status_bits": self.robot_status_bits(),
            "safety_status_bits": self.safety_status_bits(),
            "analog_io_types": self.analog_io_types,
            "standard_analog_input0": 0.0,
            "standard_analog_input1": 0.0,
            "standard_analog_output0": self.analog_out[0],
            "standard_analog_output1": self.analog_out[1],
            "io_current": 0.0,
            "euromap67_input_bits": 0,
            "euromap67_output_bits": 0,
            "euromap67_24V_voltage": 0.0,
            "euromap67_24V_current": 0.0,
            "tool_mode": 0,
            "tool_analog_input_types": 0,
            "tool_analog_input0": 0.0,
            "tool_analog_input1": 0.0,
            "tool_output_voltage": 24,
            "tool_output_current": 0.0,
            "tool_temperature": 30.0,
            "tool_output_mode": 0,
            "tool_digital_output0_mode": 0,
            "tool_digital_output1_mode": 0,
            "tcp_force_scalar": 0.0,
            "output_bit_registers0_to_31": self.out_bits & 0xFFFFFFFF,
            "output_bit_registers32_to_63": (self.out_bits >> 32) & 0xFFFFFFFF,
            "input_bit_registers0_to_31": self.in_bits & 0xFFFFFFFF,
            "input_bit_registers32_to_63": (self.in_bits >> 32) & 0xFFFFFFFF,
            "payload": self.payload_mass,
            "payload_cog": list(self.payload_cog),
            "payload_inertia": list(self.payload_inertia),
            "script_control_line": 0,
            "ft_raw_wrench": zeros6,
            "joint_position_deviation_ratio": 0.0,
            "collision_detection_ratio": 0.0,
            "actual_robot_energy_consumed": 0.0,
            "actual_robot_braking_energy_dissipated": 0.0,
        }

    def value_of(self, name: str, base: dict[str, Any]) -> Any:
        """Value of RTDE output ``name`` (registers are read live)."""
        v = base.get(name)
        if v is not None:
            return v
        if name.startswith("output_int_register_"):
            return self.out_int[int(name.rsplit("_", 1)[1])]
        if name.startswith("output_double_register_"):
            return self.out_double[int(name.rsplit("_", 1)[1])]
        if name.startswith("input_int_register_"):
            return self.in_int[int(name.rsplit("_", 1)[1])]
        if name.startswith("input_double_register_"):
            return self.in_double[int(name.rsplit("_", 1)[1])]
        if name.startswith("output_bit_register_"):
            return bool((self.out_bits >> int(name.rsplit("_", 1)[1])) & 1)
        if name.startswith("input_bit_register_"):
            return bool((self.in_bits >> int(name.rsplit("_", 1)[1])) & 1)
        raise KeyError(name)


def poll_until(predicate: Callable[[], bool], timeout: float, poll: float) -> bool:
    """Call ``predicate()`` every ``poll`` s until it is true or ``timeout`` s pass; returns its last value."""
    end = time.monotonic() + timeout
    while True:
        if predicate():
            return True
        if time.monotonic() >= end:
            return False
        time.sleep(poll)
