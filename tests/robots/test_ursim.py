"""The UR controller emulator driven by the real ur_rtde client (ur-rtde from PyPI).

The emulator runs in a child process (:class:`robots.ursim.remote.EmulatorProcess`)
because ur_rtde's interface constructors keep the GIL while they wait for the
controller.  Every test binds its own loopback address (``HOSTS``: 127.0.0.20
to 127.0.0.59 belong to these tests), so tests can run side by side, and
closes its clients and the emulator before it returns.
"""

from __future__ import annotations

import math
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

rtde_control = pytest.importorskip("rtde_control")
rtde_receive = pytest.importorskip("rtde_receive")
rtde_io = pytest.importorskip("rtde_io")
dashboard_client = pytest.importorskip("dashboard_client")

from robots.kinematics import fk  # noqa: E402
from robots.ursim import DEFAULT_Q0, RECOMMENDED_CONTROL_FLAGS, RobotMode, RuntimeState, SafetyMode  # noqa: E402
from robots.ursim.arm import matrix_to_pose  # noqa: E402
from robots.ursim.remote import EmulatorProcess  # noqa: E402

HOSTS = {
    "test_receive_interface_reads_state": "127.0.0.20",
    "test_movej_path_ends_at_goal": "127.0.0.21",
    "test_movej_single_sync": "127.0.0.22",
    "test_movej_async_progress_and_stopj": "127.0.0.23",
    "test_speedj_and_speedstop": "127.0.0.24",
    "test_servoj_follows_streamed_targets": "127.0.0.25",
    "test_teach_mode": "127.0.0.26",
    "test_watchdog_stops_program": "127.0.0.27",
    "test_io_interface": "127.0.0.28",
    "test_protective_stop_at_q_fails_move_and_stops_arm": "127.0.0.29",
    "test_protective_stop_at_time_during_async_move": "127.0.0.30",
    "test_emergency_stop": "127.0.0.31",
    "test_connection_dropped_mid_trajectory": "127.0.0.32",
    "test_connection_dropped_then_client_reconnects": "127.0.0.33",
    "test_script_stopped": "127.0.0.34",
    "test_slow_data_packages": "127.0.0.35",
    "test_missing_data_packages_disconnect_receiver": "127.0.0.36",
    "test_dashboard_client": "127.0.0.37",
    "test_e_series_remote_control_check": "127.0.0.38",
    "test_custom_script_function": "127.0.0.39",
    "test_servo_and_setters": "127.0.0.40",
    "test_sockets_freed_after_stop": "127.0.0.41",
    "test_a_failed_start_says_why": "127.0.0.42",
    "test_the_emulator_stops_when_the_process_that_started_it_dies": "127.0.0.43",
}
assert len(set(HOSTS.values())) == len(HOSTS)

FLAGS = RECOMMENDED_CONTROL_FLAGS  # FLAG_UPLOAD_SCRIPT | FLAG_DISABLE_REMOTE_CONTROL_CHECK
Q0 = list(DEFAULT_Q0)


@pytest.fixture
def host(request: pytest.FixtureRequest) -> str:
    return HOSTS[request.node.originalname]


@pytest.fixture
def emu(host: str, tmp_path: Path):
    e = EmulatorProcess(host, log_path=tmp_path / "ursim.log", verbose=True)
    e.start()
    yield e
    try:
        for t, msg in e.events:
            print(f"[ursim {t:7.3f}] {msg}")
    except Exception:  # noqa: BLE001 - the emulator may be gone already
        print(f"[ursim] no events: the emulator process is gone (exit status {e.proc and e.proc.poll()})")
    e.stop()
    print(e.log_text())  # shown by pytest only when the test failed


