"""The emulator's wire protocols, motion model and control service, without ur_rtde.

The emulator runs in this process (a thread) and is spoken to through raw
sockets, so these tests are fast and also run where ur-rtde is not
installed.  Loopback addresses 127.0.0.60 to 127.0.0.89 belong to them.
"""

from __future__ import annotations

import contextlib
import math
import socket
import struct
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from robots.models import UR10  # noqa: E402
from robots.ursim import DEFAULT_Q0, RuntimeState, SafetyMode, URControllerEmulator  # noqa: E402
from robots.ursim import rtde_protocol as P  # noqa: E402
from robots.ursim.__main__ import main  # noqa: E402
from robots.ursim.arm import JointMove, SimulatedArm, SpeedJMotion, StopMotion  # noqa: E402
from robots.ursim.controller import ControllerCore  # noqa: E402
from robots.ursim.remote import ControlClient  # noqa: E402
from robots.ursim.script import parse_program, split_programs  # noqa: E402

Q0 = list(DEFAULT_Q0)


class RawRTDE:
    """A minimal RTDE client over a blocking socket (protocol v2 unless told)."""

    def __init__(self, host: str, port: int = 30004):
        self.s = socket.create_connection((host, port), timeout=2.0)
        self.buf = bytearray()

    def send(self, ptype: str, payload: bytes = b"") -> None:
        self.s.sendall(P.pack_package(ord(ptype), payload))

    def recv(self) -> tuple[str, bytes]:
        while True:
            pk = P.split_packages(self.buf)
            if pk:
                # put back all but the first
                rest = b"".join(P.pack_package(t, p) for t, p in pk[1:])
                self.buf[:0] = rest
                return chr(pk[0][0]), pk[0][1]
            data = self.s.recv(65536)
            if not data:
                raise ConnectionError("closed")
            self.buf += data

    def recv_type(self, ptype: str) -> bytes:
        while True:
            t, p = self.recv()
            if t == ptype:
                return p

    def version(self, v: int = 2) -> bool:
        self.send("V", struct.pack(">H", v))
        return self.recv_type("V") == b"\x01"

    def setup_outputs(self, names: list[str], freq: float) -> tuple[int, list[str]]:
        self.send("O", struct.pack(">d", freq) + ",".join(names).encode())
        p = self.recv_type("O")
        return p[0], p[1:].decode().split(",")

    def setup_inputs(self, names: list[str]) -> tuple[int, list[str]]:
        self.send("I", ",".join(names).encode())
        p = self.recv_type("I")
        return p[0], p[1:].decode().split(",")

    def start_timestamps(self) -> None:
        """Negotiate v2, ask for the timestamp alone at 125 Hz and start the data stream."""
        assert self.version()
        self.setup_outputs(["timestamp"], 125)
        self.send("S")
        self.recv_type("S")

    def close(self) -> None:
        self.s.close()


@pytest.fixture
def emu(request: pytest.FixtureRequest):
    """An in-process emulator on the address given by ``at(host)``."""
    with URControllerEmulator(request.param, control_port=29900) as e:
        yield e


def at(host: str):
    """Run the test with an emulator bound to ``host``."""
    return pytest.mark.parametrize("emu", [host], indirect=True)


# --------------------------------------------------------------------- RTDE


@at("127.0.0.60")
def test_version_negotiation_and_controller_version(emu):
    c = RawRTDE(emu.host)
    assert not c.version(3)
    assert c.version(2)
    c.send("v")
    assert struct.unpack(">IIII", c.recv_type("v")) == (3, 15, 7, 106331)
    c.close()


