"""Programs the emulator runs: URScript is *not* interpreted in general.

Two kinds of program are recognised in what arrives on a script port
(30001/30002/30003):

* **ur_rtde's control script** (``def rtde_control():``).  Its command loop
  is emulated in Python by :class:`RtdeControlProgram`, faithfully to the
  uploaded script's register protocol: the client writes a command id into
  ``input_int_register_0`` (+ offset 24 with ``FLAG_UPPER_RANGE_REGISTERS``)
  and arguments into ``input_double_register_*`` / ``input_int_register_1..``;
  the script answers ``1`` (ready) / ``2`` (done with command) in
  ``output_int_register_0``, results in ``output_double_register_0..5`` or
  ``output_int_register_1``, and the async progress word in
  ``output_int_register_2``.  The register offsets, the set of "realtime"
  commands and the ``movej``/``movel`` lines that ur_rtde injects for its path
  form (``moveJ(path)``, ``moveL(path)``, ``movePath``) are read out of the
  uploaded text; the rest of the script text is only logged.

* **anything else**: a tiny line interpreter (:class:`GenericProgram`) for
  straight-line scripts: ``movej``, ``movel``, ``stopj``, ``stopl``,
  ``speedj``, ``sleep``, ``sync``, ``textmsg``, register and digital-output
  writes, ``set_tcp``, ``set_payload``, ``teach_mode``, ``protective_stop``,
  ``halt``, assignments and arithmetic.  Compound statements (``if``,
  ``while``, ``thread``, nested ``def``) are skipped with a log line.

Units: radians, rad/s, rad/s^2, metres, m/s, seconds.
"""

from __future__ import annotations

import ast
import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from robots.kinematics import fk
from robots.ursim.arm import (
    HoldMotion,
    JointMove,
    LinearMove,
    Motion,
    PathEntry,
    PathMove,
    ServoJMotion,
    SpeedJMotion,
    SpeedLMotion,
    StopMotion,
    inverse_tcp,
    matrix_to_pose,
    pose_to_matrix,
    tcp_pose,
)

if TYPE_CHECKING:  # pragma: no cover
    from robots.ursim.controller import ControllerCore

#: Commands the ur_rtde 1.6 control script treats as realtime (processed
#: every cycle, answered with "ready" at once).  Read from the script when
#: present there.
DEFAULT_REALTIME_COMMANDS = frozenset({24, 11, 9, 10, 6, 25, 26, 27, 38, 58, 66, 67, 68, 69, 70, 71})

_NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_PATH_LINE = re.compile(
    r"^\s*(movej|movel|movep)\(\s*(p?)\[([^\]]*)\]\s*,\s*a\s*=\s*("
    + _NUM
    + r")\s*,\s*v\s*=\s*("
    + _NUM
    + r")\s*,\s*r\s*=\s*("
    + _NUM
    + r")\s*\)\s*$"
)
_PROGRESS_LINE = re.compile(r"^\s*signal_async_progress\(\s*(\d+)\s*\)\s*$")


@dataclass
class ProgramInfo:
    """What the emulator reads out of an uploaded script."""

    name: str
    kind: str  # "rtde_control" | "generic"
    secondary: bool = False
    reg_offset_int: int = 0
    reg_offset_float: int = 0
    realtime_commands: frozenset[int] = DEFAULT_REALTIME_COMMANDS
    path: list[PathEntry] = field(default_factory=list)
    body: list[str] = field(default_factory=list)


def split_programs(buf: str) -> tuple[list[str], str]:
    """Split complete programs off the front of the text received so far.

    A program that starts with ``def name():`` / ``sec name():`` is complete
    at the first line that is exactly ``end`` in column 0 (what follows on
    that connection, e.g. a ``name()`` call, is dropped).  Plain statement
    lines are complete at each newline and are gathered into one program.
    Returns (complete programs, unconsumed rest).
    """
    out: list[str] = []
    lines = buf.split("\n")
    rest_start = 0
    i = 0
    plain: list[str] = []
    while i < len(lines) - 1:  # the last element has no newline yet
        line = lines[i]
        stripped = line.strip()
        if re.match(r"^(def|sec)\s+\w+\s*\(\s*\)\s*:", stripped) and not line[:1].isspace():
            if plain:
                out.append("\n".join(plain) + "\n")
                plain = []
            j = i + 1
            while j < len(lines) - 1 and lines[j].rstrip() != "end":
                j += 1
            if j >= len(lines) - 1:
                break  # incomplete def: wait for more
            out.append("\n".join(lines[i : j + 1]) + "\n")
            i = j + 1
            # a call of the program right after its definition is dropped
            while i < len(lines) - 1 and re.match(r"^\s*(\w+\s*\(\s*\)|run program)\s*$", lines[i]):
                i += 1
            rest_start = i
            continue
        if stripped and not stripped.startswith("#"):
            plain.append(line)
        i += 1
        rest_start = i
    if plain:
        out.append("\n".join(plain) + "\n")
    rest = "\n".join(lines[rest_start:])
    return out, rest


