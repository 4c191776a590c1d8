"""The physical scene of a structure for the simulation backend.

Unlike the planning world (which may be conservative: a solid pickup table),
the physics scene must let blocks rest where they really are: the pickup
table's slab top lies ``pocket_depth`` below the table surface and each
pocket is a rim of four boxes around its block, rising to the surface, so a
waiting block sits in a hole in the table (paper, fig. 6) and touches it.
A pocket that holds blocks of several batches (:mod:`tamp.scene`) is sized
for all of them; the blocks of the batches not on the table wait in the
store, each on a shelf, until the backend refills the table.

Frames: world = robot base frame.  Units: metres.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import cast

import numpy as np
import pybullet as p

from robots.assembly import pose_to_matrix
from tamp.blocks import get_block_pose
from tamp.geometry import quat_xyzw_from_matrix
from tamp.structure import Structure

BLOCK_FRICTION = 0.6
"""Lateral friction of blocks and tables (the placing environment's value)."""
POCKET_CLEARANCE = 0.0015
"""Gap (m) between a block and its pocket's rim on each side."""
RIM_WIDTH = 0.012
"""Width (m) of a pocket's rim."""


def _static_box(
    client: int,
    centre: Sequence[float],
    half: Sequence[float],
    quat: Sequence[float] = (0, 0, 0, 1),
    rgba: Sequence[float] = (0.55, 0.55, 0.6, 1.0),
) -> int:
    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=list(half), physicsClientId=client)
    vis = p.createVisualShape(p.GEOM_BOX, halfExtents=list(half), rgbaColor=list(rgba), physicsClientId=client)
    body = p.createMultiBody(0.0, col, vis, list(centre), list(quat), physicsClientId=client)
    p.changeDynamics(body, -1, lateralFriction=BLOCK_FRICTION, physicsClientId=client)
    return cast("int", body)


def build_sim_scene(client: int, structure: Structure) -> dict[str, int]:
    """Tables, pockets and every block of ``structure`` waiting in its pocket.

    Returns block id -> PyBullet body.
    """
    scene = structure.scene
    Tp = scene.T_world_place
    pt = scene.place_table
    c = Tp @ np.array([pt.center[0], pt.center[1], pt.center[2] - pt.thickness / 2, 1.0])
    _static_box(client, c[:3], (pt.size[0] / 2, pt.size[1] / 2, pt.thickness / 2), quat_xyzw_from_matrix(Tp[:3, :3]),
                rgba=(0.8, 0.8, 0.82, 1))  # fmt: skip
    kt = scene.pickup_table
    depth = scene.pickup.pocket_depth
    slab_top = kt.center[2] - depth
    _static_box(client, (kt.center[0], kt.center[1], slab_top - kt.thickness / 2),
                (kt.size[0] / 2, kt.size[1] / 2, kt.thickness / 2), rgba=(0.6, 0.5, 0.45, 1))  # fmt: skip
    blocks: dict[str, int] = {}
    extents = _pocket_extents(structure)
    all_extents = dict(extents)
    for i, b in enumerate(structure.blocks):
        T = np.asarray(structure.pocket_pose(b.id), dtype=float)
        if scene.stored(b.id):  # a later batch's block: on a shelf in the store, far from the arm
            corners = b.type.bbox_vertices() @ T[:3, :3].T + T[:3, 3]
            lo, hi = corners.min(axis=0), corners.max(axis=0)
            _static_box(client, ((lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2] - 0.01),
                        ((hi[0] - lo[0]) / 2 + 0.02, (hi[1] - lo[1]) / 2 + 0.02, 0.01))  # fmt: skip
        key = scene.pocket_assignment()[b.id]
        for lo, hi in extents.pop(key, ()):  # its pocket's rim, once
            zc, hz = slab_top + depth / 2, depth / 2
            w = RIM_WIDTH
            others = [e for k, es in all_extents.items() if k != key for e in es]
            for rlo, rhi in (
                ((lo[0] - w, hi[1]), (hi[0] + w, hi[1] + w)),
                ((lo[0] - w, lo[1] - w), (hi[0] + w, lo[1])),
                ((hi[0], lo[1]), (hi[0] + w, hi[1])),
                ((lo[0] - w, lo[1]), (lo[0], hi[1])),
            ):
                clipped = _clip_rim(np.array(rlo), np.array(rhi), np.asarray(lo[:2]), np.asarray(hi[:2]), others)
                if clipped is not None:
                    a, z = clipped
                    _static_box(client, ((a[0] + z[0]) / 2, (a[1] + z[1]) / 2, zc),
                                ((z[0] - a[0]) / 2, (z[1] - a[1]) / 2, hz), rgba=(0.45, 0.38, 0.33, 1))  # fmt: skip
        colour = (0.85, 0.55 + 0.3 * (i % 2), 0.3, 1.0)
        body = b.type.create_body(client, T[:3, 3], quat_xyzw_from_matrix(T[:3, :3]), rgba=colour)
        p.changeDynamics(body, -1, lateralFriction=BLOCK_FRICTION, frictionAnchor=1,
                         activationState=p.ACTIVATION_STATE_ENABLE_SLEEPING, physicsClientId=client)  # fmt: skip
        blocks[b.id] = body  # anchored and allowed to sleep: see set_anchored
    return blocks