@at("127.0.0.61")
def test_output_recipe_and_data_frequency(emu):
    c = RawRTDE(emu.host)
    assert c.version(2)
    rid, types = c.setup_outputs(["timestamp", "no_such_variable"], 125)
    assert rid == 0 and types == ["DOUBLE", "NOT_FOUND"]
    names = [
        "timestamp",
        "actual_q",
        "robot_mode",
        "safety_status_bits",
        "runtime_state",
        "joint_mode",
        "actual_digital_output_bits",
        "actual_tool_accelerometer",
        "output_int_register_0",
    ]
    rid, types = c.setup_outputs(names, 25.0)
    assert rid == 1
    assert types == ["DOUBLE", "VECTOR6D", "INT32", "UINT32", "UINT32", "VECTOR6INT32", "UINT64", "VECTOR3D", "INT32"]
    c.send("S")
    assert c.recv_type("S") == b"\x01"
    recipe = P.Recipe(1, names, types)
    stamps = []
    t_end = time.monotonic() + 0.5
    while time.monotonic() < t_end:
        p = c.recv_type("U")
        assert p[0] == 1
        values, complete = recipe.unpack(p[1:])
        assert complete
        stamps.append(values["timestamp"])
        assert values["actual_q"] == pytest.approx(Q0)
        assert values["robot_mode"] == 7 and values["safety_status_bits"] == 1
        assert values["joint_mode"] == [253] * 6
    assert np.diff(stamps) == pytest.approx(0.04, abs=1e-9)  # 25 Hz in controller time
    assert 9 <= len(stamps) <= 15
    c.send("P")
    assert c.recv_type("P") == b"\x01"
    c.close()


@at("127.0.0.62")
def test_input_recipes_in_use_and_writes(emu):
    a, b = RawRTDE(emu.host), RawRTDE(emu.host)
    assert a.version() and b.version()
    assert a.setup_inputs(["input_int_register_0", "input_double_register_3"]) == (1, ["INT32", "DOUBLE"])
    assert a.setup_inputs(["standard_digital_output_mask", "standard_digital_output"]) == (2, ["UINT8", "UINT8"])
    rid, types = b.setup_inputs(["input_int_register_0"])
    assert rid == 0 and types == ["IN_USE"]
    assert b.setup_inputs(["input_int_register_5"]) == (1, ["INT32"])
    assert b.setup_inputs(["nope"]) == (0, ["NOT_FOUND"])
    a.send("U", bytes([1]) + struct.pack(">id", 42, 2.5))
    a.send("U", bytes([2]) + struct.pack(">BB", 0b110, 0b010))
    assert emu.wait_until(lambda e: e.core.in_int[0] == 42 and e.digital_outputs == 0b010, 1.0)
    assert emu.core.in_double[3] == 2.5
    a.close()  # frees its registers
    time.sleep(0.05)
    assert b.setup_inputs(["input_int_register_0"]) == (2, ["INT32"])
    b.close()


@at("127.0.0.63")
def test_protocol_v1_and_text_message(emu):
    c = RawRTDE(emu.host)
    assert c.version(1)
    c.send("O", b"timestamp,actual_q")
    assert c.recv_type("O") == b"DOUBLE,VECTOR6D"  # v1: no recipe id
    c.send("S")
    assert c.recv_type("S") == b"\x01"
    p = c.recv_type("U")
    assert len(p) == 8 + 48  # v1: no recipe id in data packages
    c.send("M", P.text_message_payload("hello from v1"))
    assert emu.wait_until(lambda e: "hello from v1" in e.rtde_messages, 1.0)
    c.close()


@at("127.0.0.64")
def test_data_delay_and_suspension(emu):
    c = RawRTDE(emu.host)
    c.start_timestamps()

    def read_for(seconds: float) -> list[tuple[float, float, float]]:
        """(arrival monotonic, emulator time at arrival, package timestamp) of each package."""
        out = []
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            ts = struct.unpack(">d", c.recv_type("U")[1:])[0]
            out.append((time.monotonic(), emu.time, ts))
        return out

    emu.set_data_delay(0.3)
    got = read_for(0.8)
    lags = [now - ts for _, now, ts in got[-20:]]
    assert np.mean(lags) == pytest.approx(0.3, abs=0.05)
    emu.set_data_delay(0.0)
    read_for(0.5)  # the delayed ones drain
    before = read_for(0.05)
    emu.suspend_data(0.3)
    got = before + read_for(0.8)
    # judged by the packages' own timestamps, so that a slow reader does not matter:
    # one hole of 0.3 s (the missing packages are never sent), 8 ms steps elsewhere
    steps = np.diff([ts for _, _, ts in got])
    assert steps.max() == pytest.approx(0.3, abs=0.02)
    assert np.sum(steps > 0.009) == 1
    assert np.allclose(steps[steps <= 0.009], 0.008)
    c.close()