def parse_program(text: str) -> ProgramInfo:
    """Classify a complete program text and extract what the emulation needs."""
    m = re.search(r"^(def|sec)\s+(\w+)\s*\(\s*\)\s*:", text, re.M)
    name = m.group(2) if m else "<unnamed>"
    secondary = bool(m and m.group(1) == "sec")
    if m and name == "rtde_control":
        info = ProgramInfo(name=name, kind="rtde_control")
        mi = re.search(r"reg_offset_int\s*=\s*(?:#[^\n]*\n)?\s*(\d+)", text)
        mf = re.search(r"reg_offset_float\s*=\s*(?:#[^\n]*\n)?\s*(\d+)", text)
        info.reg_offset_int = int(mi.group(1)) if mi else 0
        info.reg_offset_float = int(mf.group(1)) if mf else 0
        loop = text.split("while keep_running:", 1)
        if len(loop) == 2:
            mr = re.search(r"if\s+((?:cmd\s*==\s*\d+\s*(?:or\s+)?)+):", loop[1])
            if mr:
                info.realtime_commands = frozenset(int(x) for x in re.findall(r"cmd\s*==\s*(\d+)", mr.group(1)))
        mp = re.search(r"def exec_move_path\(\):\n(.*?)\n\s*end\n", text, re.S)
        if mp:
            for line in mp.group(1).split("\n"):
                pm = _PATH_LINE.match(line)
                if pm:
                    kind, is_pose, vals, a, v, r = pm.groups()
                    target = [float(x) for x in vals.split(",")]
                    if kind == "movej" and is_pose:
                        kind = "movej_pose"
                    elif kind in ("movel", "movep") and not is_pose:
                        kind = "movel_q"
                    info.path.append(PathEntry(kind, target, float(a), float(v), float(r)))
        return info
    body: list[str] = []
    lines = text.split("\n")
    if m:
        lines = lines[1:]
        # drop the final 'end'
        for k in range(len(lines) - 1, -1, -1):
            if lines[k].rstrip() == "end":
                lines = lines[:k]
                break
    body = [ln for ln in lines]
    return ProgramInfo(name=name, kind="generic", secondary=secondary, body=body)


def make_program(text: str, core: ControllerCore) -> Program:
    """A runnable program object for ``text``."""
    info = parse_program(text)
    if info.kind == "rtde_control":
        return RtdeControlProgram(info, core)
    return GenericProgram(info, core)


class Program:
    """Base of the emulated programs; the controller calls these hooks."""

    secondary = False

    def __init__(self, info: ProgramInfo, core: ControllerCore):
        self.info = info
        self.name = info.name
        self.core = core

    def on_start(self) -> None:
        pass

    def tick(self) -> None:
        pass

    def on_pause(self) -> None:
        pass

    def on_resume(self) -> None:
        pass

    def on_stop(self) -> None:
        pass

    def run_secondary(self) -> None:
        pass


# --------------------------------------------------------------------------
# ur_rtde's control script
# --------------------------------------------------------------------------


class _Wait:
    """A blocking call of the script: finished when ``done()`` is true."""

    def __init__(self, done: Callable[[], bool]):
        self.done = done


