"""Static stability of a partial structure, checked by simulation.

The given blocks are put at their target poses on the place table in a fresh
PyBullet DIRECT client, released together, and left to settle.  The set is
stable when no block has moved more than ``max_move`` (m) nor turned more
than ``max_turn_deg`` (degrees) after ``settle_s`` seconds.  Each call makes
and disconnects its own client, so no result depends on an earlier call.
Frames: world (robot base) frame; the table is the scene's place table.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from tamp.blocks import get_block_pose
from tamp.geometry import matrix_from_quat_xyzw, quat_xyzw_from_matrix, rotation_angle
from tamp.structure import Structure

TIME_STEP = 1.0 / 240.0
"""Simulation step (s); PyBullet's default, which its contact model is tuned for."""

FRICTION = 0.5
"""Coefficient of friction, wood on wood and wood on the table."""

MAX_MOVE = 1e-3
"""A block that moves more than this (m) while settling makes the set unstable."""

MAX_TURN_DEG = 1.0
"""A block that turns more than this (degrees) while settling makes the set unstable."""


@dataclass(frozen=True)
class BlockMotion:
    """How far a block moved while settling: ``displacement`` (m) of its frame, ``rotation_deg``."""

    block_id: str
    displacement: float
    rotation_deg: float


@dataclass(frozen=True)
class StabilityResult:
    """Outcome of one settle test.

    ``block_ids``: the blocks tested, in the order given.  ``stable``: whether
    all stayed within the limits.  ``motions``: one per block.  ``settled_s``:
    simulated time (s); shorter than asked when a block was already clearly
    falling and the test stopped early.
    """

    block_ids: tuple[str, ...]
    stable: bool
    motions: tuple[BlockMotion, ...]
    settled_s: float
    max_move: float = MAX_MOVE
    max_turn_deg: float = MAX_TURN_DEG

    @property
    def worst(self) -> BlockMotion | None:
        """The block that moved most (relative to the limits), or ``None`` for an empty set."""
        if not self.motions:
            return None
        return max(self.motions, key=lambda m: max(m.displacement / self.max_move, m.rotation_deg / self.max_turn_deg))

    def moved(self) -> tuple[BlockMotion, ...]:
        """The blocks that broke a limit."""
        return tuple(m for m in self.motions if m.displacement > self.max_move or m.rotation_deg > self.max_turn_deg)

    def describe(self) -> str:
        """One line saying what moved, for messages and reports."""
        bad = self.moved()
        if not bad:
            w = self.worst
            extra = (
                f"; largest motion {w.block_id!r} {w.displacement * 1000:.2f} mm, {w.rotation_deg:.2f} deg" if w else ""
            )
            return f"stable after {self.settled_s:.2f} s{extra}"
        parts = [
            f"{m.block_id!r} moved {m.displacement * 1000:.1f} mm and turned {m.rotation_deg:.1f} deg" for m in bad
        ]
        return f"{', '.join(parts[:3])}{' and more' if len(parts) > 3 else ''} within {self.settled_s:.2f} s"


def check_stable(
    structure: Structure,
    block_ids: Iterable[str],
    *,
    settle_s: float = 1.0,
    max_move: float = MAX_MOVE,
    max_turn_deg: float = MAX_TURN_DEG,
) -> StabilityResult:
    """Place ``block_ids`` at their targets, let them settle, and say whether any moved.

    Raises ``KeyError`` for an id that is not in the structure.
    """
    import pybullet as pb

    ids = tuple(block_ids)
    for bid in ids:
        structure.block(bid)
    client = pb.connect(pb.DIRECT)
    try:
        bodies = _build_world(client, structure, ids)
        start = {bid: _pose(client, body) for bid, body in bodies.items()}
        steps = max(1, round(settle_s / TIME_STEP))
        done = 0
        check_every = 24
        while done < steps:
            n = min(check_every, steps - done)
            for _ in range(n):
                pb.stepSimulation(physicsClientId=client)
            done += n
            motions = _motions(client, bodies, start)
            # A block far past the limits will not come back: stop early.
            if any(m.displacement > 5 * max_move or m.rotation_deg > 5 * max_turn_deg for m in motions):
                break
        motions = _motions(client, bodies, start)
    finally:
        pb.disconnect(physicsClientId=client)
    stable = all(m.displacement <= max_move and m.rotation_deg <= max_turn_deg for m in motions)
    return StabilityResult(ids, stable, tuple(motions), done * TIME_STEP, max_move, max_turn_deg)


def _build_world(client: int, structure: Structure, ids: tuple[str, ...]) -> dict[str, int]:
    import pybullet as pb

    pb.setGravity(0.0, 0.0, -9.81, physicsClientId=client)
    pb.setTimeStep(TIME_STEP, physicsClientId=client)
    pb.setPhysicsEngineParameter(numSolverIterations=100, physicsClientId=client)
    scene = structure.scene
    table = scene.place_table
    half = [table.size[0] / 2.0, table.size[1] / 2.0, table.thickness / 2.0]
    T = scene.T_world_place
    centre = T[:3, :3] @ np.array([0.0, 0.0, -table.thickness / 2.0]) + T[:3, 3]
    col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=client)
    tbl = pb.createMultiBody(
        0.0,
        col,
        basePosition=list(centre),
        baseOrientation=list(quat_xyzw_from_matrix(T[:3, :3])),
        physicsClientId=client,
    )
    pb.changeDynamics(tbl, -1, lateralFriction=FRICTION, restitution=0.0, physicsClientId=client)
    bodies = {}
    for bid in ids:
        Tb = structure.world_pose(bid)
        body = structure.block(bid).type.create_body(client, Tb[:3, 3], quat_xyzw_from_matrix(Tb[:3, :3]))
        pb.changeDynamics(body, -1, lateralFriction=FRICTION, restitution=0.0, physicsClientId=client)
        bodies[bid] = body
    return bodies


def _pose(client: int, body: int) -> tuple[np.ndarray, np.ndarray]:
    pos, orn = get_block_pose(client, body)
    return np.array(pos), matrix_from_quat_xyzw(orn)


def _motions(client: int, bodies: dict[str, int], start: dict[str, tuple[np.ndarray, np.ndarray]]) -> list[BlockMotion]:
    out = []
    for bid, body in bodies.items():
        p, R = _pose(client, body)
        p0, R0 = start[bid]
        out.append(BlockMotion(bid, float(np.linalg.norm(p - p0)), math.degrees(rotation_angle(R0, R))))
    return out
