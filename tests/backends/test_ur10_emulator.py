"""The UR10 backend against the controller emulator, with the real ur_rtde client.

The emulator runs in its own process (``robots.ursim.remote.EmulatorProcess``):
ur_rtde's constructors hold the GIL, so an emulator thread in this process
could not answer them.  Every test takes its own loopback address and frees
its sockets (the backend disconnects, the emulator process exits).
"""

from __future__ import annotations

import gc
import itertools
import math
import time
from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip("rtde_control")
from robots.ursim.remote import EmulatorProcess
from tamp.backends.grippers import SchunkEGHDriver
from tamp.backends.ur10 import GripperConfig, UR10Backend, UR10Config
from tamp.errors import ConnectionFailed, RobotStopped, TrajectoryRejected
from tests.backends.test_ur10_grippers import FakeSchunkServer

_hosts = itertools.count(160)
# Its tests share that address: under pytest-xdist they run on one worker, one after another.
pytestmark = pytest.mark.xdist_group("test_ur10_emulator")


def smooth(q0, q1, duration=0.5, n=51):
    """A rest-to-rest cubic from q0 to q1 (rad) in ``duration`` s, sampled at n points."""
    t = np.linspace(0.0, duration, n)
    u = t / duration
    s, sd = 3 * u**2 - 2 * u**3, (6 * u - 6 * u**2) / duration
    q0, q1 = np.asarray(q0, float), np.asarray(q1, float)
    return SimpleNamespace(t=t, q=q0 + s[:, None] * (q1 - q0), qd=sd[:, None] * (q1 - q0))


@pytest.fixture
def emu():
    host = f"127.0.0.{next(_hosts)}"
    with EmulatorProcess(host) as e:
        yield e
    # ur_rtde objects still referenced from a kept traceback die here, not in the next test.
    gc.collect()


def connect(emu, **kw) -> UR10Backend:
    gripper = kw.pop("gripper", None)
    cfg = UR10Config(
        host=emu.host, speed_scaling=kw.pop("speed_scaling", 1.0), gripper=GripperConfig(driver="none"), **kw
    )
    return UR10Backend(cfg, gripper=gripper)


def servo_count(emu) -> int:
    return sum(1 for n in emu.command_names() if n == "SERVOJ")


def test_timed_trajectories_run_on_the_emulator_and_the_gripper_on_its_driver(emu):
    dev = FakeSchunkServer()
    with connect(emu, speed_scaling=0.9, gripper=SchunkEGHDriver(dev, poll=0.0)) as b:
        assert emu.speed_fraction == pytest.approx(0.9)  # set through RTDEIOInterface.setSpeedSlider
        q0 = b.joint_positions()
        # within the emulator's (the planner's) acceleration limit of 3 rad/s^2
        waypoints = [q0 + [0.2, -0.15, 0.2, 0.1, 0.0, 0.25], q0 + [-0.1, 0.1, -0.1, 0.0, 0.2, -0.2], q0]
        q = q0
        for target in waypoints:
            b.execute_trajectory(smooth(q, target, duration=0.8))
            q = b.joint_positions()
            assert np.max(np.abs(q - target)) <= b.config.settle_tolerance
            assert not emu.moving
        b.close_gripper(force=40.0)
        assert b.gripper_width() == pytest.approx(0.0) and dev.force_percent == 40
        b.set_gripper(0.05)
        assert b.gripper_width() == pytest.approx(0.05)
        names = emu.command_names()
        assert names.count("SERVO_STOP") == 3 and names.count("SERVOJ") >= 3 * 0.8 * 125 * 0.81
        assert "SET_WATCHDOG" in names
    assert emu.wait_until(lambda e: e.client_count("rtde") == 0, timeout=3.0)
    assert dev.closed


def test_a_bad_trajectory_is_refused_before_anything_is_sent(emu):
    with connect(emu) as b:
        q0 = b.joint_positions()
        jump = smooth(q0 + [0.0, 0.0, 0.1, 0.0, 0.0, 0.0], q0 + 0.2)
        with pytest.raises(
            TrajectoryRejected, match=r"0.1000 rad away from the arm's actual position at joint 2 \(elbow_joint\)"
        ):
            b.execute_trajectory(jump)
        too_fast = smooth(q0, q0 + [2.0, 0, 0, 0, 0, 0], duration=0.5)
        with pytest.raises(TrajectoryRejected, match=r"joint 0 \(shoulder_pan_joint\) velocity .* exceeds its limit"):
            b.execute_trajectory(too_fast)
        beyond = smooth(q0, q0 + [0, 0, 0, 0, 0, 7.0], duration=8.0)
        with pytest.raises(TrajectoryRejected, match=r"joint 5 \(wrist_3_joint\) at .* above its upper limit"):
            b.execute_trajectory(beyond)
        assert servo_count(emu) == 0 and not emu.moving
        assert np.allclose(emu.actual_q, q0)


FAULTS = {
    "protective stop": (lambda e, q: e.inject_protective_stop(at_q=q, tol=0.03), RobotStopped, "protective stop"),
    "emergency stop": (lambda e, q: e.emergency_stop(at_q=q, tol=0.03), RobotStopped, "emergency stop"),
    "dropped connection": (
        lambda e, q: e.drop_connections(at_q=q, tol=0.03, refuse_for=math.inf),
        ConnectionFailed,
        "lost the connection to the UR controller",
    ),
    "script stopped": (lambda e, q: e.stop_script(at_q=q, tol=0.03), RobotStopped, "control script stopped running"),
}


@pytest.mark.parametrize("fault", list(FAULTS))
def test_an_injected_fault_stops_execution_at_once_and_is_reported(emu, fault):
    inject, error, words = FAULTS[fault]
    with connect(emu) as b:
        q0 = b.joint_positions()
        q1 = q0 + np.array([0.4, -0.3, 0.3, 0.2, 0.0, 0.4])
        inject(emu, list(q0 + 0.5 * (q1 - q0)))  # when the arm passes the middle
        start = time.monotonic()
        with pytest.raises(error, match=words) as exc:
            b.execute_trajectory(smooth(q0, q1, duration=1.0))
        elapsed = time.monotonic() - start
        assert elapsed < 0.85, f"took {elapsed:.2f} s to stop a 1 s trajectory faulted half-way"
        assert f"at {emu.host}" in str(exc.value) and "\n" not in str(exc.value)
        sent = b.commands_sent
        fault_t = next(t for t, m in emu.events if m.startswith("fault injected"))
        late = [c for c in emu.commands if c.t > fault_t + 0.0085]  # allow the one command in flight
        assert late == [], f"commands after the fault: {[(c.t, c.name) for c in late]}"
        assert emu.wait_until(lambda e: not e.moving, timeout=1.0), "the arm is still moving"
        n_before = len(emu.commands)
        with pytest.raises(error, match=words):  # the build stays stopped: nothing more is sent
            b.execute_trajectory(smooth(b.joint_positions(), q0))
        assert b.commands_sent == sent and len(emu.commands) == n_before
    assert emu.wait_until(lambda e: e.client_count("rtde") == 0, timeout=3.0)
