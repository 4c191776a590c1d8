"""Bounded waits (issue 19 item 3): a controller or gripper that stops answering at any stage of the
connection fails within 10 s with one line, never hangs.

One emulator process serves every case; before each, its new connections are told to go silent at
one stage (``EmulatorProcess.stall``): the probe catches the stages it walks through itself (RTDE
protocol and controller version, output setup, start, the first data package, the dashboard's
banner), the SIGALRM bound of ``bounded_wait`` the ones only ur_rtde reaches (the input setup of
the control interface, the control script's upload).  The timeouts are shortened to keep the suite
fast; the defaults (3 s probe + 5 s setup) stay under 10 s.  The suite runs one stage of each kind
(the issue's own case, a stall after the version, is the CLI test); ``TAMP_FULL_MATRIX=1`` runs
every stage (about 30 s more: the script-port stage waits out ur_rtde's own 5 s script wait).
After the connection, a controller that goes silent while ur_rtde waits for the control script's
answer to a command (``setWatchdog`` before the first stream; ``EmulatorProcess.go_silent``) is
bounded by ``connection.call_bounded``: a ``tamp.build`` process, so that its exit is checked too.
"""

from __future__ import annotations

import gc
import json
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

pytest.importorskip("rtde_control")
from robots.ursim.remote import EmulatorProcess
from tamp.backends.ur10 import GripperConfig, UR10Backend, UR10Config, connection
from tamp.backends.ur10 import backend as ur10_backend
from tamp.backends.ur10 import gripper as ur10_gripper
from tamp.build import main
from tamp.errors import ConnectionFailed

HOST = "127.0.0.232"  # this module's own loopback address
# Its tests share that address: under pytest-xdist they run on one worker, one after another.
pytestmark = pytest.mark.xdist_group("test_ur10_stalls")
PROBE_S, SETUP_S = 0.8, 1.2

# (service, stage) -> words of the one-line error
STAGES = {
    ("rtde", "V"): "no answer within 0.8 s (during the RTDE handshake (protocol version))",
    ("rtde", "v"): "no answer within 0.8 s (during the RTDE handshake (controller version))",
    ("rtde", "O"): "no answer within 0.8 s (during the RTDE handshake (output setup))",
    ("rtde", "S"): "no answer within 0.8 s (during the RTDE handshake (start))",
    ("rtde", "data"): "no answer within 0.8 s (during the first RTDE data package)",
    ("dashboard", None): "not the dashboard server on port 29999: no banner within 0.8 s",
    ("rtde", "I"): "no answer within 1.2 s while opening ur_rtde's control interface",
    ("realtime", None): "no answer within 1.2 s while opening ur_rtde's control interface",
}


FULL = os.environ.get("TAMP_FULL_MATRIX") == "1"
IN_SUITE = {("rtde", "data"), ("rtde", "I"), ("dashboard", None)}


@pytest.fixture(scope="module")
def emu():
    with EmulatorProcess(HOST) as e:
        yield e
    gc.collect()


@pytest.fixture
def short_setup(monkeypatch):
    monkeypatch.setattr(connection, "SETUP_TIMEOUT", SETUP_S)


def _config(**kw) -> UR10Config:
    return UR10Config(host=HOST, speed_scaling=1.0, connect_timeout=PROBE_S, gripper=GripperConfig(driver="none"), **kw)


@pytest.mark.parametrize(("service", "at"), [k for k in STAGES if FULL or k in IN_SUITE])
def test_a_peer_that_stalls_at_any_stage_fails_in_bounded_time_with_one_line(emu, short_setup, service, at):
    emu.unstall()
    emu.stall(service, at)
    start = time.monotonic()
    with pytest.raises(ConnectionFailed) as exc:
        UR10Backend(_config())
    took = time.monotonic() - start
    gc.collect()
    msg = str(exc.value)
    assert STAGES[service, at] in msg and HOST in msg and "\n" not in msg
    # ur_rtde waits up to 5 s for its control script to run before it lets the alarm through
    assert took < PROBE_S + SETUP_S + (5.5 if service == "realtime" else 1.0), f"{took:.2f} s"


def test_tamp_build_on_a_controller_that_stalls_after_the_version_exits_2_with_one_line(
    emu, short_setup, tmp_path, monkeypatch, capsys
):
    """The issue's case: the RTDE version is answered, then nothing (``tamp.build`` hung for good)."""
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "config"))
    (tmp_path / "ur10.yaml").write_text(f"host: {HOST}\nconnect_timeout: {PROBE_S}\n")
    monkeypatch.setenv("TAMP_UR_CONFIG", str(tmp_path / "ur10.yaml"))
    emu.unstall()
    emu.stall("rtde", "v")
    start = time.monotonic()
    rc = main(["rect_stack_2", "--backend", "ur10", "--gripper-driver", "fake", "--yes",
               "--no-progress", "--out", str(tmp_path / "o")])  # fmt: skip
    took = time.monotonic() - start
    emu.unstall()
    gc.collect()
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert err[0].startswith(f"error: cannot reach UR controller at {HOST}:30004: no answer within 0.8 s")
    assert "controller version" in err[0]
    assert took < 10.0, f"{took:.2f} s (planning included)"