@at("127.0.0.71")
def test_go_silent_keeps_connections_open_and_answers_nothing(emu):
    c = RawRTDE(emu.host)
    c.start_timestamps()
    c.recv_type("U")  # data flows
    dash = socket.create_connection((emu.host, 29999), timeout=2.0)
    assert dash.recv(64).startswith(b"Connected")
    with pytest.raises(ValueError, match="unknown control script command"):
        emu.go_silent(on_command="NO_SUCH_COMMAND")
    emu.go_silent()
    c.buf.clear()
    c.s.settimeout(0.3)
    end = time.monotonic() + 1.0
    with contextlib.suppress(TimeoutError):  # what was already on its way may still arrive
        while time.monotonic() < end:
            c.s.recv(65536)
    with pytest.raises(TimeoutError):  # then nothing, and the connection stays open
        c.s.recv(65536)
    dash.settimeout(0.3)
    dash.sendall(b"robotmode\n")
    with pytest.raises(TimeoutError):
        dash.recv(64)
    late = socket.create_connection((emu.host, 29999), timeout=0.3)  # new connections: accepted, silent
    with pytest.raises(TimeoutError):
        late.recv(64)
    assert emu.client_count("rtde") == 1 and emu.client_count("dashboard") == 2
    emu.unstall()  # new connections answer again
    again = socket.create_connection((emu.host, 29999), timeout=2.0)
    assert again.recv(64).startswith(b"Connected")
    for s in (c.s, dash, late, again):
        s.close()


# ------------------------------------------------------------- script ports


def test_split_programs():
    progs, rest = split_programs("def a():\n  movej([0,0,0,0,0,0])\n")
    assert progs == [] and rest.startswith("def a()")
    progs, rest = split_programs(rest + "end\na()\nset_standard_digital_out(1, True)\n")
    assert progs == ["def a():\n  movej([0,0,0,0,0,0])\nend\n", "set_standard_digital_out(1, True)\n"]
    assert rest == ""
    info = parse_program(
        "def rtde_control():\n    global reg_offset_int = # int register offset\n24    x = 1\n"
        "    while keep_running:\n        if cmd == 9 or cmd == 11:\nend\n"
    )
    assert info.kind == "rtde_control" and info.reg_offset_int == 24
    assert info.realtime_commands == {9, 11}


@at("127.0.0.65")
def test_generic_program_on_secondary_port(emu):
    goal = [q + d for q, d in zip(Q0, [0.2, -0.1, 0, 0, 0, 0], strict=False)]
    prog = (
        "def my_prog():\n"
        '  textmsg("start")\n'
        f"  movej([{', '.join(map(repr, goal))}], a=2.0, v=1.0)\n"
        "  set_standard_digital_out(1, True)\n"
        "  x = 3 + 4\n"
        "  write_output_integer_register(5, x)\n"
        "  if x > 2:\n"
        "    halt\n"
        "  end\n"
        "end\n"
        "my_prog()\n"
    )
    with socket.create_connection((emu.host, 30002)) as s:
        s.sendall(prog.encode())
        assert emu.wait_until(lambda e: e.core.out_int[5] == 7, 3.0)
    assert np.allclose(emu.actual_q, goal)
    assert emu.digital_outputs & 0b10
    assert emu.wait_until(lambda e: e.runtime_state == RuntimeState.STOPPED, 1.0)
    assert emu.program_name == "my_prog"
    assert any("compound statement skipped" in m for _, m in emu.events)
    # a one-line command on the primary port runs at once
    with socket.create_connection((emu.host, 30001)) as s:
        s.sendall(b"set_standard_digital_out(4, True)\n")
        assert emu.wait_until(lambda e: e.digital_outputs & (1 << 4), 1.0)


