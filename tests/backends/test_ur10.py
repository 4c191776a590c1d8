"""UR10 backend without a robot: configuration, connection errors, and the execution
path against fake ur_rtde interfaces (validation, preview, rejection, faults)."""

from __future__ import annotations

import argparse
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from tamp.backends.ur10 import (
    ENV_GRIPPER,
    ENV_HOST,
    ENV_SPEED,
    GripperConfig,
    RtdeInterfaces,
    UR10Backend,
    UR10Config,
    add_ur10_arguments,
    connection,
    load_ur10_config,
    pose_vector_to_matrix,
    probe_controller,
    ur10_config_from_args,
)
from tamp.errors import BackendError, ConnectionFailed, NotSupported, RobotStopped, TampError, TrajectoryRejected

ROOT = Path(__file__).resolve().parents[2]
Q0 = np.array([0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0])


def smooth(q0, q1, duration=0.4, n=41):
    t = np.linspace(0.0, duration, n)
    u = t / duration
    s, sd = 3 * u**2 - 2 * u**3, (6 * u - 6 * u**2) / duration
    q0, q1 = np.asarray(q0, float), np.asarray(q1, float)
    return SimpleNamespace(t=t, q=q0 + s[:, None] * (q1 - q0), qd=sd[:, None] * (q1 - q0))


# =============================================================================
# configuration
# =============================================================================


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "ur10.yaml"
    p.write_text(text)
    return p


def test_defaults_without_a_config_file(tmp_path):
    cfg = load_ur10_config(env={"XDG_CONFIG_HOME": str(tmp_path)})
    assert cfg.host == "192.168.1.10" and cfg.gripper.driver == "schunk_egh"
    assert cfg.source == f"{tmp_path}/tamp/ur10.yaml (not present)"


def test_the_default_config_path_is_read_when_present(tmp_path):
    (tmp_path / "tamp").mkdir()
    (tmp_path / "tamp" / "ur10.yaml").write_text("host: 10.0.0.5\n")
    cfg = load_ur10_config(env={"XDG_CONFIG_HOME": str(tmp_path)})
    assert cfg.host == "10.0.0.5" and cfg.source.endswith("tamp/ur10.yaml")


def test_file_then_environment_then_flags(tmp_path):
    path = write(
        tmp_path, "host: 10.0.0.1\nspeed_scaling: 0.3\ngripper:\n  driver: rh_p12_rn\n  serial_port: /dev/ttyUSB3\n"
    )
    cfg = load_ur10_config(path, env={})
    assert (cfg.host, cfg.speed_scaling, cfg.gripper.driver, cfg.gripper.serial_port) == (
        "10.0.0.1",
        0.3,
        "rh_p12_rn",
        "/dev/ttyUSB3",
    )
    assert cfg.source == str(path)
    env = {ENV_HOST: "10.0.0.2", ENV_SPEED: "0.6", ENV_GRIPPER: "none"}
    cfg = load_ur10_config(path, env=env)
    assert (cfg.host, cfg.speed_scaling, cfg.gripper.driver, cfg.source) == ("10.0.0.2", 0.6, "none", f"${ENV_HOST}")
    assert cfg.gripper.serial_port == "/dev/ttyUSB3"  # the rest of the file is kept
    cfg = load_ur10_config(
        path, env=env, overrides={"host": "10.0.0.3", "speed_scaling": 0.9, "gripper_driver": "schunk_egh"}
    )
    assert (cfg.host, cfg.speed_scaling, cfg.gripper.driver, cfg.source) == ("10.0.0.3", 0.9, "schunk_egh", "--host")


def test_the_config_path_may_come_from_the_environment(tmp_path):
    path = write(tmp_path, "host: 10.1.1.1\n")
    assert load_ur10_config(env={"TAMP_UR_CONFIG": str(path)}).host == "10.1.1.1"