class Clients:
    """ur_rtde interfaces made in a test, disconnected at its end.

    Closing only drops the objects: ur_rtde's destructors disconnect, and
    every ``disconnect()`` sleeps 0.5 s, so an explicit call first would
    cost that twice.
    """

    def __init__(self, host: str):
        self.host = host
        self.made: list = []

    def receive(self, **kw):
        r = rtde_receive.RTDEReceiveInterface(self.host, **kw)
        self.made.append(r)
        return r

    def control(self, flags: int = FLAGS, frequency: float = -1.0):
        c = rtde_control.RTDEControlInterface(self.host, frequency, flags)
        self.made.append(c)
        return c

    def io(self):
        i = rtde_io.RTDEIOInterface(self.host)
        self.made.append(i)
        return i

    def close(self) -> None:
        while self.made:
            self.made.pop()  # the destructor disconnects


@pytest.fixture
def clients(emu, host: str):
    c = Clients(host)
    yield c
    c.close()


def wait_for(pred, timeout: float = 3.0, poll: float = 0.005) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(poll)
    return bool(pred())


def moved(q, dq) -> list[float]:
    return [a + b for a, b in zip(q, dq, strict=False)]


# --------------------------------------------------------------------------


def test_receive_interface_reads_state(emu, clients):
    r = clients.receive()
    assert r.isConnected()
    assert np.allclose(r.getActualQ(), Q0)
    assert np.allclose(r.getTargetQ(), Q0)
    assert np.allclose(r.getActualQd(), 0.0)
    assert np.allclose(r.getActualTCPPose(), matrix_to_pose(fk(np.asarray(Q0))), atol=1e-9)
    assert r.getRobotMode() == RobotMode.RUNNING
    assert r.getSafetyMode() == SafetyMode.NORMAL
    assert not r.isProtectiveStopped() and not r.isEmergencyStopped()
    assert r.getRuntimeState() == RuntimeState.STOPPED  # no program yet
    t0 = r.getTimestamp()
    time.sleep(0.2)
    dt = r.getTimestamp() - t0
    assert 0.1 < dt < 0.5  # the controller clock advances in real time
    assert r.getJointMode() == [253] * 6  # JOINT_RUNNING_MODE


def test_movej_path_ends_at_goal(emu, clients):
    r = clients.receive()
    c = clients.control()
    assert c.isProgramRunning()
    q = Q0
    waypoints = [
        moved(q, [0.25, 0, 0, 0, 0, 0]),
        moved(q, [0.25, 0.2, -0.2, 0, 0, 0]),
        moved(q, [0.1, 0.1, 0, 0, 0.3, 0]),
    ]
    path = [wp + [1.0, 2.0, 0.0] for wp in waypoints]  # q, v (rad/s), a (rad/s^2), blend (m)
    t0 = time.monotonic()
    assert c.moveJ(path)
    elapsed = time.monotonic() - t0
    assert np.allclose(r.getActualQ(), waypoints[-1], atol=1e-9)
    assert np.allclose(r.getActualQd(), 0.0)
    assert np.allclose(emu.actual_q, waypoints[-1], atol=1e-9)
    assert np.allclose(r.getActualTCPPose(), matrix_to_pose(fk(np.asarray(waypoints[-1]))), atol=1e-6)
    rec = [cmd for cmd in emu.commands if cmd.name == "MOVE_PATH"]
    assert len(rec) == 1 and rec[0].args["async"] == 0
    assert np.allclose([w[1] for w in rec[0].args["waypoints"]], waypoints)
    # the path form re-uploads the control script with the path injected
    assert any("movej([" in s and "signal_async_progress(2)" in s for s in emu.scripts)
    # three stops at rest: each segment is at least its triangular profile
    assert elapsed > 3 * 2 * math.sqrt(0.15 / 2.0) * 0.9


def test_movej_single_sync(emu, clients):
    r = clients.receive()
    c = clients.control()
    goal = moved(Q0, [0.4, -0.2, 0.1, 0, 0, -0.3])
    t0 = time.monotonic()
    assert c.moveJ(goal, 1.05, 1.4)
    elapsed = time.monotonic() - t0
    # leading joint 0.4 rad at v=1.05, a=1.4: triangular profile, 2*sqrt(0.4/1.4) s
    assert elapsed == pytest.approx(2 * math.sqrt(0.4 / 1.4), abs=0.15)
    assert np.allclose(r.getActualQ(), goal, atol=1e-9)
    names = emu.command_names()
    assert "MOVEJ" in names
    mv = [cmd for cmd in emu.commands if cmd.name == "MOVEJ"][-1]
    assert mv.args["q"] == pytest.approx(goal) and mv.args["v"] == pytest.approx(1.05)
    assert mv.args["a"] == pytest.approx(1.4)
    # a target beyond the joint limits fails the command (the control script errors out)
    assert not c.moveJ(moved(Q0, [7.0, 0, 0, 0, 0, 0]), 1.0, 1.0)
    assert not c.isProgramRunning()


