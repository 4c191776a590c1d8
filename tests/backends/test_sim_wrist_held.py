"""The sim backend's wrist (PyBullet's joint force/torque sensor at the flange, issue 12): carried to
its target in a real build, the held block reads its weight within 10 % at rest, and the reading
rises when the block is pressed onto what it will stand on."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pybullet as p
import pytest

import skills.place
from robots.kinematics import fk, ik
from tamp.backends.sim import SimBackend
from tamp.pipeline import BuildOptions, build
from tamp.sim_scene import build_sim_scene
from tamp.spec import load_spec

GRAVITY = 9.81
SPECS = Path(__file__).resolve().parents[2] / "specs"


class _Probed(Exception):
    """Ends the build once the first block has been probed."""


def test_the_held_block_reads_its_weight_and_the_reading_rises_on_contact(monkeypatch) -> None:
    structure = load_spec(SPECS / "rect_stack_2.yaml")
    seen: dict[str, float] = {}

    def probe(self, result, backend):  # stands in for PlaceSkill.execute: the block is above its target
        pl = result.data["placement"]
        body = backend.block_body(pl.block_id)
        mass = p.getDynamicsInfo(body, -1, physicsClientId=backend.physics_client)[0]
        backend.settle(0.5)
        w = backend.wrist_wrench()
        seen["weight"], seen["fz_rest"], seen["fxy_rest"] = mass * GRAVITY, -w[2], float(np.hypot(w[0], w[1]))
        # Press: the flange lowered by the block's height above its target plus 3 mm.
        z_block = backend.block_poses()[pl.block_id][2, 3]
        q = backend.joint_positions()
        T = fk(q)
        T[2, 3] -= z_block - pl.T_target[2, 3] + 0.003
        q_low = ik(T, seed=q).solutions
        assert q_low, "the pressed pose is reachable"
        best = min(q_low, key=lambda s: float(np.abs(s - q).max()))
        backend.command_joint_velocity((best - q) / 1.0, duration=1.0)
        backend.settle(0.3)
        seen["fz_pressed"] = -backend.wrist_wrench()[2]
        raise _Probed

    monkeypatch.setattr(skills.place.PlaceSkill, "execute", probe)
    with SimBackend(scene_builder=lambda c: build_sim_scene(c, structure)) as backend:
        backend.settle(0.5)
        backend.zero_wrench()  # tared with the empty gripper, as before a place
        with pytest.raises(_Probed):
            build(structure, backend, options=BuildOptions(progress=False))
    assert seen["fz_rest"] == pytest.approx(seen["weight"], rel=0.10)
    assert seen["fxy_rest"] < 0.10 * seen["weight"]
    # Pressed onto the block below, the load on the flange turns upward: the z reading rises by newtons.
    assert seen["fz_pressed"] < seen["fz_rest"] - 2.0