@pytest.mark.parametrize(
    "text, message",
    [
        (
            "host: 1.2.3.4\nspeed_scalling: 0.5\n",
            r"ur10.yaml:2: speed_scalling: unknown key \(did you mean 'speed_scaling'\?\)",
        ),
        ("speed_scaling: 1.5\n", r"ur10.yaml:1: speed_scaling: 1.5 is outside \[0.001, 1\]"),
        ("frequency: fast\n", r"ur10.yaml:1: frequency: expected float, got 'fast'"),
        (
            "gripper:\n  driver: schunk\n",
            r"ur10.yaml:2: gripper.driver: unknown gripper driver 'schunk' \(did you mean 'schunk_egh'\?\)",
        ),
        ("gripper:\n  registers:\n    status: x\n", r"ur10.yaml:3: gripper.registers.status: expected int"),
        ("yes: true\n", r"ur10.yaml:1: yes: confirmation can only be skipped on the command line"),
        ("host: [1\n", r"ur10.yaml:2: not valid YAML"),
        ("- a\n- b\n", r"expected a mapping"),
    ],
)
def test_config_errors_name_file_line_and_key(tmp_path, text, message):
    with pytest.raises(TampError, match=message):
        load_ur10_config(write(tmp_path, text), env={})


def test_a_missing_explicit_config_file_is_an_error(tmp_path):
    with pytest.raises(TampError, match=r"no such robot config file"):
        load_ur10_config(tmp_path / "nope.yaml", env={})


def test_environment_errors_name_the_variable():
    with pytest.raises(TampError, match=r"\$TAMP_UR_SPEED_SCALING: expected a number"):
        load_ur10_config(env={ENV_SPEED: "fast"})
    with pytest.raises(TampError, match=r"\$TAMP_UR_SPEED_SCALING: 0 is outside"):
        load_ur10_config(env={ENV_SPEED: "0"})
    with pytest.raises(TampError, match=r"\$TAMP_GRIPPER: unknown gripper driver 'rh_p12'"):
        load_ur10_config(env={ENV_GRIPPER: "rh_p12"})


def test_cli_flags(tmp_path):
    path = write(tmp_path, "host: 10.0.0.1\n")
    parser = add_ur10_arguments(argparse.ArgumentParser())
    args = parser.parse_args(
        [
            "--robot-config",
            str(path),
            "--host",
            "10.9.9.9",
            "--speed-scaling",
            "0.5",
            "--gripper-driver",
            "none",
            "--preview",
            "--yes",
        ]
    )
    cfg = ur10_config_from_args(args, env={})
    assert (cfg.host, cfg.speed_scaling, cfg.gripper.driver, cfg.preview, cfg.yes) == (
        "10.9.9.9",
        0.5,
        "none",
        True,
        True,
    )
    cfg = ur10_config_from_args(parser.parse_args(["--robot-config", str(path)]), env={})
    assert (cfg.host, cfg.preview, cfg.yes) == ("10.0.0.1", False, False)
    with pytest.raises(TampError, match=r"--speed-scaling: 2 is outside"):
        ur10_config_from_args(parser.parse_args(["--speed-scaling", "2"]), env={})


# =============================================================================
# connecting to nothing
# =============================================================================


def test_nothing_listening_fails_fast_naming_the_host():
    cfg = UR10Config(host="127.0.0.201", source="/etc/ur10.yaml")
    start = time.monotonic()
    with pytest.raises(ConnectionFailed) as e:
        UR10Backend(cfg)
    assert time.monotonic() - start < 10.0
    msg = str(e.value)
    assert msg.startswith("cannot reach UR controller at 127.0.0.201:30004")
    assert "check the robot is on, the network cable and the IP in /etc/ur10.yaml / --host / TAMP_UR_HOST" in msg
    assert "\n" not in msg


def test_a_port_that_accepts_but_does_not_speak_rtde_times_out():
    srv = socket.socket()
    srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    srv.bind(("127.0.0.202", 30004))
    srv.listen(1)
    held = []
    threading.Thread(target=lambda: held.append(srv.accept()), daemon=True).start()
    try:
        start = time.monotonic()
        with pytest.raises(
            ConnectionFailed, match=r"cannot reach UR controller at 127.0.0.202:30004: no answer within 0.5 s"
        ):
            probe_controller("127.0.0.202", timeout=0.5, hint="x")
        assert time.monotonic() - start < 2.0
    finally:
        for conn, _ in held:
            conn.close()
        srv.close()


