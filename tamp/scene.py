"""The fixed scene around a structure: place frame, tables, pickup pockets.

Frames: the world frame is the robot base frame (z up, the robot mounted at
z = 0).  The place frame has its origin on the place table's top surface, z
up; by default it is 0.7 m in front of the robot (+x) at z = 0.  Blocks wait
on the pickup table in pockets, one block per pocket, in the orientation of
their target pose.  Units: metres, degrees where a name ends in ``_deg``.

A structure with more blocks than pockets is built in *batches*: the blocks,
in the order they are picked (:attr:`Scene.pickup_order`, the spec order
unless the planner sets the construction order), fill the pockets; when the
pockets are full the next block starts the next batch, in the same pockets,
and the table is refilled between batches (by the simulation, or by the
operator on the real arm).  A scene with :attr:`Scene.loaded_batch` set shows
the table with that batch on it: the blocks of the other batches are in the
*store*, off the cell (:data:`STORE_Y`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from tamp.geometry import Convex, Vec3, pose_matrix

XY = tuple[float, float]

STORE_Y = -20.0
"""y (m, world) of the store: blocks not on the pickup table wait in a row at x = 0, y <= this, far from the arm."""
STORE_PITCH = 0.5
"""Distance (m) between neighbouring blocks in the store."""


@dataclass(frozen=True)
class Table:
    """A rectangular table top, axis-aligned in the frame it is given in.

    ``center``: centre of the top surface (m); ``size``: x, y extents (m);
    ``thickness``: of the slab under the surface (m), for collision models.
    """

    center: Vec3
    size: XY
    thickness: float = 0.05

    @property
    def top_z(self) -> float:
        """Height (m) of the top surface."""
        return self.center[2]

    def contains(self, x: float, y: float, *, margin: float = 0.0) -> bool:
        """Whether (x, y) lies on the top, at least ``margin`` (m) from its edges."""
        return (
            abs(x - self.center[0]) <= self.size[0] / 2.0 - margin + 1e-12
            and abs(y - self.center[1]) <= self.size[1] / 2.0 - margin + 1e-12
        )

    def slab(self) -> Convex:
        """The table's slab as a convex part in the frame the table is given in."""
        c = np.array(self.center) - np.array([0.0, 0.0, self.thickness / 2.0])
        return Convex.box(c, (self.size[0] / 2.0, self.size[1] / 2.0, self.thickness / 2.0))


@dataclass(frozen=True)
class Pickup:
    """Where blocks wait to be picked: a grid of pocket slots on the pickup table.

    Slots lie on a square grid of ``pitch`` (m) centred on the table, at least
    ``margin`` (m) from its edges; the nearest rows to the robot come first.
    ``pockets`` are explicit (block id, (x, y) world) assignments; the other
    blocks take the free slots in spec order.  A block sits in its pocket with
    its lowest point ``pocket_depth`` (m) below the table surface.
    """

    pitch: float = 0.12
    margin: float = 0.06
    pocket_depth: float = 0.01
    pockets: tuple[tuple[str, XY], ...] = ()