# ---------------------------------------------------------------- dashboard


@at("127.0.0.66")
def test_dashboard_replies(emu):
    with socket.create_connection((emu.host, 29999), timeout=2.0) as s:
        f = s.makefile("rwb", buffering=0)
        assert f.readline() == b"Connected: Universal Robots Dashboard Server\n"

        def ask(cmd: str) -> str:
            f.write((cmd + "\n").encode())
            return f.readline().decode().rstrip("\n")

        assert ask("PolyscopeVersion") == "URSoftware 3.15.7.106331 (Nov 11 2021)"
        assert ask("robotmode") == "Robotmode: RUNNING"
        assert ask("safetystatus") == "Safetystatus: NORMAL"
        assert ask("is in remote control") == "true"
        assert ask("get serial number") == "2018300001"
        assert ask("running") == "Program running: false"
        assert ask("programState").startswith("STOPPED")
        assert ask("play") == "Failed to execute: play"  # nothing loaded
        emu.inject_protective_stop()
        assert ask("safetymode") == "Safetymode: PROTECTIVE_STOP"
        assert ask("unlock protective stop") == "Protective stop releasing"
        assert ask("safetymode") == "Safetymode: NORMAL"
        assert ask("power off") == "Powering off"
        assert ask("robotmode") == "Robotmode: POWER_OFF"
        assert ask("power on") == "Powering on"
        assert ask("brake release") == "Brake releasing"
        assert ask("robotmode") == "Robotmode: RUNNING"
        assert ask("fly away").startswith("could not understand")
        assert ask("quit") == "Disconnected"
        assert f.readline() == b""  # closed by the server


# ------------------------------------------------------------ motion model


def _run(core: ControllerCore, seconds: float) -> list[tuple[np.ndarray, np.ndarray]]:
    out = []
    for _ in range(int(round(seconds / core.dt))):
        core.tick()
        out.append((core.arm.q.copy(), core.arm.qd.copy()))
    return out


def test_movej_respects_limits_and_arrives_synchronised():
    core = ControllerCore(Q0)
    goal = np.asarray(Q0) + [3.0, -1.0, 0.5, 0, 0, 2.0]
    core.arm.start(JointMove(goal, v=10.0, a=40.0))  # asks for more than the UR10 can
    trace = _run(core, 4.0)
    qd = np.array([t[1] for t in trace])
    vmax, amax = np.asarray(UR10.vel_max), np.asarray(UR10.acc_max)
    assert np.all(np.abs(qd) <= vmax + 1e-9)
    acc = np.diff(qd, axis=0) / core.dt
    assert np.all(np.abs(acc) <= amax * 1.001 + 1e-9)
    assert np.allclose(core.arm.q, goal) and core.arm.motion is None
    # straight line in joint space: every sample is on the segment
    delta = goal - np.asarray(Q0)
    for q, _ in trace:
        s = (q[0] - Q0[0]) / delta[0]
        assert np.allclose(q, np.asarray(Q0) + s * delta, atol=1e-9)


def test_stop_and_speedj_limits():
    arm = SimulatedArm(Q0)
    arm.start(SpeedJMotion([5.0, 0, 0, 0, 0, -1.0], a=100.0))
    for _ in range(120):  # 0.96 s: accelerates at acc_max (3 rad/s^2) to vel_max
        arm.step(0.008)
    assert arm.qd[0] == pytest.approx(UR10.vel_max[0])  # clamped to 2.094 rad/s
    arm.start(StopMotion(2.0))
    n = 0
    while arm.motion is not None:
        arm.step(0.008)
        n += 1
    assert n * 0.008 == pytest.approx(UR10.vel_max[0] / 2.0, abs=0.02)
    assert np.allclose(arm.qd, 0.0)