def test_the_cli_check_prints_one_line_and_exits_2():
    start = time.monotonic()
    proc = subprocess.run(
        [sys.executable, "-m", "tamp.backends.ur10", "--host", "127.0.0.203"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=30,
        check=False,
    )
    assert time.monotonic() - start < 10.0
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr
    assert lines[0].startswith("error: cannot reach UR controller at 127.0.0.203:30004")
    assert lines[0].endswith("check the robot is on, the network cable and the IP given with --host")


# =============================================================================
# fake ur_rtde interfaces: a perfect arm
# =============================================================================


class FakeReceive:
    def __init__(self, q):
        self.q = np.array(q, float)
        self.connected = True
        self.estop = self.pstop = False
        self.safety_mode, self.robot_mode = 1, 7
        self.stamp = 0.0
        self.scaling = 1.0

    def isConnected(self):
        return self.connected

    def isEmergencyStopped(self):
        return self.estop

    def isProtectiveStopped(self):
        return self.pstop

    def getSafetyMode(self):
        return self.safety_mode

    def getRobotMode(self):
        return self.robot_mode

    def getActualQ(self):
        return list(self.q)

    def getActualQd(self):
        return [0.0] * 6

    def getActualTCPPose(self):
        return [0.1, 0.2, 0.3, 0.0, 0.0, 0.0]

    def getSpeedScalingCombined(self):
        return self.scaling

    def getTimestamp(self):
        self.stamp += 0.008
        return self.stamp

    def disconnect(self):
        self.connected = False


class FakeControl:
    def __init__(self, receive: FakeReceive):
        self.r = receive
        self.calls: list[tuple] = []
        self.running = True
        self.reject_after: int | None = None  # servoJ returns False after this many calls
        self.on_servo = None

    def _log(self, *c):
        self.calls.append(c)

    def names(self):
        return [c[0] for c in self.calls]

    def isConnected(self):
        return self.r.connected

    def isProgramRunning(self):
        return self.running

    def initPeriod(self):
        return time.monotonic()

    def waitPeriod(self, t0):
        pass

    def servoJ(self, q, v, a, t, lookahead, gain):
        self._log("servoJ", list(q), t, lookahead, gain)
        n = self.names().count("servoJ")
        if self.reject_after is not None and n > self.reject_after:
            return False
        self.r.q = np.array(q, float)
        if self.on_servo:
            self.on_servo(n)
        return True

    def speedJ(self, qd, a, t):
        self._log("speedJ", list(qd), a, t)
        self.r.q = self.r.q + np.asarray(qd) * t
        return True

    def servoStop(self, a=10.0):
        self._log("servoStop", a)
        return True

    def speedStop(self, a=10.0):
        self._log("speedStop", a)
        return True

    def stopJ(self, a=2.0, asynchronous=False):
        self._log("stopJ", a)

    def setWatchdog(self, f):
        self._log("setWatchdog", f)
        return True

    def zeroFtSensor(self):
        self._log("zeroFtSensor")
        return True

    def teachMode(self):
        self._log("teachMode")
        return True

    def endTeachMode(self):
        self._log("endTeachMode")
        return True

    def stopScript(self):
        self._log("stopScript")

    def disconnect(self):
        self._log("disconnect")


def fake_backend(**cfg_kw):
    r = FakeReceive(Q0)
    c = FakeControl(r)
    kw = {"host": "fake", "speed_scaling": None, "gripper": GripperConfig(driver="none")}
    extra = {
        k: cfg_kw.pop(k) for k in ("planning_world", "viewer", "confirm", "validator", "gripper_driver") if k in cfg_kw
    }
    kw.update(cfg_kw)
    b = UR10Backend(
        UR10Config(**kw), interfaces=RtdeInterfaces(c, r), gripper=extra.pop("gripper_driver", None), **extra
    )
    return b, c, r


def test_a_trajectory_is_streamed_with_servoj_at_the_controller_rate():
    b, c, _r = fake_backend()
    q1 = Q0 + np.array([0.3, -0.2, 0.2, 0.1, 0.0, 0.3])
    traj = smooth(Q0, q1, duration=0.4)
    b.execute_trajectory(traj)
    names = c.names()
    assert names[0] == "setWatchdog" and c.calls[0][1] == 10.0
    assert names[-2:] == ["servoStop", "setWatchdog"] and c.calls[-1][1] == 0.0
    servo = [x for x in c.calls if x[0] == "servoJ"]
    assert len(servo) == pytest.approx(0.4 * 125, abs=2)
    assert all(x[2] == pytest.approx(0.008) and x[3] == 0.1 and x[4] == 300.0 for x in servo)
    # targets follow the trajectory (linear interpolation) and end on its last sample
    k = 25
    expected = [np.interp(k * 0.008, traj.t, traj.q[:, j]) for j in range(6)]
    assert np.allclose(servo[k][1], expected)
    assert np.allclose(servo[-1][1], q1)
    assert np.allclose(b.joint_positions(), q1)
    assert b.commands_sent == len(servo)


def test_the_trajectory_clock_follows_the_controllers_speed_scaling():
    b, c, r = fake_backend()
    r.scaling = 0.5
    b.execute_trajectory(smooth(Q0, Q0 + 0.2, duration=0.4))
    assert c.names().count("servoJ") == pytest.approx(0.8 * 125, abs=2)


def test_a_jump_from_the_actual_state_is_refused_before_anything_is_sent():
    b, c, r = fake_backend()
    r.q = Q0 + np.array([0.0, 0.05, 0.0, 0.0, 0.0, 0.0])
    with pytest.raises(TrajectoryRejected, match=r"0.0500 rad away from the arm's actual position at joint 1"):
        b.execute_trajectory(smooth(Q0, Q0 + 0.2))
    assert c.calls == [] and b.commands_sent == 0


def test_a_limit_violation_is_refused_before_anything_is_sent():
    b, c, _r = fake_backend()
    with pytest.raises(TrajectoryRejected, match=r"velocity .* exceeds its limit"):
        b.execute_trajectory(smooth(Q0, Q0 + 1.5, duration=0.3))
    assert c.calls == []


def test_a_command_that_ur_rtde_rejects_stops_at_once():
    b, c, _r = fake_backend()
    c.reject_after = 10
    with pytest.raises(RobotStopped, match=r"ur_rtde rejected servoJ during a 0.40 s trajectory at t=0.08 s"):
        b.execute_trajectory(smooth(Q0, Q0 + 0.2))
    names = c.names()
    assert names.count("servoJ") == 11
    assert names[-1] == "servoStop"  # we commanded the motion, so we stop it
    assert "servoJ" not in names[names.index("servoStop") :]


@pytest.mark.parametrize(
    "fault, error, words",
    [
        (lambda r, c: setattr(r, "pstop", True), RobotStopped, "protective stop"),
        (lambda r, c: setattr(r, "estop", True), RobotStopped, "emergency stop"),
        (lambda r, c: setattr(c, "running", False), RobotStopped, "control script stopped running"),
        (lambda r, c: setattr(r, "connected", False), ConnectionFailed, "lost the connection"),
        (lambda r, c: setattr(r, "safety_mode", 5), RobotStopped, "safeguard stop"),
        (lambda r, c: setattr(r, "robot_mode", 5), RobotStopped, r"not running \(idle"),
    ],
)
def test_a_fault_mid_trajectory_stops_the_stream_and_names_it(fault, error, words):
    b, c, r = fake_backend()
    c.on_servo = lambda n: n == 20 and fault(r, c)
    with pytest.raises(error, match=words):
        b.execute_trajectory(smooth(Q0, Q0 + 0.2))
    names = c.names()
    assert names.count("servoJ") == 20  # nothing after the fault...
    assert names[-1] == "servoJ"  # ...not even a stop: the controller stopped the arm itself
    with pytest.raises(error, match=words):  # and the next motion is refused too
        b.execute_trajectory(smooth(b.joint_positions(), Q0))
    assert c.names().count("servoJ") == 20


def test_silent_rtde_data_counts_as_a_lost_connection():
    b, c, r = fake_backend(stale_data_s=0.05)

    def freeze(n):
        if n == 5:
            r.getTimestamp = lambda: 1.0
            c.waitPeriod = lambda t0: time.sleep(0.008)

    c.on_servo = freeze
    with pytest.raises(ConnectionFailed, match=r"no RTDE data for 0\.0\d s"):
        b.execute_trajectory(smooth(Q0, Q0 + 0.2))


def test_the_arm_must_track_the_stream():
    b, c, r = fake_backend()
    orig = c.servoJ

    def stuck(q, *a):
        held = r.q.copy()
        ok = orig(q, *a)
        r.q = held  # the arm does not move
        return ok

    c.servoJ = stuck
    with pytest.raises(RobotStopped, match=r"tracking error .* exceeds"):
        b.execute_trajectory(smooth(Q0, Q0 + 0.4, duration=0.6))
    assert c.names()[-1] == "servoStop"


def test_the_measured_state_is_copied_into_the_planning_world_and_collisions_refused():
    class World:
        def __init__(self):
            self.state = SimpleNamespace(with_q=lambda q: ("state", q))
            self.synced = []
            self.attachment = "held-block"

        def sync(self, state):
            self.synced.append(state[1])

        def in_collision(self, q, *, margin, held=None, ignore_fixture=False):
            self.args = (margin, held, ignore_fixture)
            return q[0] > 0.1

        def describe_collisions(self, q, *, margin, held=None, ignore_fixture=False):
            return "wrist_3_link vs place table (0.5 mm)"

    w = World()
    b, c, r = fake_backend(planning_world=w)
    r.q = Q0 + 0.004
    with pytest.raises(TrajectoryRejected, match=r"in collision .* wrist_3_link vs place table \(0.5 mm\)"):
        b.execute_trajectory(smooth(Q0, Q0 + 0.2), margin=0.002)
    assert np.allclose(w.synced[0], Q0 + 0.004)
    assert w.args == (0.002, "held-block", False)
    assert c.calls == []
    b.execute_trajectory(smooth(r.q, r.q + 0.05), check_collisions=True)  # collision-free: runs
    assert c.names().count("servoJ") > 0


def test_preview_asks_and_a_no_sends_nothing():
    shown, asked = [], []
    b, c, _r = fake_backend(preview=True, viewer=shown.append, confirm=lambda prompt: asked.append(prompt) or False)
    traj = smooth(Q0, Q0 + 0.1)
    with pytest.raises(TrajectoryRejected, match="not confirmed by the operator"):
        b.execute_trajectory(traj)
    assert shown == [traj] and len(asked) == 1 and "on the UR10 at fake? [y/N]" in asked[0]
    assert c.calls == []


def test_preview_with_yes_does_not_ask():
    shown = []
    b, c, _r = fake_backend(preview=True, yes=True, viewer=shown.append, confirm=lambda prompt: pytest.fail("asked"))
    b.execute_trajectory(smooth(Q0, Q0 + 0.1))
    assert len(shown) == 1 and c.names().count("servoJ") > 0


def test_preview_then_yes_executes():
    b, _c, _r = fake_backend(preview=True, viewer=lambda traj: None, confirm=lambda prompt: True)
    b.execute_trajectory(smooth(Q0, Q0 + 0.1))
    assert np.allclose(b.joint_positions(), Q0 + 0.1)


def test_velocity_commands_use_speedj_and_stop():
    b, c, _r = fake_backend()
    b.command_joint_velocity(np.array([0.1, 0, 0, 0, 0, 0]), duration=0.05)
    names = c.names()
    assert names[0] == "speedJ" and names[-1] == "speedStop"
    with pytest.raises(TrajectoryRejected, match=r"joint 2 \(elbow_joint\) 4.0000 rad/s exceeds"):
        b.command_joint_velocity(np.array([0, 0, 4.0, 0, 0, 0]), duration=0.05)


def test_no_gripper_driver_is_a_named_error():
    b, _c, _r = fake_backend()
    with pytest.raises(NotSupported, match="no gripper driver"):
        b.set_gripper(0.02)
    with pytest.raises(NotSupported):
        b.gripper_width()


def test_tcp_poses():
    b, _c, _r = fake_backend(gripper=GripperConfig(driver="schunk_egh"))
    T = b.tcp_pose()
    from robots.kinematics import fk

    assert np.allclose(T, fk(Q0) @ np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.150], [0, 0, 0, 1]]))
    assert np.allclose(b.controller_tcp_pose()[:3, 3], [0.1, 0.2, 0.3])
    R = pose_vector_to_matrix([0, 0, 0, 0, 0, np.pi / 2])[:3, :3]
    assert np.allclose(R @ [1, 0, 0], [0, 1, 0])