def test_movej_async_progress_and_stopj(emu, clients):
    r = clients.receive()
    c = clients.control()
    goal = moved(Q0, [1.5, 0, 0, 0, 0, 0])
    t0 = time.monotonic()
    assert c.moveJ(goal, 1.0, 1.0, True)
    assert time.monotonic() - t0 < 0.3  # returns at once
    assert wait_for(lambda: c.getAsyncOperationProgressEx().isAsyncOperationRunning(), 1.0)
    assert wait_for(lambda: abs(r.getActualQd()[0]) > 0.3, 2.0)
    c.stopJ(2.0, False)
    assert np.allclose(r.getActualQd(), 0.0)
    q = r.getActualQ()
    assert 0.05 < q[0] - Q0[0] < 1.4  # stopped on the way
    assert not c.getAsyncOperationProgressEx().isAsyncOperationRunning()
    assert [n for n in emu.command_names() if n in ("MOVEJ", "STOPJ")] == ["MOVEJ", "STOPJ"]
    # an async move that runs to its end reports itself finished
    assert c.moveJ(Q0, 1.0, 2.0, True)
    assert wait_for(lambda: not c.getAsyncOperationProgressEx().isAsyncOperationRunning(), 3.0)
    assert np.allclose(r.getActualQ(), Q0, atol=1e-9)


def test_speedj_and_speedstop(emu, clients):
    r = clients.receive()
    c = clients.control()
    assert c.speedJ([0.3, 0, 0, 0, 0, -0.2], 1.0, 0.008)
    time.sleep(0.6)
    qd = r.getActualQd()
    assert qd[0] == pytest.approx(0.3, abs=1e-6) and qd[5] == pytest.approx(-0.2, abs=1e-6)
    assert c.speedStop(2.0)
    assert np.allclose(r.getActualQd(), 0.0)
    q = r.getActualQ()
    assert q[0] - Q0[0] == pytest.approx(-(q[5] - Q0[5]) * 1.5, rel=0.05)
    assert 0.1 < q[0] - Q0[0] < 0.3


def test_servoj_follows_streamed_targets(emu, clients):
    r = clients.receive()
    c = clients.control()
    n = 75  # 0.6 s at 125 Hz
    for i in range(n + 1):
        t_start = c.initPeriod()
        target = moved(Q0, [0.3 * i / n, 0, 0, 0, -0.2 * i / n, 0])
        assert c.servoJ(target, 0.5, 0.5, 0.008, 0.1, 300)
        c.waitPeriod(t_start)
    # hold the last target for a moment: the arm settles on it
    for _ in range(60):
        t_start = c.initPeriod()
        c.servoJ(target, 0.5, 0.5, 0.008, 0.1, 300)
        c.waitPeriod(t_start)
    assert c.servoStop(5.0)
    assert np.allclose(r.getActualQ(), target, atol=5e-3)
    assert emu.command_names().count("SERVOJ") > n // 2


def test_teach_mode(emu, clients):
    r = clients.receive()
    c = clients.control()
    assert c.teachMode()
    assert emu.teach_mode
    q_hand = moved(Q0, [0.1, 0.05, 0, 0, 0, 0])
    emu.move_by_hand(q_hand)
    assert wait_for(lambda: np.allclose(r.getActualQ(), q_hand), 1.0)
    assert c.endTeachMode()
    assert not emu.teach_mode
    assert [n for n in emu.command_names() if "TEACH" in n] == ["TEACH_MODE", "END_TEACH_MODE"]