def test_joint_limit_turns_into_protective_stop():
    q0 = list(Q0)
    q0[0] = UR10.q_upper[0] - 0.05
    core = ControllerCore(q0)
    core.arm.start(SpeedJMotion([0.5, 0, 0, 0, 0, 0], a=3.0))
    _run(core, 1.0)
    assert core.safety_mode == SafetyMode.PROTECTIVE_STOP
    assert core.arm.q[0] <= UR10.q_upper[0]


def test_trigger_at_q_fires_between_ticks():
    core = ControllerCore(Q0)
    fired = []
    from robots.ursim.controller import Trigger

    at = np.asarray(Q0) + [0.5, 0, 0, 0, 0, 0]
    core.add_trigger(Trigger("t", lambda: fired.append(core.arm.q[0]), at_q=at, tol=1e-3))
    core.arm.start(SpeedJMotion([2.0, 0, 0, 0, 0, 0], a=3.0))  # ~16 mrad per tick at full speed
    _run(core, 1.0)
    assert len(fired) == 1 and fired[0] == pytest.approx(at[0], abs=0.02)


# --------------------------------------------------- control service, CLI


@at("127.0.0.67")
def test_control_service(emu):
    c = ControlClient(emu.host, 29900)
    st = c.call("state")
    assert st["safety_mode"] == "NORMAL" and st["actual_q"] == pytest.approx(Q0)
    c.call("inject_protective_stop")
    assert emu.safety_mode == SafetyMode.PROTECTIVE_STOP
    c.call("drop_connections")  # the control connection itself survives
    assert c.call("ping") == "pong"
    with pytest.raises(RuntimeError, match="unknown op"):
        c.call("self_destruct")
    c.close()


def test_cli_runs_and_exits():
    t0 = time.monotonic()
    assert (
        main(["--host", "127.0.0.68", "--duration", "0.3", "--control-port", "0", "--protective-stop-at", "0.1"]) == 0
    )
    assert time.monotonic() - t0 < 3.0
    assert main(["--host", "10.1.2.3", "--duration", "0.1"]) == 2  # loopback only


def test_sockets_closed_on_stop():
    host = "127.0.0.69"
    threads_before = threading.active_count()
    for _ in range(3):  # rebinds at once: SO_REUSEADDR, everything closed on stop
        with URControllerEmulator(host) as e:
            c = RawRTDE(host)
            assert c.version()
            d = socket.create_connection((host, 29999))
            assert e.wait_until(lambda em: em.client_count() == 2, 1.0)
        assert not e.running
        with pytest.raises(ConnectionError):
            c.s.settimeout(1.0)
            while True:
                if not c.s.recv(65536):
                    raise ConnectionError("closed by the emulator")
        c.close()
        d.close()
        for port in (29999, 30001, 30002, 30003, 30004):
            with pytest.raises(OSError):
                socket.create_connection((host, port), timeout=0.5).close()
    assert threading.active_count() == threads_before


@at("127.0.0.70")
def test_refused_then_accepted_again(emu):
    emu.drop_connections(refuse_for=0.3)
    assert emu.wait_until(lambda e: not _can_connect(e.host), 1.0)
    assert emu.wait_until(lambda e: _can_connect(e.host), 2.0)
    emu.drop_connections(refuse_for=math.inf)
    assert emu.wait_until(lambda e: not _can_connect(e.host), 1.0)
    time.sleep(0.2)
    assert not _can_connect(emu.host)
    emu.allow_connections()
    assert emu.wait_until(lambda e: _can_connect(e.host), 1.0)


def _can_connect(host: str) -> bool:
    try:
        socket.create_connection((host, 30004), timeout=0.2).close()
        return True
    except OSError:
        return False


def test_non_loopback_refused():
    with pytest.raises(ValueError):
        URControllerEmulator("192.168.1.10")