def test_teach_mode_is_ended_on_the_way_out():
    b, c, _r = fake_backend()
    with pytest.raises(KeyError), b.teach_mode():
        raise KeyError("x")
    assert c.names() == ["teachMode", "endTeachMode"]


def test_close_is_idempotent_and_final():
    b, c, _r = fake_backend()
    b.close()
    b.close()
    assert c.names().count("disconnect") == 1
    with pytest.raises(BackendError, match="closed"):
        b.execute_trajectory(smooth(Q0, Q0 + 0.1))


def test_trajectory_attributes_select_the_collision_check():
    class World:
        state = SimpleNamespace(with_q=lambda q: q)
        attachment = None

        def sync(self, state):
            pass

        def in_collision(self, q, *, margin, held=None, ignore_fixture=False):
            self.args = (margin, held, ignore_fixture)
            return False

    w = World()
    b, _c, _r = fake_backend(planning_world=w)
    traj = smooth(Q0, Q0 + 0.05)
    traj.margin, traj.held, traj.ignore_fixture = 0.002, "att", True
    b.execute_trajectory(traj)
    assert w.args == (0.002, "att", True)
    traj = smooth(b.joint_positions(), Q0)
    traj.check_collisions = False
    w.args = None
    b.execute_trajectory(traj)
    assert w.args is None


