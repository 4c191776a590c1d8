"""Every stop keeps the record, against the controller emulator (issue 19 item 1): fault x phase.

``python -m tamp.build rect_stack_2 --backend ur10`` (its ``main``, in this process, with the real
``ur_rtde`` client) against one emulator process.  Each case injects one fault while the build runs
a phase of a block: the emulator's protective stop, emergency stop, dropped connections or stopped
control script, or a SIGINT (Ctrl-C) or SIGTERM sent to this process; in grasp, transport or place
of the first block (armed at the first trajectory of that skill: the emulator's faults fire when the
trajectory has run 50 ms (a dropped connection 0.4 s, see below), the signals 50 ms after it is
handed over), or between the blocks (when the
second block's grasp is announced, the arm at rest).  Each case checks: the arm stopped, the exit
status of docs/real_cell.md's reliability table, one ``error:`` line naming the block, the skill
and the fault, the partial report (completed blocks, where it stopped, the fault, the joints) and a
progress bar that does not claim completion.  Between cases the emulator is recovered (connections
allowed, e-stop released and powered on, protective stop unlocked).

The suite runs each fault once, the phases rotated across them; ``TAMP_FULL_MATRIX=1`` runs all 24
cases.  A connection dropped while ur_rtde's ``setWatchdog`` (the call before each stream) waits for
its reply blocked the build (321 s for one case; over a minute in ``setWatchdog`` in another run) in
a first version of this test, which dropped it 50 ms into the trajectory call (so this test drops
it 0.4 s in); that wait is bounded now (``connection.call_bounded``) and tested in
tests/backends/test_ur10_stalls.py.  Real-time streaming on a
heavily loaded machine can trip the backend's tracking check first; the waits are generous but
bounded.
"""

from __future__ import annotations

import dataclasses
import gc
import json
import os
import signal
import socket
import threading
from collections.abc import Callable
from typing import Any

import pytest

pytest.importorskip("rtde_control")
from robots.ursim.emulator import DEFAULT_Q0
from robots.ursim.remote import EmulatorProcess
from tamp import build as build_cli
from tamp.backends.ur10 import UR10Backend

HOST = "127.0.0.234"  # this module's own loopback address
FULL = os.environ.get("TAMP_FULL_MATRIX") == "1"
# Not in the default suite: streamed in real time against the emulator, the subset took 3-8 min on
# the loaded 2-core development machine and 2 of its 6 cases were flaky there (docs/real_cell.md).
# TAMP_FAULT_MATRIX=1 runs the subset, TAMP_FULL_MATRIX=1 all 24 cases.
# Its cases share HOST: under pytest-xdist they run on one worker, one after another.
pytestmark = [
    pytest.mark.skipif(
        not FULL and os.environ.get("TAMP_FAULT_MATRIX") != "1",
        reason="the emulator fault matrix runs with TAMP_FAULT_MATRIX=1 (subset) or TAMP_FULL_MATRIX=1 (all cases)",
    ),
    pytest.mark.xdist_group("test_ur10_fault_matrix"),
]
PHASES = ("grasp", "transport", "place", "between")


def _signal(sig: int) -> Callable[[EmulatorProcess, Any], None]:
    def send(_emu: EmulatorProcess, where: Any) -> None:
        if where is None:  # at rest, between blocks
            os.kill(os.getpid(), sig)
        else:
            threading.Timer(0.05, os.kill, (os.getpid(), sig)).start()

    return send


def _emulator(name: str, delay: float = 0.05, **extra: Any) -> Callable[[EmulatorProcess, Any], None]:
    """The emulator's fault ``name``: at once (at rest), or ``delay`` s (controller time) into the motion."""

    def inject(emu: EmulatorProcess, where: Any) -> None:
        getattr(emu, name)(after=0.0 if where is None else delay, **extra)

    return inject


# fault -> (inject(emulator, where), exit status, words of the error line)
FAULTS: dict[str, tuple[Callable[[EmulatorProcess, Any], None], int, str]] = {
    "protective_stop": (_emulator("inject_protective_stop"), 2, "protective stop"),
    "emergency_stop": (_emulator("emergency_stop"), 2, "emergency stop"),
    "lost_connection": (_emulator("drop_connections", 0.4, refuse_for=1.0), 2, "lost the connection"),
    "script_stop": (_emulator("stop_script"), 2, "control script stopped"),
    "sigint": (_signal(signal.SIGINT), 130, "interrupted by the operator (Ctrl-C)"),
    "sigterm": (_signal(signal.SIGTERM), 143, "terminated (SIGTERM)"),
}


IN_SUITE = {
    ("protective_stop", "grasp"),
    ("emergency_stop", "transport"),
    ("lost_connection", "grasp"),
    ("script_stop", "transport"),
    ("sigint", "place"),
    ("sigterm", "between"),
}
CASES = [(f, p) for f in FAULTS for p in PHASES if FULL or (f, p) in IN_SUITE]


@pytest.fixture(scope="module")
def emu():
    with EmulatorProcess(HOST, protective_stop_unlock_delay=0.0) as e:
        yield e
    gc.collect()


@pytest.fixture
def clean_env(monkeypatch, tmp_path):
    """No robot config from the user's home or environment."""
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "config"))
    for var in ("TAMP_UR_CONFIG", "TAMP_UR_HOST", "TAMP_UR_SPEED_SCALING", "TAMP_GRIPPER"):
        monkeypatch.delenv(var, raising=False)


def _dashboard(host: str, command: str) -> str:
    with socket.create_connection((host, 29999), timeout=5.0) as s:
        f = s.makefile("rw", newline="\n")
        f.readline()  # banner
        f.write(command + "\n")
        f.flush()
        return f.readline().strip()