def test_watchdog_stops_program(emu, clients):
    c = clients.control()
    r = clients.receive()
    assert c.setWatchdog(10.0)  # at least 10 Hz on input_int_register_0
    for _ in range(20):  # 0.4 s of kicks at 50 Hz: the program keeps running
        assert c.kickWatchdog()
        time.sleep(0.02)
    assert emu.program_running
    time.sleep(0.4)  # no kick for 0.4 s > 1/10 s
    assert wait_for(lambda: not c.isProgramRunning(), 1.0)
    assert r.getRuntimeState() == RuntimeState.STOPPED
    assert any("watchdog" in m for _, m in emu.events)
    assert not c.moveJ(moved(Q0, [0.1, 0, 0, 0, 0, 0]))


def test_io_interface(emu, clients):
    r = clients.receive()
    io = clients.io()
    assert io.setStandardDigitalOut(2, True)
    assert io.setToolDigitalOut(1, True)
    assert io.setConfigurableDigitalOut(0, True)
    assert wait_for(lambda: r.getDigitalOutState(2) and r.getDigitalOutState(17) and r.getDigitalOutState(8), 1.0)
    assert emu.digital_outputs == (1 << 2) | (1 << 17) | (1 << 8)
    assert io.setStandardDigitalOut(2, False)
    assert wait_for(lambda: not r.getDigitalOutState(2), 1.0)
    assert io.setSpeedSlider(0.5)
    assert wait_for(lambda: r.getTargetSpeedFraction() == pytest.approx(0.5), 1.0)
    assert io.setAnalogOutputVoltage(1, 0.25)
    assert wait_for(lambda: r.getStandardAnalogOutput1() == pytest.approx(0.25), 1.0)
    # the speed slider slows trajectories down: same move, twice the time
    c = clients.control()
    t0 = time.monotonic()
    assert c.moveJ(moved(Q0, [0.2, 0, 0, 0, 0, 0]), 1.0, 2.0)
    assert time.monotonic() - t0 == pytest.approx(2 * 2 * math.sqrt(0.2 / 2.0), abs=0.15)


def test_protective_stop_at_q_fails_move_and_stops_arm(emu, clients):
    r = clients.receive()
    c = clients.control()
    goal = moved(Q0, [1.0, 0, 0, 0, 0, 0])
    trigger = moved(Q0, [0.4, 0, 0, 0, 0, 0])
    emu.inject_protective_stop(at_q=trigger)
    assert not c.moveJ(goal, 1.0, 1.4)  # the command fails ...
    assert r.isProtectiveStopped()  # ... the client sees the protective stop ...
    assert r.getSafetyMode() == SafetyMode.PROTECTIVE_STOP
    assert wait_for(lambda: np.allclose(r.getActualQd(), 0.0), 1.0)  # ... and the arm stops
    q = r.getActualQ()
    assert 0.4 - 0.02 <= q[0] - Q0[0] < 0.5  # near the trigger (stopping at 15 rad/s^2), far from the goal
    assert not c.isProgramRunning()  # the program is paused
    assert r.getRuntimeState() == RuntimeState.PAUSED
    assert not c.moveJ(goal, 1.0, 1.4)  # further commands fail
    # recovery as on a real robot: unlock, re-upload the script, move on
    d = dashboard_client.DashboardClient(emu.host)
    d.connect()
    d.unlockProtectiveStop()
    d.disconnect()
    assert wait_for(lambda: not r.isProtectiveStopped(), 1.0)
    assert c.reuploadScript()
    assert wait_for(c.isProgramRunning, 2.0)
    assert c.moveJ(goal, 1.0, 1.4)
    assert np.allclose(r.getActualQ(), goal, atol=1e-9)