def test_validation_against_the_real_planning_world():
    from tamp.build import resolve_spec
    from tamp.spec import load_spec
    from tamp.world import HOME_Q, PlanningWorld

    with PlanningWorld(load_spec(resolve_spec("sl_tower")), gripper="schunk_egh") as world:
        b, c, r = fake_backend(planning_world=world)
        home = np.array(HOME_Q)
        r.q = home + 0.003
        down = smooth(home, home + [0.0, 0.8, 0.0, 0.0, 0.0, 0.0], duration=1.0)
        with pytest.raises(
            TrajectoryRejected, match=r"in collision in the planning world \(margin 0.0 mm\).* vs floor"
        ):
            b.execute_trajectory(down)
        assert np.allclose(world.state.q, home + 0.003)  # the measured state was copied in first
        assert c.calls == []
        b.execute_trajectory(smooth(r.q, home + [0.3, 0.0, 0.0, 0.0, 0.0, 0.0], duration=1.0))
        assert np.allclose(r.q, home + [0.3, 0, 0, 0, 0, 0])


def test_still_joint_positions_average_fresh_samples_and_refuse_motion():
    b, _c, r = fake_backend()
    assert np.allclose(b.still_joint_positions(samples=5), Q0)
    readings = iter(np.linspace(0.0, 0.01, 20))
    r.getActualQ = lambda: list(Q0 + next(readings))
    with pytest.raises(RobotStopped, match=r"the arm moved while measuring \(joint \d by 0.00\d\d rad\)"):
        b.still_joint_positions(samples=5)


