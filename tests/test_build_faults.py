"""Every stop keeps the record (issue 19 item 1): a fault or the operator in any phase of a build
stops the arm, keeps the partial report (completed blocks, the block and skill interrupted, the
fault, the arm's joints), and ends the CLI with one line and a documented exit status."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tamp import build as build_cli
from tamp.backends.ur10 import FakeGripper, UR10Backend
from tamp.build import resolve_spec
from tamp.errors import BuildStopped, ConnectionFailed, Interrupted, RobotStopped
from tamp.pipeline import BuildOptions, build
from tamp.report import BuildReport
from tamp.spec import load_spec
from tamp.world import HOME_Q
from tests.backends.test_ur10 import fake_backend

FAULTS = {
    "protective_stop": lambda: RobotStopped("UR10 at fake: protective stop during a trajectory"),
    "connection_lost": lambda: ConnectionFailed("UR10 at fake: lost the RTDE connection during a trajectory"),
    "ctrl_c": lambda: KeyboardInterrupt(),
    "sigterm": lambda: Interrupted("terminated (SIGTERM)", exit_status=143),
}
STATUS = {"protective_stop": 2, "connection_lost": 2, "ctrl_c": 130, "sigterm": 143}


@pytest.fixture(scope="module")
def structure():
    return load_spec(resolve_spec("rect_stack_2"))


def _faulty_build(structure, monkeypatch, fault: str, block: str, phase: str):  # noqa: ANN001, ANN202
    """Build on fake ur_rtde interfaces; the first trajectory of ``phase`` for ``block`` raises ``fault``."""
    now = {"at": None}
    original = UR10Backend.execute_trajectory

    def execute(self, traj, **kw):  # noqa: ANN001, ANN202
        if now["at"] == (block, phase):
            now["at"] = None
            raise FAULTS[fault]()
        return original(self, traj, **kw)

    stops: list[int] = []
    original_stop = UR10Backend.stop

    def stop(self):  # noqa: ANN001, ANN202
        stops.append(1)
        return original_stop(self)

    monkeypatch.setattr(UR10Backend, "execute_trajectory", execute)
    monkeypatch.setattr(UR10Backend, "stop", stop)
    b, _c, r = fake_backend(gripper_driver=FakeGripper(), place_force_threshold=None)
    r.q = np.array(HOME_Q)
    opts = BuildOptions(observe_blocks=False, progress=False, on_step=lambda bid, skill: now.update(at=(bid, skill)))
    with pytest.raises(BuildStopped) as exc:
        build(structure, b, options=opts)
    return exc.value, stops


# Each fault once and each phase at least once (the full product costs 12 builds' planning).
@pytest.mark.parametrize(
    ("fault", "block", "phase"),
    [
        ("protective_stop", "base", "grasp"),
        ("connection_lost", "base", "transport"),
        ("ctrl_c", "top", "place"),
        ("sigterm", "top", "grasp"),
        ("protective_stop", "top", "place"),
    ],
)
def test_a_fault_in_any_phase_stops_the_arm_and_keeps_the_record(structure, monkeypatch, fault, block, phase):
    err, stops = _faulty_build(structure, monkeypatch, fault, block, phase)
    rep: BuildReport = err.report  # type: ignore[assignment]
    assert stops, "the arm was not stopped"
    assert err.block == block and err.skill == phase and err.exit_status == STATUS[fault]
    assert rep.stopped is not None and rep.stopped["block"] == block and rep.stopped["skill"] == phase
    assert rep.stopped["q"] is not None and len(rep.stopped["q"]) == 6
    assert not rep.success and block in rep.message and phase in rep.message
    done = [b.id for b in rep.blocks if b.success]
    assert done == (["base"] if block == "top" else [])  # the completed blocks are in the report
    assert rep.blocks_failed == len(rep.order) - len(done)
    json.dumps(rep.to_dict())  # it can be written


def test_the_cli_writes_the_partial_report_and_says_where_it_stopped(structure, monkeypatch, tmp_path, capsys):
    def stopped_build(s, backend, **_):  # noqa: ANN001, ANN202
        rep = BuildReport(spec="s", backend="ur10", order=["base", "top"], errors_measured=False)
        rep.message = "stopped at block 'top' during transport: UR10 at fake: protective stop"
        rep.stopped = {"block": "top", "skill": "transport", "fault": "protective stop", "q": [0.0] * 6,
                       "fault_type": "RobotStopped", "exit_status": 2}  # fmt: skip
        rep.finish()
        raise BuildStopped(rep.message, report=rep, block="top", skill="transport", fault="protective stop")

    monkeypatch.setattr(build_cli, "build", stopped_build)
    report = tmp_path / "r.json"
    rc = build_cli.main([str(resolve_spec("rect_stack_2")), "--backend", "sim", "--no-progress", "--out",
                         str(tmp_path / "o"), "--report", str(report)])  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert err == ["error: stopped at block 'top' during transport: UR10 at fake: protective stop"]
    d = json.loads(report.read_text())
    assert d["stopped"]["block"] == "top" and d["success"] is False


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--report", "{tmp}"], "is a folder"),
        (["--report", "{tmp}/exists.json"], "exists"),
        (["--render", "{tmp}/exists.json"], "not a folder"),
        (["--settle-s", "inf"], "--settle-s"),
        (["--max-attempts", "0"], "--max-attempts"),
    ],
)
def test_outputs_and_numbers_are_checked_before_any_work(tmp_path, capsys, args, message):
    (tmp_path / "exists.json").write_text("{}")
    argv = [str(resolve_spec("rect_stack_2")), "--plan-only", "--out", str(tmp_path / "o")]
    argv += [a.format(tmp=tmp_path) for a in args]
    assert build_cli.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]
    assert not (tmp_path / "o").exists()  # nothing planned, nothing written
    assert (tmp_path / "exists.json").read_text() == "{}"  # nothing overwritten