def test_protective_stop_at_time_during_async_move(emu, clients):
    r = clients.receive()
    c = clients.control()
    assert c.moveJ(moved(Q0, [1.5, 0, 0, 0, 0, 0]), 1.0, 1.0, True)
    t_inject = emu.time + 0.3
    emu.inject_protective_stop(at_time=t_inject)
    assert wait_for(r.isProtectiveStopped, 2.0)
    assert r.getTimestamp() >= t_inject - 1e-6
    assert wait_for(lambda: np.allclose(r.getActualQd(), 0.0), 1.0)
    assert not c.moveJ(Q0, 1.0, 1.0)
    assert any("PROTECTIVE STOP" in m for _, m in emu.events)


def test_emergency_stop(emu, clients):
    r = clients.receive()
    c = clients.control()
    assert c.moveJ(moved(Q0, [1.0, 0, 0, 0, 0, 0]), 1.0, 1.0, True)
    emu.emergency_stop(after=0.2)
    assert wait_for(r.isEmergencyStopped, 2.0)
    assert r.getSafetyMode() == SafetyMode.ROBOT_EMERGENCY_STOP
    assert wait_for(lambda: r.getRobotMode() == RobotMode.POWER_OFF, 1.0)  # stopped, then powered off
    assert np.allclose(r.getActualQd(), 0.0)
    assert not c.isProgramRunning()
    assert not c.moveJ(Q0, 1.0, 1.0)
    emu.release_emergency_stop()
    emu.power_on()
    assert wait_for(lambda: r.getSafetyMode() == SafetyMode.NORMAL and r.getRobotMode() == RobotMode.RUNNING, 1.0)
    assert c.reuploadScript()
    assert wait_for(c.isProgramRunning, 2.0)
    assert c.moveJ(Q0, 1.0, 2.0)


def test_connection_dropped_mid_trajectory(emu, clients):
    r = clients.receive()
    c = clients.control()
    goal = moved(Q0, [0.8, 0, 0, 0, 0, 0])
    assert c.moveJ(goal, 1.0, 1.4, True)
    emu.drop_connections(after=0.3, refuse_for=math.inf)
    assert wait_for(lambda: not r.isConnected(), 2.0)
    # the control interface tries to reconnect at once, is refused, and gives up
    assert wait_for(lambda: not c.isConnected(), 3.0)
    # the controller is not affected: the program runs on and the arm reaches its goal
    assert emu.wait_until(lambda e: np.allclose(e.actual_q, goal, atol=1e-9), 3.0)
    assert emu.program_running
    assert emu.client_count("rtde") == 0
    with pytest.raises(OSError):
        socket.create_connection((emu.host, 30004), timeout=0.5).close()


def test_connection_dropped_then_client_reconnects(emu, clients):
    # ur_rtde 1.6.5's automatic reconnection of RTDEControlInterface loops once it
    # succeeds (its receive thread never clears its reconnect flag), so the pattern
    # that works is: the network is gone for a moment (connections refused), the
    # client gives up, and the caller reconnects explicitly.
    r = clients.receive()
    c = clients.control()
    assert c.moveJ(moved(Q0, [0.3, 0, 0, 0, 0, 0]), 1.0, 1.4, True)
    emu.drop_connections(after=0.1, refuse_for=0.5)
    assert wait_for(lambda: not r.isConnected() and not c.isConnected(), 2.0)
    assert wait_for(lambda: _listening(emu.host), 2.0)
    assert c.reconnect()
    assert wait_for(c.isProgramRunning, 2.0)
    assert r.reconnect()
    goal = moved(Q0, [-0.2, 0, 0, 0, 0, 0])
    assert c.moveJ(goal, 1.0, 1.4)
    assert np.allclose(r.getActualQ(), goal, atol=1e-9)
    # the re-upload stopped the old control script and started a new one
    assert len([s for s in emu.scripts if "def rtde_control" in s]) >= 2


def _listening(host: str, port: int = 30004) -> bool:
    try:
        socket.create_connection((host, port), timeout=0.2).close()
        return True
    except OSError:
        return False