def test_an_exception_inside_ur_rtde_counts_as_a_lost_connection():
    b, c, r = fake_backend()

    def boom(n):
        if n == 3:

            def dead():
                raise RuntimeError("read: End of file")

            r.getActualQ = dead

    c.on_servo = boom
    with pytest.raises(ConnectionFailed, match=r"lost the connection .* \(read: End of file\)"):
        b.execute_trajectory(smooth(Q0, Q0 + 0.1))
    assert c.names().count("servoJ") == 3


@pytest.mark.parametrize(
    ("stuck", "before"),
    [("setWatchdog", []), ("servoStop", ["setWatchdog", "servoJ"])],
    ids=["setWatchdog-before-the-stream", "servoStop-at-its-end"],
)
def test_a_command_whose_answer_never_comes_fails_in_bounded_time_and_its_interface_is_left_alone(
    monkeypatch, stuck, before
):
    """ur_rtde waits without a timeout for the control script's answer to a command: bounded, and
    the interface stuck in that call is never used, disconnected or destroyed afterwards."""
    monkeypatch.setattr(connection, "COMMAND_TIMEOUT", 0.3)
    b, c, r = fake_backend()
    release, entered = threading.Event(), threading.Event()
    original = getattr(c, stuck)

    def blocks(*args):  # what ur_rtde does when the connection goes silent: wait for good
        c._log(stuck, *args)
        entered.set()
        release.wait(30.0)
        return original(*args)

    setattr(c, stuck, blocks)
    try:
        start = time.monotonic()
        with pytest.raises(ConnectionFailed) as exc:
            b.execute_trajectory(smooth(Q0, Q0 + 0.1, duration=0.1, n=11))
        took = time.monotonic() - start
        msg = str(exc.value)
        assert entered.is_set() and 0.3 <= took < 2.0, f"{took:.2f} s"
        assert f"UR controller at fake:30004: no answer within 0.3 s to ur_rtde's {stuck}" in msg and "\n" not in msg
        assert connection.abandoned(c)
        assert sorted(set(c.names()) - {stuck}) == sorted(set(before))  # nothing after it (no setWatchdog(0))
        # the stuck interface is never used again: the fault is named without asking it, nothing is sent
        n = len(c.calls)
        assert "lost the connection" in str(b.fault())
        b.stop()
        with pytest.raises(ConnectionFailed, match="the control interface stopped answering"):
            b.zero_wrench()
        b.close()
        assert len(c.calls) == n  # close() neither stopped its script nor disconnected it
        assert not r.connected  # the receive interface was disconnected
    finally:
        release.set()


