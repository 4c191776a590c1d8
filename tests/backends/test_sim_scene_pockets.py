"""The sim scene's pickup pockets: no rim stands inside a waiting block, whatever the blocks' yaw.

A random structure's bricks turned 142 deg wait in pockets 0.12 m apart; their pockets (the turned
brick's extent and clearance) are wider than that pitch leaves room for a rim on each, so the full
rims stood 2.6 mm inside the neighbouring bricks, and the solved contact flung a brick off the
fingers when it was lifted (benchmarks/random_structures.py, seeds 22 and 29).
"""

from __future__ import annotations

import numpy as np
import pybullet as p

from tamp.sim_scene import _clip_rim, build_sim_scene
from tamp.spec import parse_spec


def _turned_column(yaw: float) -> dict:
    return {"name": "turned", "blocks": [
        {"id": f"c{k}", "type": "rect", "position": [0.0, -0.2, 0.025 + 0.05 * k], "rotation": [0, 0, yaw]}
        for k in range(3)]}  # fmt: skip


def _deepest_overlap_mm(client: int, blocks: dict[str, int]) -> float:
    worst = 0.0
    for body in blocks.values():
        for other in range(p.getNumBodies(physicsClientId=client)):
            if other != body:
                for cp in p.getClosestPoints(body, other, 0.0, physicsClientId=client):
                    worst = min(worst, cp[8])
    return -worst * 1000.0


def test_no_waiting_block_overlaps_a_rim_or_another_block_at_any_yaw():
    for yaw in (0.0, 30.0, 141.8, 90.0):
        s = parse_spec(_turned_column(yaw), source="<turned>")
        c = p.connect(p.DIRECT)
        try:
            blocks = build_sim_scene(c, s)
            assert _deepest_overlap_mm(c, blocks) < 0.05, yaw
            # and the pockets still have rims: at least two sides of every pocket
            assert p.getNumBodies(physicsClientId=c) >= 2 + len(blocks) * 3
        finally:
            p.disconnect(c)


def test_a_rim_is_cut_back_from_its_neighbour_and_keeps_its_own_side():
    own_lo, own_hi = np.array([0.0, 0.0]), np.array([0.1, 0.05])
    rim = (np.array([0.1, 0.0]), np.array([0.112, 0.05]))  # the + x side
    neighbour = [(np.array([0.105, -0.1, 0.0]), np.array([0.2, 0.2, 0.0]))]
    lo, hi = _clip_rim(*rim, own_lo, own_hi, neighbour)
    assert lo[0] == 0.1 and hi[0] == 0.105 and lo[1] == 0.0 and hi[1] == 0.05  # thinned, still along its pocket
    assert _clip_rim(*rim, own_lo, own_hi, [(np.array([0.1005, -0.1]), np.array([0.2, 0.2]))]) is None  # < 1 mm
    far = [(np.array([0.3, 0.3]), np.array([0.4, 0.4]))]
    lo, hi = _clip_rim(*rim, own_lo, own_hi, far)
    assert np.allclose(lo, rim[0]) and np.allclose(hi, rim[1])
