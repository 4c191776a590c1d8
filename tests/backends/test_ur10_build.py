"""A whole build on the UR10 backend: the skills' trajectories say how they were checked.

The skills mark every trajectory with the margin it is certified at and the
block it carries (``skills.motion.Trajectory.margin``/``held``/
``ignore_fixture``); the UR10 backend validates each against its planning
world that way.  Without that the lift out of the pocket (the held block
sunk 1 cm into the pickup table) is refused.  Then ``rect_stack_2`` is built
end to end, first on fake ur_rtde interfaces (instant), then through
``python -m tamp.build --backend ur10`` against the controller emulator in
its own process, with the real ur_rtde client.  (The CLI against an address
where nothing listens: ``tests/tamp/test_cli.py``.)
"""

from __future__ import annotations

import gc
import json
import time

import numpy as np
import pytest

from skills.grasp import GraspSkill
from skills.motion import Trajectory
from skills.transport import TransportSkill
from tamp.backends.ur10 import FakeGripper, UR10Backend
from tamp.build import main, resolve_spec
from tamp.errors import TrajectoryRejected
from tamp.pipeline import BuildOptions, build
from tamp.spec import load_spec
from tamp.world import HOME_Q, BuildState, PlanningWorld
from tests.backends.test_ur10 import fake_backend

EMULATOR_HOST = "127.0.0.231"  # this module's own loopback address
# Its tests share that address: under pytest-xdist they run on one worker, one after another.
pytestmark = pytest.mark.xdist_group("test_ur10_build")


@pytest.fixture(scope="module")
def structure():
    return load_spec(resolve_spec("rect_stack_2"))


@pytest.fixture
def clean_env(monkeypatch, tmp_path):
    """No robot config from the user's home or environment."""
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "config"))
    for var in ("TAMP_UR_CONFIG", "TAMP_UR_HOST", "TAMP_UR_SPEED_SCALING", "TAMP_GRIPPER"):
        monkeypatch.delenv(var, raising=False)


def test_the_lift_out_of_the_pocket_is_validated_as_planned_and_refused_without_it(structure):
    with PlanningWorld(structure) as world:
        state = BuildState(q=HOME_Q)
        g = GraspSkill().plan(world, state, "base")
        assert g, g.reason
        assert [tr.held for tr in g.trajectories] == [None, None]
        assert [tr.margin for tr in g.trajectories] == [pytest.approx(0.003), pytest.approx(0.001)]
        held_state = GraspSkill.next_state(g)
        world.sync(held_state)
        tr = TransportSkill().plan(world, held_state, "base", grasp=g)
        assert tr, tr.reason
        lift, transport = tr.trajectories
        assert lift.ignore_fixture and lift.margin == pytest.approx(0.001) and lift.held.block_id == "base"
        assert not transport.ignore_fixture and transport.margin == pytest.approx(0.003) and transport.held is lift.held

        b, c, r = fake_backend(planning_world=world, gripper_driver=FakeGripper())
        r.q = lift.start.copy()
        bare = Trajectory(lift.t, lift.q, lift.qd, lift.qdd)  # what the backend got before: no metadata
        with pytest.raises(TrajectoryRejected, match=r"margin 0.0 mm.*held block 'base' vs (pickup table|floor)"):
            b.execute_trajectory(bare)
        assert c.calls == []
        b.execute_trajectory(lift)
        b.execute_trajectory(transport)
        assert np.allclose(r.q, transport.end)
        # Stripped of its ignore_fixture only, the lift is still refused: the check is real.
        b2, _, r2 = fake_backend(planning_world=world)
        r2.q = lift.start.copy()
        no_fixture_skip = Trajectory(lift.t, lift.q, lift.qd, lift.qdd).checked_with(margin=lift.margin, held=lift.held)
        with pytest.raises(TrajectoryRejected, match="held block 'base'"):
            b2.execute_trajectory(no_fixture_skip)


