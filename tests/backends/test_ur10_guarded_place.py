"""The force-guarded place on the UR10 backend, against the emulator's contact model, with the real ur_rtde client.

The emulator (``robots.ursim.contact``) models the place table's top as a
stiff spring (30 N/mm) under the held block, whose bottom hangs a fixed
distance below the emulator's TCP (the flange here: no pendant TCP).  Its
table is put 3 mm higher or lower than the planning world believes; the
PlaceSkill must release the block within 1 mm of contact and the emulator
must never record a push above the configured limit.
"""

from __future__ import annotations

import gc
import time

import numpy as np
import pytest

pytest.importorskip("rtde_control")
from robots.kinematics import fk
from robots.ursim.remote import EmulatorProcess
from skills.grasp import GraspSkill
from skills.place import PlaceSkill
from skills.transport import TransportSkill
from tamp.backends.base import GuardedMotion, SensesWrench
from tamp.backends.ur10 import FakeGripper, GripperConfig, UR10Backend, UR10Config
from tamp.build import resolve_spec
from tamp.spec import load_spec
from tamp.world import HOME_Q, BuildState, PlanningWorld

HANG = 0.05
"""Distance (m) from the emulator's TCP (the flange) down to the held block's bottom, for the emulator's tool box."""


class RecordingGripper(FakeGripper):
    """A fake gripper that records the emulator's TCP z (m) whenever the fingers move."""

    def __init__(self, emu: EmulatorProcess) -> None:
        super().__init__()
        self.emu = emu
        self.tcp_z_at_move: list[float] = []

    def move(self, width: float, force: float | None = None, *, wait: bool = True) -> None:
        self.tcp_z_at_move.append(float(self.emu.tcp_pose[2]))
        super().move(width, force, wait=wait)


@pytest.fixture(scope="module")
def preplace():
    """(world, held state at pre-place, grasp) of rect_stack_2's base block, planned once."""
    structure = load_spec(resolve_spec("rect_stack_2"))
    with PlanningWorld(structure) as world:
        state = BuildState(q=HOME_Q)
        g = GraspSkill().plan(world, state, "base")
        assert g, g.reason
        held = GraspSkill.next_state(g)
        world.sync(held)
        tr = TransportSkill().plan(world, held, "base", grasp=g)
        assert tr, tr.reason
        at_preplace = held.with_q(tuple(float(x) for x in tr.trajectories[-1].end))
        yield world, at_preplace, g.data["grasp"]


@pytest.mark.parametrize(("offset", "host"), [(0.003, "127.0.0.241"), (-0.003, "127.0.0.242")])
def test_the_place_is_released_within_1_mm_of_contact_and_never_pushes_over_the_limit(preplace, offset, host):
    world, state, grasp = preplace
    world.sync(state)
    plan = PlaceSkill(policy="scripted").plan(world, state, "base", grasp=grasp)
    assert plan, plan.reason
    _q, _q_mid, q_dn, _held = plan.data["placement"].open_loop
    # the flange z where the block would stand exactly on its planned target
    z_flange_contact = float(fk(q_dn)[2, 3]) - 0.002
    planned_top = z_flange_contact - HANG
    x, y = fk(q_dn)[:2, 3]
    table = {"min": [x - 0.3, y - 0.3, planned_top - 0.05], "max": [x + 0.3, y + 0.3, planned_top], "name": "table"}
    with EmulatorProcess(host, q0=list(state.q)) as emu:
        emu.set_contact_surfaces([table], surface_offset=offset)
        emu.set_tool_box([-0.02, -0.02, -HANG], [0.02, 0.02, 0.0], held_mass=0.2)
        gripper = RecordingGripper(emu)
        cfg = UR10Config(host=host, speed_scaling=1.0, gripper=GripperConfig(driver="none"))
        with UR10Backend(cfg, planning_world=world, gripper=gripper) as b:
            assert isinstance(b, SensesWrench) and isinstance(b, GuardedMotion)
            res = PlaceSkill(policy="scripted").execute(plan, b)
            assert res, res.reason
            peak = emu.contact_state()["peak_force"]
    gc.collect()
    assert res.data["controller"] == "force-guarded"
    real_top = planned_top + offset
    z_release = gripper.tcp_z_at_move[0]  # the release (the fingers' first move)
    penetration = real_top - (z_release - HANG)
    assert 0.0 <= penetration <= 0.001, f"released {penetration * 1000:.2f} mm into the {offset * 1000:+.0f} mm table"
    assert peak <= cfg.place_force_limit, f"pushed with {peak:.1f} N"
    assert res.data["contact_push"] == pytest.approx(-offset, abs=0.001)
    assert cfg.place_force_threshold <= res.data["contact_force"] <= cfg.place_force_limit


def test_the_wrench_read_through_ur_rtde_rises_on_contact_and_zeroes():
    host = "127.0.0.243"
    with EmulatorProcess(host) as emu:
        emu.set_tool_box([-0.02, -0.02, 0.0], [0.02, 0.02, 0.0], held_mass=0.5)
        cfg = UR10Config(host=host, speed_scaling=1.0, gripper=GripperConfig(driver="none"))
        with UR10Backend(cfg, gripper=None) as b:
            w = b.wrist_wrench()
            assert w[2] == pytest.approx(-0.5 * 9.81, rel=0.01)  # the held weight pulls the flange down
            b.zero_wrench()
            assert np.allclose(b.wrist_wrench(), 0.0, atol=1e-6)
            z = float(emu.tcp_pose[2])
            p = emu.tcp_pose
            # a surface 1 mm above the TCP under half the tool box: 30 N up, off-centre (a torque)
            emu.set_contact_surfaces([{"min": [p[0] - 0.1, p[1], z - 0.1], "max": [p[0] + 0.1, p[1] + 0.1, z + 0.001]}])
            time.sleep(0.1)  # a few RTDE packages
            w = b.wrist_wrench()
            assert w[2] == pytest.approx(30.0, rel=0.01)
            assert np.linalg.norm(w[3:]) > 0.1
            b.zero_wrench()
            assert np.allclose(b.wrist_wrench()[:3], 0.0, atol=1e-6)
    gc.collect()