def _clip_rim(
    lo: np.ndarray, hi: np.ndarray, own_lo: np.ndarray, own_hi: np.ndarray,
    others: list[tuple[np.ndarray, np.ndarray]],
) -> tuple[np.ndarray, np.ndarray] | None:  # fmt: skip
    """A rim box's (x, y) rectangle ``lo``-``hi`` cut back, away from its own pocket, so that it stays out of
    every other pocket's extents ``others``; None when less than 1 mm of it is left.

    Pockets of blocks turned by an arbitrary yaw are wider than their pitch allows a rim each: a full
    rim would stand inside the neighbouring block (2.6 mm, a random structure's bricks at 142 deg), and
    the contact, solved at the start, flung the brick off the fingers when it was lifted."""
    lo, hi = lo.copy(), hi.copy()
    # The rim's edge along its own pocket stays; any of its other three edges may be cut back.
    fixed = {(1, "lo")} if lo[1] >= own_hi[1] - 1e-12 else {(1, "hi")} if hi[1] <= own_lo[1] + 1e-12 else set()
    fixed |= {(0, "lo")} if lo[0] >= own_hi[0] - 1e-12 else {(0, "hi")} if hi[0] <= own_lo[0] + 1e-12 else set()
    for olo, ohi in others:
        olo, ohi = np.asarray(olo[:2]), np.asarray(ohi[:2])
        if not (np.all(lo < ohi) and np.all(olo < hi)):
            continue  # no overlap
        best: tuple[float, np.ndarray, np.ndarray] | None = None
        for axis in (0, 1):
            for edge in ("lo", "hi"):
                if (axis, edge) in fixed:
                    continue
                a, z = lo.copy(), hi.copy()
                if edge == "hi":
                    z[axis] = min(z[axis], olo[axis])
                else:
                    a[axis] = max(a[axis], ohi[axis])
                area = float(np.prod(np.maximum(z - a, 0.0)))
                if best is None or area > best[0]:
                    best = (area, a, z)
        if best is None:
            return None
        _, lo, hi = best
    if np.any(hi - lo < 0.001):
        return None
    return lo, hi


def _pocket_extents(structure: Structure) -> dict[tuple[float, float], list[tuple[np.ndarray, np.ndarray]]]:
    """Each pocket's extents (lower and upper corner, with clearance, world): around every block that
    waits in it in any batch; keyed by the pocket's (x, y)."""
    scene = structure.scene
    slots = dataclasses.replace(structure, scene=scene.with_batch(None))  # every block in its pocket
    by_xy: dict[tuple[float, float], tuple[np.ndarray, np.ndarray]] = {}
    for b in structure.blocks:
        T = np.asarray(slots.pocket_pose(b.id), dtype=float)
        corners = b.type.bbox_vertices() @ T[:3, :3].T + T[:3, 3]
        lo, hi = corners.min(axis=0) - POCKET_CLEARANCE, corners.max(axis=0) + POCKET_CLEARANCE
        key = scene.pocket_assignment()[b.id]
        if key in by_xy:
            lo, hi = np.minimum(lo, by_xy[key][0]), np.maximum(hi, by_xy[key][1])
        by_xy[key] = (lo, hi)
    return {k: [v] for k, v in by_xy.items()}


def set_anchored(client: int, body: int, on: bool) -> None:
    """Give a block friction anchors (``on``) or take them away.

    Anchored contacts stay where they formed: without them a block standing
    still creeps and turns (measured: a brick alone on the table 0.1 mm and
    0.2 deg in 10 s, an exactly placed pyramid of 10 bricks 2 mm and 4 deg),
    far beyond placing accuracy, and a block waiting in its pocket turns
    against the rim.  A block being placed must not have them (nor has it in
    the placing environment): its finger contacts, anchored, drag it along
    by millimetres as the fingers let go.  :func:`build_sim_scene` anchors
    every block; :class:`skills.place.PlaceSkill` takes the anchors of the
    held block away while it places it and gives them back once it is let go.

    Taking them away acts at once.  Given back, they only reach contacts made
    afterwards, so the block's contacts are dropped (it is moved far away for
    one collision pass and back, nothing simulated in between) and made
    again, anchored, at the next step.

    Blocks may also fall asleep (Bullet's deactivation: 2 s below its velocity thresholds), and
    :func:`build_sim_scene` lets them.  Awake, a column of SL blocks placed 0.4 mm off its targets
    walks by about 0.5 mm a minute under the contact solver's jitter (``mixed_field`` ended a
    150 s build with a block 1.1 mm from where it was placed); asleep it stays.  A sleeping block
    wakes when something awake touches it (the fingers, a block placed on it); a block teleported
    by code must be woken (:func:`wake`), as this function and the refill do.
    """
    p.changeDynamics(body, -1, frictionAnchor=int(on), physicsClientId=client)
    wake(client, body)
    if on:
        pos, quat = p.getBasePositionAndOrientation(body, physicsClientId=client)
        p.resetBasePositionAndOrientation(body, (pos[0], pos[1], pos[2] + 10.0), quat, physicsClientId=client)
        p.performCollisionDetection(physicsClientId=client)
        p.resetBasePositionAndOrientation(body, pos, quat, physicsClientId=client)


def wake(client: int, body: int) -> None:
    """Wake a block that may be asleep (see :func:`set_anchored`); it may fall asleep again."""
    p.changeDynamics(body, -1, activationState=p.ACTIVATION_STATE_WAKE_UP, physicsClientId=client)
    p.changeDynamics(body, -1, activationState=p.ACTIVATION_STATE_ENABLE_SLEEPING, physicsClientId=client)


def block_pose(client: int, body: int) -> np.ndarray:
    """World pose (4x4) of a block's frame (not its centre of mass)."""
    return pose_to_matrix(*get_block_pose(client, body))