def test_a_whole_build_on_fake_interfaces_counts_without_measurements(structure, monkeypatch):
    sent: list[Trajectory] = []
    original = UR10Backend.execute_trajectory

    def record(self, traj, **kw):
        sent.append(traj)
        return original(self, traj, **kw)

    monkeypatch.setattr(UR10Backend, "execute_trajectory", record)
    # Guarded placing off (place_force_threshold None): the fake interfaces model no contact force;
    # the force-guarded place is tested against the emulator (test_ur10_guarded_place.py).
    b, _c, r = fake_backend(gripper_driver=FakeGripper(), place_force_threshold=None)
    r.q = np.array(HOME_Q)
    report = build(structure, b, options=BuildOptions(observe_blocks=False, progress=False))
    assert report.success, report.table()
    assert [x.id for x in report.blocks] == ["base", "top"]
    assert all(x.success and x.pos_err_mm is None and x.rot_err_deg is None for x in report.blocks)
    assert report.errors_measured is False and report.max_pos_err_mm is None
    assert "placing errors not measured" in report.table()
    # grasp (2) + transport (2) + open-loop place (4) per block, each saying how it was checked
    assert len(sent) == 16 and all(t.margin is not None for t in sent)
    margins = [t.margin for t in sent]
    assert min(margins) == pytest.approx(-0.0005) and max(margins) <= 0.003  # contact only at the placement
    assert [t.ignore_fixture for t in sent[:8]] == [False, False, True] + [False] * 5  # only the lift
    assert [t.held.block_id if t.held else None for t in sent[:8]] == [
        None,
        None,
        "base",
        "base",
        "base",
        "base",
        None,
        None,
    ]
    # the planning world follows: both blocks placed at their targets, nothing held
    w = b.planning_world
    assert w.state.held is None and set(w.state.placed) == {"base", "top"}
    for bid in ("base", "top"):
        assert np.allclose(w.state.placed[bid], structure.world_pose(bid))
    assert b.gripper.commands[-1][0] == pytest.approx(b.gripper.model.stroke)  # released: fully open


def test_python_m_tamp_build_on_the_emulator(tmp_path, clean_env, monkeypatch, capsys):
    pytest.importorskip("rtde_control")
    from robots.ursim.remote import EmulatorProcess

    sent: list[Trajectory] = []
    original = UR10Backend.execute_trajectory

    def record(self, traj, **kw):
        sent.append(traj)
        return original(self, traj, **kw)

    monkeypatch.setattr(UR10Backend, "execute_trajectory", record)
    # With the fake gripper (a rehearsal, no block held) the place goes down blind; the force-guarded
    # place is tested against the emulator in test_ur10_guarded_place.py.
    report_path = tmp_path / "ur10_report.json"
    with EmulatorProcess(EMULATOR_HOST) as emu:
        t0 = time.monotonic()
        rc = main([
            "rect_stack_2", "--backend", "ur10", "--host", EMULATOR_HOST, "--gripper-driver", "fake",
            "--speed-scaling", "1", "--yes", "--no-progress", "--report", str(report_path), "--out", str(tmp_path),
        ])  # fmt: skip
        wall = time.monotonic() - t0
        q_end = emu.actual_q
        servo = sum(1 for n in emu.command_names() if n == "SERVOJ")
    gc.collect()
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "success: 2/2 blocks" in out and "placing errors not measured" in out
    rep = json.loads(report_path.read_text())
    assert rep["success"] is True and rep["backend"] == "ur10" and rep["errors_measured"] is False
    assert [b["id"] for b in rep["blocks"]] == ["base", "top"]
    assert all(b["success"] and b["pos_err_mm"] is None for b in rep["blocks"])
    assert [s["name"] for s in rep["blocks"][0]["skills"]] == ["grasp", "transport", "place"]
    assert len(sent) == 16 and servo > 1000
    assert np.allclose(q_end, sent[-1].end, atol=0.01), (q_end, sent[-1].end)
    assert wall < 60.0


def test_stopping_after_a_lost_connection_sends_nothing():
    """ur_rtde's stop calls try to reconnect and block for good when the controller is gone:
    the build's stop after a ConnectionFailed must not make one (it hung before)."""
    b, c, r = fake_backend()
    r.connected = False
    b.stop()
    assert c.calls == []
    r.connected = True
    b.stop()
    assert c.names() == ["stopJ"]