def test_call_bounded_returns_raises_and_defers_a_signal_until_the_call_has_returned():
    assert connection.call_bounded(lambda a, b: a + b, 2, 3, seconds=1.0, what="w", who="x", hint="h") == 5
    with pytest.raises(KeyError, match="inner"):
        connection.call_bounded(lambda: {}["inner"], seconds=1.0, what="w", who="x", hint="h")

    class Interrupt(Exception):
        pass

    def on_alarm(signum, frame):
        raise Interrupt

    returned = threading.Event()

    def slow():
        time.sleep(0.3)
        returned.set()
        return "done"

    previous = signal.signal(signal.SIGALRM, on_alarm)
    try:
        signal.setitimer(signal.ITIMER_REAL, 0.05)
        with pytest.raises(Interrupt):  # a Ctrl-C or SIGTERM while it waits...
            connection.call_bounded(slow, seconds=2.0, what="w", who="x", hint="h")
        assert returned.is_set()  # ...is raised once the call has returned, not with it in flight
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, previous)
    assert not connection.abandoned(slow)


def test_preview_without_a_display_is_a_named_error(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    b, c, _r = fake_backend(preview=True, yes=True)
    with pytest.raises(NotSupported, match="--preview needs a display"):
        b.execute_trajectory(smooth(Q0, Q0 + 0.1))
    assert c.calls == []


def test_open_ur10_backend_from_cli_flags_fails_fast_without_a_robot(tmp_path):
    from tamp.backends.ur10 import open_ur10_backend

    parser = add_ur10_arguments(argparse.ArgumentParser())
    args = parser.parse_args(
        ["--host", "127.0.0.204", "--robot-config", str(write(tmp_path, "gripper: {driver: none}\n"))]
    )
    with pytest.raises(ConnectionFailed, match=r"127.0.0.204:30004 .* the IP given with --host$"):
        open_ur10_backend(args, env={})


def test_the_sim_preview_plays_a_trajectory_in_pybullet():
    import pybullet as p

    from tamp.backends.ur10 import SimPreview

    client = p.connect(p.DIRECT)
    try:
        view = SimPreview("schunk_egh", client=client, speed=50.0)
        traj = smooth(Q0, Q0 + 0.2, duration=0.5)
        view(traj)
        joints = view._robot.get_arm()
        assert np.allclose(joints, traj.q[-1])
    finally:
        p.disconnect(client)
