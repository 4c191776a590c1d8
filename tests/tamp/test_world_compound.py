"""The planning world sees every obstacle, however many: PyBullet keeps only 16 child shapes of one
compound collision shape and drops the rest without a word, so a world of more than a few blocks
was blind to most of them (the arm carried an SL block through its neighbour in mixed_field)."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest

from robots.kinematics import ik_tcp
from tamp.blocks import MAX_PARTS, voxel_type
from tamp.build import resolve_spec
from tamp.spec import load_spec
from tamp.world import COMPOUND_SHAPES_MAX, BuildState, PlanningWorld, compound_body


def _box(x: float) -> tuple:
    return ("box", (x, 0.0, 0.0), (0.01, 0.01, 0.01), (0.0, 0.0, 0.0, 1.0))


@pytest.mark.parametrize("n", [1, COMPOUND_SHAPES_MAX, COMPOUND_SHAPES_MAX + 1, 100])
def test_compound_body_keeps_every_shape_and_moves_as_one(n: int) -> None:
    c = p.connect(p.DIRECT)
    try:
        body = compound_body(c, [_box(0.1 * i) for i in range(n)])
        probe = p.createMultiBody(0, p.createCollisionShape(p.GEOM_SPHERE, radius=0.005, physicsClientId=c),
                                  basePosition=[0.0, 0.0, 0.0], physicsClientId=c)  # fmt: skip
        for i in range(n):  # a probe at each box's centre touches it, and the gap between boxes touches nothing
            p.resetBasePositionAndOrientation(probe, [0.1 * i, 0.0, 0.0], [0, 0, 0, 1], physicsClientId=c)
            assert p.getClosestPoints(probe, body, 0.0, physicsClientId=c), f"box {i} of {n} is missing"
            p.resetBasePositionAndOrientation(probe, [0.1 * i + 0.05, 0.0, 0.0], [0, 0, 0, 1], physicsClientId=c)
            assert not p.getClosestPoints(probe, body, 0.0, physicsClientId=c)
        p.resetBasePositionAndOrientation(body, [0.0, 0.0, 1.0], [0, 0, 0, 1], physicsClientId=c)
        p.resetBasePositionAndOrientation(probe, [0.1 * (n - 1), 0.0, 1.0], [0, 0, 0, 1], physicsClientId=c)
        assert p.getClosestPoints(probe, body, 0.0, physicsClientId=c), "the last box did not move with the body"
    finally:
        p.disconnect(c)


def test_planning_world_sees_every_block_of_a_24_block_spec() -> None:
    """Closed fingers pushed 15 mm into the top of each block waiting in its pocket: every one of the
    24 (60 box shapes with the tables and floor) is a collision, and 30 mm above it none is."""
    s = load_spec(resolve_spec("mixed_field"))
    assert len(s.blocks) == 24
    with PlanningWorld(s) as world:
        world.sync(BuildState(q=world.state.q))
        world.set_opening(0.0)
        model, Tf = world.robot.robot, world.robot.gripper.T_flange_tcp
        q_seed = np.asarray(world.state.q, dtype=float)
        for b in s.blocks:
            T_block = s.pocket_pose(b.id)
            top = float(np.max((b.type.bbox_vertices() @ T_block[:3, :3].T)[:, 2])) + T_block[2, 3]
            T = np.diag([1.0, -1.0, -1.0, 1.0])  # TCP pointing down, 30 mm above the block: free on some branch
            T[:3, 3] = (T_block[0, 3], T_block[1, 3], top + 0.03)
            free = [q for q in ik_tcp(T, Tf, model, seed=q_seed).solutions if not world.in_collision(q, margin=0.0)]
            assert free, f"no free arm branch above {b.id!r}"
            T[2, 3] = top - 0.015  # the same branch, the closed fingers 15 mm into the block
            q_in = ik_tcp(T, Tf, model, seed=free[0]).nearest(free[0])
            assert q_in is not None, b.id
            assert world.in_collision(q_in, margin=0.0), f"the fingers inside {b.id!r} are not a collision"
            hits = world.collisions(q_in, margin=0.0)
            assert any(repr(b.id) in o for _, o, _ in hits), (b.id, hits)


def test_a_voxel_block_of_more_parts_than_pybullet_keeps_is_refused() -> None:
    # A 1-cell-thick staircase of 17 steps needs 17 boxes.
    cells = [(i, 0, k) for i in range(MAX_PARTS + 1) for k in range(i + 1)]
    with pytest.raises(ValueError, match=f"at most {MAX_PARTS}"):
        voxel_type("stairs", cells, 0.01)