def _recover(emu: EmulatorProcess) -> None:
    """Back to a controller a build can connect to: safety normal, running, no clients, listening, and the
    arm where the emulator started (a case stopped mid-grasp leaves it at the block, where the next build's
    first plan would start in collision with it)."""
    emu.allow_connections()
    emu.release_emergency_stop()
    emu.power_on()
    assert emu.wait_until(lambda e: e.client_count("rtde") == 0, timeout=10.0), "a client is still connected"
    _dashboard(emu.host, "unlock protective stop")
    assert emu.wait_until(lambda e: e.safety_mode.name == "NORMAL" and e.robot_mode.name == "RUNNING", timeout=10.0)
    if max(abs(a - b) for a, b in zip(emu.actual_q, DEFAULT_Q0, strict=True)) > 1e-3:
        # Freedrive, as an operator would: a program that holds teach mode while the arm is moved by hand.
        emu.load_script("teach_mode()\nsleep(1.0)\nend_teach_mode()\n")
        assert emu.wait_until(lambda e: e.teach_mode, timeout=5.0), "teach mode did not start"
        emu.move_by_hand(DEFAULT_Q0)
        assert emu.wait_until(lambda e: not e.teach_mode, timeout=5.0), "teach mode did not end"
    assert max(abs(a - b) for a, b in zip(emu.actual_q, DEFAULT_Q0, strict=True)) < 1e-3


@pytest.mark.parametrize(("fault", "phase"), CASES)
def test_a_fault_in_any_phase_stops_the_arm_and_keeps_the_record(
    emu, clean_env, monkeypatch, tmp_path, capsys, fault, phase
):
    inject, status, words = FAULTS[fault]
    _recover(emu)
    block, skill = ("top", "grasp") if phase == "between" else ("base", phase)
    now: dict[str, Any] = {"at": None, "armed": True, "t_fault": None}

    def on_step(bid: str, name: str) -> None:
        now["at"] = (bid, name)
        if phase == "between" and now["armed"] and (bid, name) == ("top", "grasp"):
            now["armed"] = False
            now["t_fault"] = emu.time
            inject(emu, None)

    original = UR10Backend.execute_trajectory

    def execute(self, traj, **kw):  # noqa: ANN001, ANN202
        if phase != "between" and now["armed"] and now["at"] == (block, skill):
            now["armed"] = False
            now["t_fault"] = emu.time
            inject(emu, traj)
        return original(self, traj, **kw)

    real_build = build_cli.build

    def hooked_build(structure, backend, *, options, **kw):  # noqa: ANN001, ANN202
        return real_build(structure, backend, options=dataclasses.replace(options, on_step=on_step), **kw)

    monkeypatch.setattr(UR10Backend, "execute_trajectory", execute)
    monkeypatch.setattr(build_cli, "build", hooked_build)
    report = tmp_path / "report.json"
    n_before = len(emu.commands)
    rc = build_cli.main([
        "rect_stack_2", "--backend", "ur10", "--host", HOST, "--gripper-driver", "fake", "--speed-scaling", "1",
        "--yes", "--report", str(report), "--out", str(tmp_path / "out"),
    ])  # fmt: skip
    gc.collect()
    out, err = capsys.readouterr()
    assert now["t_fault"] is not None, (
        f"the fault was never injected (steps up to {now['at']}): {err.strip()[-300:]} {out.strip()[-400:]}"
    )

    # the arm stopped: nothing moves, and nothing was sent once the stop had landed
    assert emu.wait_until(lambda e: not e.moving, timeout=5.0), "the arm is still moving"
    assert emu.wait_until(lambda e: e.client_count("rtde") == 0, timeout=10.0)
    cmds = emu.commands[n_before:]
    if status == 2:  # the emulator's fault: no servo command lands more than 0.5 s after it fired
        fired = [t for t, m in emu.events if m.startswith("fault injected") and t >= now["t_fault"]]
        assert fired, "the emulator's fault never fired"
        late = [c for c in cmds if c.name == "SERVOJ" and c.t > fired[0] + 0.5]
        assert late == [], f"{len(late)} servo commands more than 0.5 s after the fault"
    else:  # a signal: the build stopped the arm itself, and streamed nothing after that
        names = [c.name for c in cmds]
        stops = [i for i, n in enumerate(names) if n in ("SERVO_STOP", "STOPJ")]
        assert stops, "no stop command was sent"
        assert "SERVOJ" not in names[stops[-1] :]

    # the exit status and one line naming block, skill and fault
    assert rc == status, (out, err)
    lines = [ln for ln in err.replace("\r", "\n").splitlines() if ln.startswith("error:")]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert f"stopped at block {block!r} during {skill}" in lines[0] and words in lines[0], lines[0]

    # the partial report
    rep = json.loads(report.read_text())
    assert rep["success"] is False
    stopped = rep["stopped"]
    assert stopped["block"] == block and stopped["skill"] == skill and words in stopped["fault"]
    assert stopped["exit_status"] == status
    assert stopped["q"] is None or len(stopped["q"]) == 6
    if fault != "lost_connection":
        assert stopped["q"] is not None  # the joints are readable unless the connection is gone
    done = [b["id"] for b in rep["blocks"] if b["success"]]
    assert done == (["base"] if phase == "between" else [])

    # the progress bar (on stderr) never reached 2/2 and says where it stopped
    assert "2/2" not in err and "100%" not in err
    assert f"stopped at {block}: {skill}" in err