def test_script_stopped(emu, clients):
    r = clients.receive()
    c = clients.control()
    assert c.moveJ(moved(Q0, [1.0, 0, 0, 0, 0, 0]), 1.0, 1.0, True)
    emu.stop_script(after=0.2)
    assert wait_for(lambda: not c.isProgramRunning(), 2.0)
    assert r.getRuntimeState() == RuntimeState.STOPPED
    assert wait_for(lambda: np.allclose(r.getActualQd(), 0.0), 1.0)  # the arm stops with the program
    assert not c.moveJ(Q0, 1.0, 1.0)  # commands fail: no control script
    assert c.reuploadScript()
    assert wait_for(c.isProgramRunning, 2.0)
    assert c.moveJ(Q0, 1.0, 2.0)


def test_slow_data_packages(emu, clients):
    r = clients.receive()
    emu.set_data_delay(0.4)
    time.sleep(0.8)
    lag = emu.time - r.getTimestamp()
    assert 0.3 < lag < 0.6
    emu.set_data_delay(0.0)
    assert wait_for(lambda: emu.time - r.getTimestamp() < 0.1, 2.0)
    assert r.isConnected()


def test_missing_data_packages_disconnect_receiver(emu, clients):
    r = clients.receive()
    t_last = r.getTimestamp()
    emu.suspend_data()  # no more data packages
    time.sleep(0.5)
    assert r.getTimestamp() - t_last < 0.1  # the client's state is frozen
    # ur_rtde gives up after 2.5 s without data
    assert wait_for(lambda: not r.isConnected(), 4.0)
    emu.resume_data()
    assert r.reconnect()
    assert wait_for(lambda: r.getTimestamp() > t_last + 2.0, 1.0)


def test_dashboard_client(emu, host):
    d = dashboard_client.DashboardClient(host)
    d.connect()
    try:
        assert d.isConnected()
        assert d.polyscopeVersion() == "3.15.7.106331"
        assert "RUNNING" in str(d.robotmode())
        assert "NORMAL" in str(d.safetystatus())
        assert d.getRobotModel() == "UR10"
        assert not d.running()
        emu.inject_protective_stop()
        assert "PROTECTIVE_STOP" in str(d.safetystatus())
        d.unlockProtectiveStop()
        assert "NORMAL" in str(d.safetystatus())
        d.closeSafetyPopup()
        d.popup("hello")
        d.closePopup()
        d.stop()
    finally:
        d.disconnect()
    log = emu.dashboard_log
    assert "PolyscopeVersion" in log and "unlock protective stop" in log


def test_e_series_remote_control_check(host, tmp_path):
    # PolyScope 5.11: ur_rtde asks the dashboard for the serial number and, on a
    # host other than 127.0.0.1/localhost, whether the robot is in remote control.
    emu = EmulatorProcess(
        host, controller_version=(5, 11, 1, 108318), rate=500, log_path=tmp_path / "e.log", verbose=True
    )
    with emu:
        try:
            r = rtde_receive.RTDEReceiveInterface(host)
            c = rtde_control.RTDEControlInterface(host)  # default flags: remote-control check on
            try:
                assert c.isProgramRunning()
                t0 = r.getTimestamp()
                time.sleep(0.1)
                assert r.getTimestamp() - t0 == pytest.approx(0.1, abs=0.05)
                assert c.moveJ(moved(Q0, [0.2, 0, 0, 0, 0, 0]), 1.0, 2.0)
            finally:
                del c, r  # the destructors disconnect
        except BaseException:
            # One CI run lost every connection here at once (the emulator process died or its
            # loop stopped): its exit status and log say which.
            print(f"emulator exit status: {emu.proc and emu.proc.poll()}\n{emu.log_text()}")
            raise
        log = emu.dashboard_log
        assert "is in remote control" in log and "get serial number" in log
    with EmulatorProcess(
        host, controller_version=(5, 11, 1, 108318), remote_control=False, log_path=tmp_path / "e2.log"
    ):
        with pytest.raises(RuntimeError, match="remote control"):
            rtde_control.RTDEControlInterface(host)
        # FLAG_DISABLE_REMOTE_CONTROL_CHECK skips the check
        c = rtde_control.RTDEControlInterface(host, -1.0, FLAGS)
        assert c.isProgramRunning()
        del c