@dataclass(frozen=True)
class Scene:
    """Place frame, tables and pickup pockets of a structure.

    ``place_position`` (m, world) and ``place_rotation_deg`` (roll, pitch,
    yaw, extrinsic x-y-z; only yaw may be non-zero) give the place frame.
    ``place_table_size`` (m) is centred on the place frame's origin, top at
    its z.  ``pickup_table`` is in the world frame.  ``block_ids`` is the
    order of the structure's blocks (the spec loader fills it in).
    ``pickup_order`` is the order the blocks are picked in (empty: the
    spec order); it splits them into batches and assigns the pockets.
    ``loaded_batch``: the batch on the pickup table (its blocks in their
    pockets, the others in the store); ``None`` shows every block in its
    pocket, which is the whole picture only when there is one batch.
    ``regrasp_area``: (centre (x, y), size (x, y)) in the place frame (m), a
    free region of the place table where a block is put down to be grasped
    again from another side (:mod:`skills.regrasp`); ``None``: no regrasping.
    """

    place_position: Vec3 = (0.7, 0.0, 0.0)
    place_rotation_deg: Vec3 = (0.0, 0.0, 0.0)
    place_table_size: XY = (0.8, 0.8)
    place_table_thickness: float = 0.05
    pickup_table: Table = field(default_factory=lambda: Table((0.0, -0.75, 0.0), (0.8, 0.5)))
    pickup: Pickup = field(default_factory=Pickup)
    block_ids: tuple[str, ...] = ()
    pickup_order: tuple[str, ...] = ()
    loaded_batch: int | None = None
    regrasp_area: tuple[XY, XY] | None = None

    @property
    def T_world_place(self) -> np.ndarray:
        """Pose (4x4) of the place frame in the world frame."""
        return pose_matrix(self.place_position, self.place_rotation_deg)

    @property
    def place_table(self) -> Table:
        """The place table in the *place* frame (top at z = 0)."""
        return Table((0.0, 0.0, 0.0), self.place_table_size, self.place_table_thickness)

    def slots(self) -> list[XY]:
        """All grid slots (x, y, world, m) on the pickup table, nearest rows first."""
        t, p = self.pickup_table, self.pickup
        xs = [t.center[0] + u for u in self._axis(t.size[0], p)]
        ys = [t.center[1] + v for v in self._axis(t.size[1], p)]
        slots = [(x, y) for y in ys for x in xs]
        return sorted(slots, key=lambda s: (round(abs(s[1]), 9), round(s[0], 9)))

    @staticmethod
    def _axis(length: float, p: Pickup) -> list[float]:
        usable = length - 2.0 * p.margin
        if usable < -1e-12:
            return []
        n = math.floor(usable / p.pitch + 1e-9) + 1
        return [(i - (n - 1) / 2.0) * p.pitch for i in range(n)]

    @property
    def picked(self) -> tuple[str, ...]:
        """The blocks in the order they are picked: :attr:`pickup_order`, else :attr:`block_ids`."""
        return self.pickup_order or self.block_ids

    @cached_property
    def _free_slots(self) -> tuple[XY, ...]:
        explicit = dict(self.pickup.pockets)
        return tuple(
            s for s in self.slots() if all(math.dist(s, e) >= self.pickup.pitch * (1 - 1e-9) for e in explicit.values())
        )

    @property
    def capacity(self) -> int:
        """How many blocks without an explicit pocket one batch holds: the grid slots left free by explicit pockets."""
        return len(self._free_slots)

    @cached_property
    def _batches(self) -> tuple[tuple[tuple[str, ...], ...], dict[str, int], dict[str, XY]]:
        # Derived from this scene's own fields only, so caching it on the
        # instance cannot make one structure's result depend on another's.
        explicit = dict(self.pickup.pockets)
        free = self._free_slots
        todo = [b for b in self.picked if b not in explicit]
        if todo and not free:
            raise ValueError(
                f"{len(self.block_ids)} blocks but no free pickup pocket; "
                "lower scene.pickup.pitch or margin, enlarge scene.pickup_table.size, "
                "or give positions under scene.pickup.pockets"
            )
        if len(todo) <= len(free):
            # One batch: every block takes the pocket of its place in the spec order, as before
            # batches existed (the shipped specs' grasps and pocket clearances were checked so).
            slots = iter(free)
            one = {b: explicit[b] if b in explicit else next(slots) for b in self.block_ids}
            return (tuple(self.picked),), dict.fromkeys(self.picked, 0), one
        batches: list[list[str]] = [[]]
        batch_of: dict[str, int] = {}
        xy: dict[str, XY] = {}
        used = 0
        for b in self.picked:
            if b in explicit:
                xy[b] = explicit[b]
            else:
                if used == len(free):
                    batches.append([])
                    used = 0
                xy[b] = free[used]
                used += 1
            batches[-1].append(b)
            batch_of[b] = len(batches) - 1
        return tuple(tuple(x) for x in batches), batch_of, xy

    def batches(self) -> tuple[tuple[str, ...], ...]:
        """The blocks of each batch, in pickup order; one batch when every block has a pocket of its own.

        Raises ``ValueError`` when a block has no explicit pocket and there is no free grid slot.
        """
        return self._batches[0]

    def batch_of(self, block_id: str) -> int:
        """Index of the batch a block is picked in (0 when there is one batch)."""
        return self._batches[1][block_id]

    def with_batch(self, batch: int | None) -> Scene:
        """This scene with batch ``batch`` on the pickup table (``None``: every block in its pocket)."""
        return dataclasses.replace(self, loaded_batch=batch)

    def pocket_assignment(self) -> dict[str, XY]:
        """Pocket (x, y, world, m) of every block in ``block_ids``.

        Explicit pockets are kept; the rest take, in pickup order, the grid
        slots farther than one pitch from every explicit pocket, batch after
        batch (blocks of different batches share slots).  Raises
        ``ValueError`` when there is no free slot.
        """
        return dict(self._batches[2])

    def pocket_index(self, block_id: str) -> int | None:
        """Number of a block's grid slot in :meth:`slots` (``None`` for an explicit pocket)."""
        if block_id in dict(self.pickup.pockets):
            return None
        return self.slots().index(self._batches[2][block_id])

    def stored(self, block_id: str) -> bool:
        """Whether a block waits in the store (its batch is not on the table) rather than in its pocket."""
        return self.loaded_batch is not None and self.batch_of(block_id) != self.loaded_batch

    def pocket_xy(self, key: str | int) -> XY:
        """Pocket (x, y, world, m) of a block given by id or by index in ``block_ids``."""
        block_id = self.block_ids[key] if isinstance(key, int) else key
        if self.stored(block_id):
            return (0.0, STORE_Y - STORE_PITCH * self.picked.index(block_id))
        return self._batches[2][block_id]

    def pocket_pose(
        self, key: str | int, R_world_block: np.ndarray, bbox_vertices: Sequence[Sequence[float]] | np.ndarray
    ) -> np.ndarray:
        """Pose (4x4, world) of a block waiting in its pocket.

        ``R_world_block`` is the block's orientation (that of its target pose)
        and ``bbox_vertices`` its bounding-box corners in the block frame; the
        block's lowest corner ends up ``pocket_depth`` below the table top.
        A block in the store (:meth:`stored`) is put at its place there, its
        lowest corner at the table top's height.
        See :meth:`tamp.spec.Structure.pocket_pose` for the one-call form.
        """
        x, y = self.pocket_xy(key)
        R = np.asarray(R_world_block, dtype=float)
        low = float(np.min((np.asarray(bbox_vertices, dtype=float) @ R.T)[:, 2]))
        T = np.eye(4)
        T[:3, :3] = R
        depth = 0.0 if self.stored(self.block_ids[key] if isinstance(key, int) else key) else self.pickup.pocket_depth
        T[:3, 3] = (x, y, self.pickup_table.top_z - depth - low)
        return T