class _SilentServer:
    """Accepts TCP connections on loopback and never answers."""

    def __init__(self, host: str, port: int):
        self.sock = socket.create_server((host, port))
        self.held: list[socket.socket] = []
        threading.Thread(target=self._serve, daemon=True).start()

    def _serve(self) -> None:
        while True:
            try:
                self.held.append(self.sock.accept()[0])
            except OSError:
                return

    def close(self) -> None:
        for c in self.held:
            c.close()
        self.sock.close()


def test_a_gripper_that_stalls_while_connecting_fails_in_bounded_time(emu, monkeypatch):
    """A gripper transport blocked in a read without a timeout (a silent Modbus server) is bounded too."""
    silent = _SilentServer("127.0.0.233", 5020)

    class BlockingTransport:  # what a Modbus client without a timeout does against a silent server
        def __init__(self, host, port, **kw):
            self.s = socket.create_connection((host, port))
            self.s.recv(1)  # blocks: the server never answers

    monkeypatch.setattr(ur10_gripper, "PymodbusTransport", BlockingTransport)
    monkeypatch.setattr(ur10_backend, "GRIPPER_CONNECT_TIMEOUT", 0.5)
    emu.unstall()
    cfg = UR10Config(host=HOST, speed_scaling=1.0, gripper=GripperConfig(driver="schunk_egh", host="127.0.0.233",
                                                                          port=5020))  # fmt: skip
    try:
        start = time.monotonic()
        with pytest.raises(ConnectionFailed) as exc:
            UR10Backend(cfg)
        took = time.monotonic() - start
    finally:
        silent.close()
    gc.collect()
    msg = str(exc.value)
    assert "the schunk_egh gripper of the UR10 at 127.0.0.232: no answer within 0.5 s" in msg and "\n" not in msg
    assert took < 3.0, f"{took:.2f} s"
    assert emu.wait_until(lambda e: e.client_count("rtde") == 0, timeout=3.0)  # the arm's connection was closed


def test_a_controller_that_goes_silent_while_setwatchdog_waits_stops_the_build_in_bounded_time(emu, tmp_path):
    """ur_rtde's setWatchdog blocked a build for minutes when the connection went silent while it waited
    for the control script's answer; interrupting it (SIGALRM) made ur_rtde crash in its destructor.
    Now: one line naming setWatchdog within COMMAND_TIMEOUT (5 s), the partial report, exit status 2."""
    emu.unstall()
    emu.go_silent(on_command="SET_WATCHDOG")  # the script takes the command; its answer never arrives
    n_before = len(emu.commands)
    report = tmp_path / "report.json"
    env = {k: v for k, v in os.environ.items() if not k.startswith(("TAMP_UR_", "TAMP_GRIPPER"))}
    env.update(XDG_CONFIG_HOME=str(tmp_path / "config"), PYTHONPATH=str(Path(__file__).resolve().parents[2]))
    cmd = [sys.executable, "-m", "tamp.build", "rect_stack_2", "--backend", "ur10", "--host", HOST,
           "--gripper-driver", "fake", "--speed-scaling", "1", "--yes", "--no-progress",
           "--report", str(report), "--out", str(tmp_path / "out")]  # fmt: skip
    start = time.monotonic()
    try:
        run = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=40.0)
    except subprocess.TimeoutExpired as exc:
        pytest.fail(f"tamp.build hung: no exit within {exc.timeout:g} s (setWatchdog unbounded?)")
    finally:
        emu.unstall()
    took = time.monotonic() - start
    names = [c.name for c in emu.commands[n_before:]]  # (a STOP_SCRIPT of the previous test's client may come first)
    assert names[-1:] == ["SET_WATCHDOG"] and names.count("SET_WATCHDOG") == 1, names  # silent exactly there
    assert run.returncode == 2, f"exit status {run.returncode} (-11/139: a segfault): {run.stderr[-600:]}"
    assert "Traceback" not in run.stderr and "Segmentation" not in run.stderr, run.stderr
    lines = [ln for ln in run.stderr.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1, run.stderr
    assert (
        f"error: stopped at block 'base' during grasp: UR controller at {HOST}:30004: no answer within 5 s "
        "to ur_rtde's setWatchdog" in lines[0]
    ), lines[0]
    rep = json.loads(report.read_text())
    stopped = rep["stopped"]
    assert (stopped["block"], stopped["skill"], stopped["exit_status"]) == ("base", "grasp", 2)
    assert "setWatchdog" in stopped["fault"] and stopped["fault_type"] == "ConnectionFailed"
    assert rep["wall_s"] < 10.0, f"{rep['wall_s']} s from the build's start (connecting included) to the stop"
    assert took < 30.0, f"{took:.1f} s for the whole process (start-up and planning included)"
    assert emu.wait_until(lambda e: e.client_count("rtde") == 0, timeout=5.0)  # its connections closed with it