def test_custom_script_function(emu, clients):
    r = clients.receive()
    c = clients.control()
    goal = moved(Q0, [0.15, 0, 0, 0, 0, 0])
    script = f"movej([{', '.join(repr(v) for v in goal)}], a=2.0, v=1.0)\nset_standard_digital_out(3, True)"
    assert c.sendCustomScriptFunction("custom_move", script)
    assert np.allclose(r.getActualQ(), goal, atol=1e-9)
    assert r.getDigitalOutState(3)
    assert c.isProgramRunning()  # ur_rtde re-uploaded its control script afterwards
    assert c.moveJ(Q0, 1.0, 2.0)


def test_servo_and_setters(emu, clients):
    r = clients.receive()
    c = clients.control()
    assert c.setTcp([0, 0, 0.16, 0, 0, 0])
    assert emu.call("state")["tcp_offset"] == pytest.approx([0, 0, 0.16, 0, 0, 0])
    offset = np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.16], [0, 0, 0, 1.0]])
    expected = matrix_to_pose(fk(np.asarray(Q0)) @ offset)
    # The receive interface holds the last data package: the new TCP shows in the next one (8 ms), which
    # on a loaded machine may come after this line; it must come within a few packages.
    assert wait_for(lambda: np.allclose(r.getActualTCPPose(), expected, atol=1e-6), 0.5), r.getActualTCPPose()
    pose = r.getActualTCPPose()
    assert c.setPayload(1.5, [0, 0, 0.05])
    assert wait_for(lambda: r.getPayload() == pytest.approx(1.5), 1.0)
    assert c.getTCPOffset() == pytest.approx([0, 0, 0.16, 0, 0, 0])
    fk_pose = c.getForwardKinematics()
    assert fk_pose == pytest.approx(pose, abs=1e-6)
    q_ik = c.getInverseKinematics(pose)
    assert q_ik == pytest.approx(Q0, abs=1e-6)
    assert c.isJointsWithinSafetyLimits(Q0)
    assert not c.isJointsWithinSafetyLimits(moved(Q0, [7.0, 0, 0, 0, 0, 0]))
    # moveL: straight TCP line 10 cm down
    target = list(pose)
    target[2] -= 0.1
    assert c.moveL(target, 0.25, 1.2)
    assert np.allclose(r.getActualTCPPose(), target, atol=1e-5)
    assert c.isSteady()


def test_sockets_freed_after_stop(host, tmp_path):
    for _ in range(2):  # the same address binds again at once (SO_REUSEADDR)
        with EmulatorProcess(host, log_path=tmp_path / "s.log") as emu:
            r = rtde_receive.RTDEReceiveInterface(host)
            assert r.isConnected()
            del r
        assert emu.proc is None
        with pytest.raises(OSError):
            socket.create_connection((host, 30004), timeout=0.5).close()


def test_a_failed_start_says_why(host):
    with EmulatorProcess(host):
        # a second emulator on the same address cannot bind: the error carries the child's own words
        why = r"exited with status 2 \(ursim: cannot start on .*Address already in use"
        with pytest.raises(RuntimeError, match=why):
            EmulatorProcess(host, control_port=29901).start()


def _gone(pid: int) -> bool:
    """Whether process ``pid`` has exited (a zombie waiting for a reaper counts as exited)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return True
    return state in ("Z", "X")


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="reads /proc")
def test_the_emulator_stops_when_the_process_that_started_it_dies(host):
    # A parent that dies without stopping its emulator (a crashed test worker) must not leave it
    # holding the address and ports for the next run.
    code = (
        "import os, sys; from robots.ursim.remote import EmulatorProcess; "
        f"e = EmulatorProcess({host!r}).start(); print(e.proc.pid, flush=True); os._exit(0)"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60,
                         env={**os.environ, "PYTHONPATH": str(ROOT)})  # fmt: skip
    child = int(out.stdout.split()[-1])
    assert wait_for(lambda: _gone(child), 5.0), f"emulator {child} outlived the process that started it"
    with EmulatorProcess(host) as emu:  # its address is free again
        assert emu.proc is not None and emu.proc.poll() is None
