"""The fixed scene around a structure: place frame, tables, pickup pockets.

Frames: the world frame is the robot base frame (z up, the robot mounted at
z = 0).  The place frame has its origin on the place table's top surface, z
up; by default it is 0.7 m in front of the robot (+x) at z = 0.  Blocks wait
on the pickup table in pockets, one block per pocket, in the orientation of
their target pose.  Units: metres, degrees where a name ends in ``_deg``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from tamp.geometry import Convex, Vec3, pose_matrix

XY = tuple[float, float]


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
    order of the structure's blocks (the spec loader fills it in), used to
    assign pockets.
    """

    place_position: Vec3 = (0.7, 0.0, 0.0)
    place_rotation_deg: Vec3 = (0.0, 0.0, 0.0)
    place_table_size: XY = (0.8, 0.8)
    place_table_thickness: float = 0.05
    pickup_table: Table = field(default_factory=lambda: Table((0.0, -0.75, 0.0), (0.8, 0.5)))
    pickup: Pickup = field(default_factory=Pickup)
    block_ids: tuple[str, ...] = ()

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

    def pocket_assignment(self) -> dict[str, XY]:
        """Pocket (x, y, world, m) of every block in ``block_ids``.

        Explicit pockets are kept; the rest take, in spec order, the grid slots
        farther than one pitch from every explicit pocket.  Raises
        ``ValueError`` when there are not enough slots.
        """
        return dict(self._assignment)

    @cached_property
    def _assignment(self) -> dict[str, XY]:
        # Derived from this scene's own fields only, so caching it on the
        # instance cannot make one structure's result depend on another's.
        explicit = dict(self.pickup.pockets)
        free = [
            s for s in self.slots() if all(math.dist(s, e) >= self.pickup.pitch * (1 - 1e-9) for e in explicit.values())
        ]
        out: dict[str, XY] = {}
        todo = [b for b in self.block_ids if b not in explicit]
        if len(todo) > len(free):
            raise ValueError(
                f"{len(self.block_ids)} blocks but only {len(free) + len(explicit)} pickup pockets; "
                "lower scene.pickup.pitch or margin, enlarge scene.pickup_table.size, "
                "or give positions under scene.pickup.pockets"
            )
        free_iter = iter(free)
        for b in self.block_ids:
            out[b] = explicit[b] if b in explicit else next(free_iter)
        return out

    def pocket_xy(self, key: str | int) -> XY:
        """Pocket (x, y, world, m) of a block given by id or by index in ``block_ids``."""
        block_id = self.block_ids[key] if isinstance(key, int) else key
        return self._assignment[block_id]

    def pocket_pose(
        self, key: str | int, R_world_block: np.ndarray, bbox_vertices: Sequence[Sequence[float]] | np.ndarray
    ) -> np.ndarray:
        """Pose (4x4, world) of a block waiting in its pocket.

        ``R_world_block`` is the block's orientation (that of its target pose)
        and ``bbox_vertices`` its bounding-box corners in the block frame; the
        block's lowest corner ends up ``pocket_depth`` below the table top.
        See :meth:`tamp.spec.Structure.pocket_pose` for the one-call form.
        """
        x, y = self.pocket_xy(key)
        R = np.asarray(R_world_block, dtype=float)
        low = float(np.min((np.asarray(bbox_vertices, dtype=float) @ R.T)[:, 2]))
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = (x, y, self.pickup_table.top_z - self.pickup.pocket_depth - low)
        return T