class RtdeControlProgram(Program):
    """Emulation of ur_rtde's ``rtde_control`` command loop (one iteration per tick).

    Blocking URScript calls (a synchronous ``movej``, ``stopj``...) hold the
    loop until the arm motion ends, as on the controller; ``done with
    command`` is then written.  The script's threads (async move, async
    stop, speed, servo) are the arm motion itself plus a completion hook
    that writes the async progress word.
    """

    def __init__(self, info: ProgramInfo, core: ControllerCore):
        super().__init__(info, core)
        self.oi = info.reg_offset_int
        self.of = info.reg_offset_float
        self.realtime = info.realtime_commands
        self.executing_cmd = False
        self.keep_running = True
        self.busy: _Wait | None = None
        self.busy_cmd = 0
        self.move_thread: Motion | None = None
        self.stop_thread: Motion | None = None
        self.is_speeding = False
        self.is_servoing = False
        self.async_wr_count = 0
        self.async_op_id = 0

    # register access with the script's offsets
    def rd_i(self, i: int) -> int:
        return self.core.in_int[i + self.oi]

    def rd_f(self, i: int) -> float:
        return self.core.in_double[i + self.of]

    def wr_i(self, i: int, v: int) -> None:
        self.core.out_int[i + self.oi] = int(v)

    def wr_f(self, i: int, v: float) -> None:
        self.core.out_double[i + self.of] = float(v)

    def q_from(self, i: int) -> list[float]:
        return [self.rd_f(i + k) for k in range(6)]

    def to_out(self, i: int, vals: Any) -> None:
        for k, v in enumerate(list(vals)[:6]):
            self.wr_f(i + k, float(v))

    def signal_ready(self) -> None:
        self.wr_i(0, 1)

    def signal_done(self) -> None:
        self.wr_i(0, 2)

    def write_async_progress(self, value: int) -> None:
        """The script's ``write_async_progress_register``: the progress word.

        Bits 0-14 progress, bit 15 running, bits 16-23 write count, bits
        24-30 operation id (incremented when an operation starts).
        """
        self.async_wr_count = (self.async_wr_count + 1) % 128
        if value == 0:
            self.async_op_id = (self.async_op_id + 1) % 128
        reg = self.async_wr_count * 65536 + self.async_op_id * 16777216
        if value >= 0:
            reg += min(value, 32767) + 32768
        self.wr_i(2, reg)

    def async_started(self) -> None:
        self.write_async_progress(0)

    def async_finished(self) -> None:
        self.write_async_progress(-1)

    # lifecycle
    def on_start(self) -> None:
        self.core.event("RTDE Control Script Loaded (emulated command loop)")
        self.async_finished()  # reset_async_progress()
        self.signal_ready()

    def on_pause(self) -> None:
        # the blocking call is abandoned; threads are gone with the stop
        self.busy = None
        self.move_thread = None
        self.stop_thread = None
        self.is_speeding = self.is_servoing = False

    def on_stop(self) -> None:
        self.on_pause()

    def _runtime_error(self, msg: str) -> None:
        self.core.event(f"runtime error in rtde_control: {msg}")
        self.keep_running = False
        self.core.program_finished(msg)

    # threads
    def _arm_motion_alive(self, m: Motion | None) -> bool:
        return m is not None and self.core.arm.motion is m

    def _poll_threads(self) -> None:
        if self.move_thread is not None and not self._arm_motion_alive(self.move_thread):
            self.move_thread = None
            self.async_finished()
        if self.stop_thread is not None and not self._arm_motion_alive(self.stop_thread):
            self.stop_thread = None
            self.async_finished()

    def stop_async_move(self) -> None:
        if self.move_thread is not None:
            if self._arm_motion_alive(self.move_thread):
                self.core.arm.start(None)
            self.move_thread = None
            self.async_finished()

    def _start_move(self, motion: Motion, async_: bool) -> None:
        self.stop_async_move()
        self.is_speeding = self.is_servoing = False
        self.core.teach_mode = False
        self.core.arm.start(motion)
        if async_:
            self.move_thread = motion
            self.async_started()
        else:
            self._block_on_motion(motion)

    def _block_on_motion(self, motion: Motion) -> None:
        self.busy = _Wait(lambda: not self._arm_motion_alive(motion))

    def _stop_motion(self, dec: float, async_: bool) -> None:
        """``exec_stopl_stopj``: sync or async stop at ``dec`` rad/s^2."""
        stop_move = True
        if self.stop_thread is not None:
            stop_move = False
            self.stop_thread = None
            self.async_finished()
        if stop_move:
            if self.move_thread is not None:
                self.move_thread = None
                self.async_finished()
        self.is_speeding = self.is_servoing = False
        m = StopMotion(dec if dec > 0 else 10.0)
        self.core.arm.start(m)
        if async_:
            self.stop_thread = m
            self.async_started()
        else:
            self._block_on_motion(m)

    def _check_q(self, q: list[float], what: str) -> bool:
        arm = self.core.arm
        qa = np.asarray(q)
        if not np.all(np.isfinite(qa)) or np.any(qa < arm.q_lower - 1e-9) or np.any(qa > arm.q_upper + 1e-9):
            self._runtime_error(f"{what}: joint target {q} outside the joint limits")
            return False
        return True

    def _ik(self, pose: list[float], seed: Any = None) -> list[float] | None:
        q = inverse_tcp(pose, self.core.tcp_offset, self.core.arm.q if seed is None else seed, self.core.model)
        return None if q is None else [float(v) for v in q]

    # main loop
    def tick(self) -> None:
        self._poll_threads()
        if not self.keep_running:
            return
        if self.busy is not None:
            if not self.busy.done():
                return
            self.busy = None
            self.signal_done()
            return
        cmd = self.rd_i(0)
        if cmd in self.realtime:
            self.keep_running = self.process(cmd)
            self.signal_ready()
        elif cmd == 0:
            self.executing_cmd = False
            self.signal_ready()
        else:
            if not self.executing_cmd:
                self.keep_running = self.process(cmd)
            self.executing_cmd = True
        if not self.keep_running and self.core.program is self:
            self.core.program_finished("RTDE control script terminated (stop script command)")

    def process(self, cmd: int) -> bool:
        """``process_cmd(cmd)``; returns keep_running."""
        core = self.core
        arm = core.arm
        rd_f, rd_i = self.rd_f, self.rd_i
        args: dict[str, Any] = {}
        if cmd in (1, 4):  # MOVEJ, MOVEL_FK
            q: Sequence[float] | np.ndarray | None
            q = self.q_from(0)
            args = {"q": q, "v": rd_f(6), "a": rd_f(7), "async": rd_i(1)}
            core.record_command(cmd, args)
            if not self._check_q(q, "movej" if cmd == 1 else "movel"):
                return False
            if cmd == 1:
                motion: Motion = JointMove(q, rd_f(6), rd_f(7))
            else:
                motion = LinearMove(tcp_pose(q, core.tcp_offset, core.model), rd_f(6), rd_f(7), core.tcp_offset)
            self._start_move(motion, rd_i(1) == 1)
        elif cmd in (2, 3):  # MOVEJ_IK, MOVEL
            pose = self.q_from(0)
            args = {"pose": pose, "v": rd_f(6), "a": rd_f(7), "async": rd_i(1)}
            core.record_command(cmd, args)
            if cmd == 2:
                q = self._ik(pose)
                if q is None:
                    self._runtime_error(f"get_inverse_kin failed for pose {pose}")
                    return False
                motion = JointMove(q, rd_f(6), rd_f(7))
            else:
                motion = LinearMove(pose, rd_f(6), rd_f(7), core.tcp_offset)
            self._start_move(motion, rd_i(1) == 1)
        elif cmd == 45:  # MOVE_PATH
            args = {"async": rd_i(1), "waypoints": [(e.kind, e.target, e.a, e.v, e.r) for e in self.info.path]}
            core.record_command(cmd, args)
            entries = []
            for e in self.info.path:
                if e.kind == "movej_pose":
                    q = self._ik(e.target)
                    if q is None:
                        self._runtime_error(f"movej path: no inverse kinematics for {e.target}")
                        return False
                    e = PathEntry("movej", q, e.a, e.v, e.r)
                elif e.kind == "movel_q":
                    e = PathEntry("movel", tcp_pose(e.target, core.tcp_offset, core.model), e.a, e.v, e.r)
                if e.kind == "movej" and not self._check_q(e.target, "movej path"):
                    return False
                entries.append(e)
            motion = PathMove(entries, core.tcp_offset, on_waypoint=self.write_async_progress)
            self._start_move(motion, rd_i(1) == 1)
        elif cmd == 9:  # SPEEDJ
            qd = self.q_from(0)
            args = {"qd": qd, "a": rd_f(6), "t": rd_f(7)}
            core.record_command(cmd, args)
            m = arm.motion
            if self.is_speeding and isinstance(m, SpeedJMotion):
                m.update(qd, rd_f(6))
            else:
                self.stop_async_move()
                self.is_speeding = True
                self.is_servoing = False
                arm.start(SpeedJMotion(qd, rd_f(6)))
        elif cmd == 10:  # SPEEDL
            xd = self.q_from(0)
            args = {"xd": xd, "a": rd_f(6), "t": rd_f(7)}
            core.record_command(cmd, args)
            m = arm.motion
            if self.is_speeding and isinstance(m, SpeedLMotion):
                m.update(xd, rd_f(6))
            else:
                self.stop_async_move()
                self.is_speeding = True
                self.is_servoing = False
                arm.start(SpeedLMotion(xd, rd_f(6), core.tcp_offset))
        elif cmd in (11, 24):  # SERVOJ, SERVOL
            target = self.q_from(0)
            args = {
                "target": target,
                "v": rd_f(6),
                "a": rd_f(7),
                "t": rd_f(8),
                "lookahead_time": rd_f(9),
                "gain": rd_f(10),
            }
            core.record_command(cmd, args)
            if cmd == 24:
                q = self._ik(target)
                if q is None:
                    self._runtime_error(f"servoL: no inverse kinematics for {target}")
                    return False
                target = q
            elif not self._check_q(target, "servoj"):
                return False
            m = arm.motion
            if self.is_servoing and isinstance(m, ServoJMotion):
                m.update(target, rd_f(8), rd_f(9), rd_f(10))
            else:
                self.stop_async_move()
                self.is_servoing = True
                self.is_speeding = False
                arm.start(ServoJMotion(target, rd_f(8), rd_f(9), rd_f(10)))
        elif cmd in (15, 16):  # SPEED_STOP, SERVO_STOP
            dec = rd_f(0)
            core.record_command(cmd, {"a": dec})
            if cmd == 15:
                self.is_speeding = False
            else:
                self.is_servoing = False
            m = StopMotion(dec if dec > 0 else 10.0)
            arm.start(m)
            self._block_on_motion(m)
        elif cmd in (33, 34):  # STOPL, STOPJ
            args = {"a": rd_f(0), "async": rd_i(1)}
            core.record_command(cmd, args)
            self._stop_motion(rd_f(0), rd_i(1) == 1)
        elif cmd == 7:  # FORCE_MODE_STOP
            core.record_command(cmd, {})
            m = StopMotion(10.0)
            arm.start(m)
            self._block_on_motion(m)
        elif cmd in (18, 52):  # TEACH_MODE, FREEDRIVE_MODE
            core.record_command(cmd, {})
            self.stop_async_move()
            self.is_speeding = self.is_servoing = False
            arm.start(HoldMotion())
            core.teach_mode = True
            core.event("teach mode on (freedrive)")
        elif cmd in (19, 53):  # END_TEACH_MODE, END_FREEDRIVE_MODE
            core.record_command(cmd, {})
            if isinstance(arm.motion, HoldMotion):
                arm.start(None)
            core.teach_mode = False
            core.event("teach mode off")
        elif cmd == 54:  # GET_FREEDRIVE_STATUS
            core.record_command(cmd, {})
            self.wr_i(1, 1 if core.teach_mode else 0)
        elif cmd == 17:  # SET_PAYLOAD
            args = {"mass": rd_f(0), "cog": [rd_f(1), rd_f(2), rd_f(3)]}
            core.record_command(cmd, args)
            core.payload_mass = rd_f(0)
            core.payload_cog = [rd_f(1), rd_f(2), rd_f(3)]
        elif cmd == 65:  # SET_TARGET_PAYLOAD
            args = {"mass": rd_f(0), "cog": [rd_f(1), rd_f(2), rd_f(3)], "inertia": [rd_f(4 + k) for k in range(6)]}
            core.record_command(cmd, args)
            core.payload_mass = rd_f(0)
            core.payload_cog = [rd_f(1), rd_f(2), rd_f(3)]
            core.payload_inertia = [rd_f(4 + k) for k in range(6)]
        elif cmd == 29:  # SET_TCP
            pose = self.q_from(0)
            core.record_command(cmd, {"pose": pose})
            core.tcp_offset = pose
        elif cmd == 40:  # GET_TCP_OFFSET
            core.record_command(cmd, {})
            self.to_out(0, core.tcp_offset)
        elif cmd == 31:  # PROTECTIVE_STOP
            core.record_command(cmd, {})
            core.protective_stop("protective_stop() called by the control script")
            return True
        elif cmd == 35:  # SET_WATCHDOG
            freq = rd_f(0)
            core.record_command(cmd, {"min_frequency": freq})
            core.set_watchdog(f"input_int_register_{0 if self.oi != 24 else 24}", freq)
        elif cmd == 26:  # GET_STEPTIME
            core.record_command(cmd, {})
            self.wr_f(0, core.dt)
        elif cmd == 27:  # GET_ACTUAL_JOINT_POSITIONS_HISTORY
            steps = rd_i(1)
            core.record_command(cmd, {"steps": steps})
            hist = core.history
            q = hist[-1 - steps] if 0 <= steps < len(hist) else arm.q
            self.to_out(0, q)
        elif cmd == 28:  # GET_TARGET_WAYPOINT
            core.record_command(cmd, {})
            tq = arm.motion.target_q() if arm.motion is not None else None
            self.to_out(0, tcp_pose(arm.q if tq is None else tq, core.tcp_offset, core.model))
        elif cmd in (30, 46, 60, 61):  # inverse kinematics
            x = self.q_from(0)
            qnear = self.q_from(6) if cmd in (30, 61) else None
            core.record_command(cmd, {"pose": x, "qnear": qnear})
            q = self._ik(x, qnear)
            if cmd in (60, 61):
                self.wr_i(1, 1 if q is not None else 0)
            elif q is None:
                self._runtime_error(f"get_inverse_kin: no solution for {x}")
                return False
            else:
                self.to_out(0, q)
        elif cmd == 36:  # IS_POSE_WITHIN_SAFETY_LIMITS
            pose = self.q_from(0)
            core.record_command(cmd, {"pose": pose})
            self.wr_i(1, 1 if self._ik(pose) is not None else 0)
        elif cmd == 37:  # IS_JOINTS_WITHIN_SAFETY_LIMITS
            q = self.q_from(0)
            core.record_command(cmd, {"q": q})
            qa = np.asarray(q)
            ok = bool(np.all(qa >= arm.q_lower) and np.all(qa <= arm.q_upper))
            self.wr_i(1, 1 if ok else 0)
        elif cmd == 38:  # GET_JOINT_TORQUES
            core.record_command(cmd, {})
            self.to_out(0, [0.0] * 6)
        elif cmd == 39:  # POSE_TRANS
            p_from, p_from_to = self.q_from(0), self.q_from(6)
            core.record_command(cmd, {"p_from": p_from, "p_from_to": p_from_to})
            self.to_out(0, matrix_to_pose(pose_to_matrix(p_from) @ pose_to_matrix(p_from_to)))
        elif cmd == 43:  # GET_FORWARD_KINEMATICS_DEFAULT
            core.record_command(cmd, {})
            self.to_out(0, tcp_pose(arm.q, core.tcp_offset, core.model))
        elif cmd == 44:  # GET_FORWARD_KINEMATICS_ARGS
            q, tcp = self.q_from(0), self.q_from(6)
            core.record_command(cmd, {"q": q, "tcp_offset": tcp})
            self.to_out(0, tcp_pose(q, tcp, core.model))
        elif cmd == 58:  # GET_ACTUAL_TOOL_FLANGE_POSE
            core.record_command(cmd, {})
            self.to_out(0, matrix_to_pose(fk(arm.q, core.model)))
        elif cmd == 47:  # IS_STEADY
            core.record_command(cmd, {})
            self.wr_i(1, 0 if arm.moving else 1)
        elif cmd in (62, 63, 64):  # contact detection
            core.record_command(cmd, {})
            self.wr_i(1, 0)
            if cmd == 62:
                core.event("contact detection: not emulated (never detects contact)")
        elif cmd == 42:  # JOG_STOP
            core.record_command(cmd, {})
            m = StopMotion(1.2)
            arm.start(m)
            self._block_on_motion(m)
        elif cmd == 8:  # ZERO_FT_SENSOR: the present contact reading becomes the bias
            core.record_command(cmd, {})
            core.contact.zero()
        elif cmd in (20, 21, 55, 56, 57, 59):  # accepted, no effect on the kinematic arm
            core.record_command(cmd, {"values": [rd_f(k) for k in range(7)]})
        elif cmd == 254:
            core.record_command(cmd, {})
        elif cmd == 255:
            core.record_command(cmd, {})
            core.event("Received stop script!")
            return False
        else:
            # FORCE_MODE, SERVOC, MOVEC, MOVEP, JOG_START, MOVE_UNTIL_CONTACT, DIRECT_TORQUE,
            # mass matrix / Jacobian queries ...: not emulated.
            core.record_command(cmd, {"not_emulated": True})
            core.event(f"command {cmd} ({core.commands[-1].name}) is not emulated; answered 'done'")
        if self.busy is None:
            self.signal_done()
        # else: a blocking call; tick() writes 'done' when it returns
        return True


# --------------------------------------------------------------------------
# tiny interpreter for other scripts
# --------------------------------------------------------------------------


class _Halt(Exception):
    pass


class GenericProgram(Program):
    """Straight-line URScript: one statement per line, top level of the program.

    Blocking statements (moves, stops, ``sleep``) hold the program until
    they finish, one statement per tick otherwise.
    """

    def __init__(self, info: ProgramInfo, core: ControllerCore):
        super().__init__(info, core)
        self.secondary = info.secondary
        self.statements = self._flatten(info.body)
        self.pc = 0
        self.env: dict[str, Any] = {}
        self.busy: Callable[[], bool] | None = None

    def _flatten(self, body: list[str]) -> list[str]:
        out: list[str] = []
        depth = 0
        for raw in body:
            line = raw.split("#", 1)[0].strip() if not raw.strip().startswith("#") else ""
            if not line:
                continue
            if re.match(r"^(if|while|for|thread|def|sec)\b", line):
                if depth == 0:
                    self.core.event(f"script: compound statement skipped (not emulated): {line}")
                depth += 1
                continue
            if depth > 0:
                if line == "end":
                    depth -= 1
                elif re.match(r"^(if|while|for|thread|def|sec)\b", line):
                    depth += 1
                continue
            out.append(line)
        return out

    def on_start(self) -> None:
        self.pc = 0

    def on_pause(self) -> None:
        self.busy = None

    def on_stop(self) -> None:
        self.busy = None

    def run_secondary(self) -> None:
        for st in self.statements:
            try:
                self._exec(st, secondary=True)
            except _Halt:
                break
            except Exception as e:  # noqa: BLE001 - reported, never raised into the loop
                self.core.event(f"secondary program error in '{st}': {e}")

    def tick(self) -> None:
        if self.busy is not None:
            if not self.busy():
                return
            self.busy = None
        while self.pc < len(self.statements):
            st = self.statements[self.pc]
            self.pc += 1
            try:
                self._exec(st)
            except _Halt:
                self.core.program_finished("halt")
                return
            except Exception as e:  # noqa: BLE001
                self.core.program_finished(f"runtime error in '{st}': {e}")
                return
            if self.busy is not None or self.core.program is not self:
                return
        self.core.program_finished("program ended")

    # evaluation
    def _eval(self, src: str) -> Any:
        src = re.sub(r"\bp\[", "[", src)
        src = re.sub(r"\bTrue\b", "True", src)
        tree = ast.parse(src, mode="eval")
        return self._ev(tree.body)

    def _ev(self, n: ast.AST) -> Any:
        core = self.core
        if isinstance(n, ast.Constant):
            return n.value
        if isinstance(n, ast.List | ast.Tuple):
            return [self._ev(e) for e in n.elts]
        if isinstance(n, ast.UnaryOp):
            v = self._ev(n.operand)
            return -v if isinstance(n.op, ast.USub) else (+v if isinstance(n.op, ast.UAdd) else (not v))
        if isinstance(n, ast.BinOp):
            a, b = self._ev(n.left), self._ev(n.right)
            ops = {
                ast.Add: lambda: a + b,
                ast.Sub: lambda: a - b,
                ast.Mult: lambda: a * b,
                ast.Div: lambda: a / b,
                ast.Mod: lambda: a % b,
                ast.Pow: lambda: a**b,
            }
            return ops[type(n.op)]()
        if isinstance(n, ast.Compare) and len(n.ops) == 1:
            a, b = self._ev(n.left), self._ev(n.comparators[0])
            cmp = {ast.Eq: a == b, ast.NotEq: a != b, ast.Lt: a < b, ast.LtE: a <= b, ast.Gt: a > b, ast.GtE: a >= b}
            return cmp[type(n.ops[0])]
        if isinstance(n, ast.Name):
            if n.id in self.env:
                return self.env[n.id]
            if n.id == "pi":
                return math.pi
            raise NameError(n.id)
        if isinstance(n, ast.Subscript):
            return self._ev(n.value)[int(self._ev(n.slice))]
        if isinstance(n, ast.Call) and isinstance(n.func, ast.Name):
            fname = n.func.id
            args = [self._ev(a) for a in n.args]
            if fname == "read_input_integer_register":
                return core.in_int[int(args[0])]
            if fname == "read_input_float_register":
                return core.in_double[int(args[0])]
            if fname == "read_output_integer_register":
                return core.out_int[int(args[0])]
            if fname == "read_output_float_register":
                return core.out_double[int(args[0])]
            if fname == "get_actual_joint_positions":
                return [float(v) for v in core.arm.q]
            if fname == "get_actual_tcp_pose":
                return tcp_pose(core.arm.q, core.tcp_offset, core.model)
            if fname in ("sqrt", "sin", "cos", "tan", "acos", "asin", "atan", "fabs"):
                return getattr(math, fname if fname != "fabs" else "fabs")(*args)
            if fname == "d2r":
                return math.radians(args[0])
            if fname == "r2d":
                return math.degrees(args[0])
            raise NameError(f"{fname}() is not emulated in expressions")
        raise SyntaxError(f"unsupported expression: {ast.dump(n)}")

    def _call_args(self, src: str) -> tuple[list[Any], dict[str, Any]]:
        src = re.sub(r"\bp\[", "[", src)
        tree = ast.parse(f"f({src})", mode="eval")
        call = tree.body
        assert isinstance(call, ast.Call)
        return [self._ev(a) for a in call.args], {k.arg: self._ev(k.value) for k in call.keywords if k.arg}

    def _exec(self, st: str, secondary: bool = False) -> None:
        core = self.core
        arm = core.arm
        if st == "halt":
            raise _Halt()
        m = re.match(r"^(?:global\s+|local\s+)?([A-Za-z_]\w*)\s*=\s*(.+)$", st)
        if m and not re.match(r"^\w+\s*\(", st):
            self.env[m.group(1)] = self._eval(m.group(2))
            return
        m = re.match(r"^(\w+)\s*\((.*)\)\s*$", st)
        if not m:
            core.event(f"script: statement not emulated: {st}")
            return
        fname, argsrc = m.group(1), m.group(2)
        args, kw = self._call_args(argsrc)
        motion_fns = {
            "movej",
            "movel",
            "movep",
            "stopj",
            "stopl",
            "speedj",
            "sleep",
            "sync",
            "teach_mode",
            "end_teach_mode",
            "freedrive_mode",
            "end_freedrive_mode",
        }
        if secondary and fname in motion_fns:
            core.event(f"secondary program: {fname}() not allowed, skipped")
            return
        if fname == "textmsg":
            core.event("textmsg: " + " ".join(str(a) for a in args))
        elif fname in ("popup", "write_port_register"):
            core.event(f"{fname}: {args}")
        elif fname == "write_output_integer_register":
            core.out_int[int(args[0])] = int(args[1])
        elif fname == "write_output_float_register":
            core.out_double[int(args[0])] = float(args[1])
        elif fname == "write_output_boolean_register":
            i = int(args[0])
            core.out_bits = (core.out_bits | (1 << i)) if args[1] else (core.out_bits & ~(1 << i))
        elif fname in (
            "set_standard_digital_out",
            "set_digital_out",
            "set_configurable_digital_out",
            "set_tool_digital_out",
        ):
            shift = {"set_configurable_digital_out": 8, "set_tool_digital_out": 16}.get(fname, 0)
            bit = 1 << (int(args[0]) + shift)
            core.digital_out = (core.digital_out | bit) if args[1] else (core.digital_out & ~bit)
        elif fname == "set_tcp":
            core.tcp_offset = [float(v) for v in args[0]]
        elif fname in ("set_payload", "set_target_payload"):
            core.payload_mass = float(args[0])
            if len(args) > 1:
                core.payload_cog = [float(v) for v in args[1]]
        elif fname in ("movej", "movel", "movep"):
            target = [float(v) for v in args[0]]
            is_pose = bool(re.match(r"^\s*p\[", argsrc)) or (len(args[0]) == 6 and "get_actual_tcp_pose" in argsrc)
            a = float(kw.get("a", args[1] if len(args) > 1 else (1.4 if fname == "movej" else 1.2)))
            v = float(kw.get("v", args[2] if len(args) > 2 else (1.05 if fname == "movej" else 0.25)))
            if fname == "movej":
                q = inverse_tcp(target, core.tcp_offset, arm.q, core.model) if is_pose else target
                if q is None:
                    raise RuntimeError("movej: inverse kinematics failed")
                motion: Motion = JointMove(q, v, a)
            else:
                pose = target if is_pose else tcp_pose(target, core.tcp_offset, core.model)
                motion = LinearMove(pose, v, a, core.tcp_offset)
            arm.start(motion)
            self.busy = lambda: arm.motion is not motion
        elif fname in ("stopj", "stopl"):
            motion = StopMotion(float(args[0]) if args else 10.0)
            arm.start(motion)
            self.busy = lambda: arm.motion is not motion
        elif fname == "speedj":
            qd = [float(v) for v in args[0]]
            a = float(kw.get("a", args[1] if len(args) > 1 else 1.4))
            t = float(kw.get("t", args[2] if len(args) > 2 else 0.0))
            motion = SpeedJMotion(qd, a)
            arm.start(motion)
            t_end = core.time + max(t, core.dt)
            self.busy = lambda: core.time + 1e-9 >= t_end
        elif fname == "sleep":
            t_end = core.time + float(args[0])
            self.busy = lambda: core.time + 1e-9 >= t_end
        elif fname == "sync":
            t_end = core.time + core.dt * 0.5
            self.busy = lambda: core.time >= t_end
        elif fname in ("teach_mode", "freedrive_mode"):
            arm.start(HoldMotion())
            core.teach_mode = True
        elif fname in ("end_teach_mode", "end_freedrive_mode"):
            arm.start(None)
            core.teach_mode = False
        elif fname == "protective_stop":
            core.protective_stop("protective_stop() called by the script")
        else:
            core.event(f"script: {fname}() is not emulated, skipped")
