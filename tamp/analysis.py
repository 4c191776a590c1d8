"""Geometric relations between the blocks of a structure at their target poses.

Support (what a block rests on), overlaps, blocks below the table, and the
blocks a block's approach path sweeps through.  All in the place frame
(z up, the place table's top at z = 0), from the exact convex parts of each
block; tolerances are those of :mod:`tamp.geometry`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from tamp.geometry import CONTACT_TOL, OVERLAP_TOL, Contact, Convex, face_contact, parts_overlap, union_aabb

if TYPE_CHECKING:
    from tamp.structure import Structure

TABLE = "<table>"
"""Stands for the place table where a supporter is named (never a valid block id)."""

SUPPORT_MIN_NZ = 0.5
"""A contact supports when its normal's z (lower to upper) exceeds this (within 60 deg of vertical)."""

APPROACH_DISTANCE = 0.10
"""Length (m) of the straight approach along a block's ``approach`` direction."""

APPROACH_RISE = 1.0
"""Height (m) above the approach's start that the block comes down from."""


@dataclass(frozen=True)
class Support:
    """``lower`` (a block id or :data:`TABLE`) carries ``upper`` through ``contact``."""

    lower: str
    upper: str
    contact: Contact


class Layout:
    """The convex parts of every block at its target pose, place frame.

    Built once per structure for one analysis; holds nothing between structures.
    """

    def __init__(self, structure: Structure) -> None:
        self.structure = structure
        self.ids: tuple[str, ...] = tuple(b.id for b in structure.blocks)
        self.parts: dict[str, tuple[Convex, ...]] = {}
        self.bounds: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        for b in structure.blocks:
            T = b.T_place_block
            parts = tuple(p.transformed(T) for p in b.type.parts)
            self.parts[b.id] = parts
            self.bounds[b.id] = union_aabb(parts)
        self.table = structure.scene.place_table.slab()

    def near(self, a: str, b: str, margin: float) -> bool:
        """Whether the bounding boxes of two blocks come within ``margin`` (m)."""
        alo, ahi = self.bounds[a]
        blo, bhi = self.bounds[b]
        return bool(np.all(alo <= bhi + margin) and np.all(blo <= ahi + margin))

    def pairs(self, margin: float) -> list[tuple[str, str]]:
        """Pairs of blocks (in spec order) whose bounding boxes come within ``margin``."""
        out = []
        for i, a in enumerate(self.ids):
            for b in self.ids[i + 1 :]:
                if self.near(a, b, margin):
                    out.append((a, b))
        return out


def below_table(layout: Layout) -> list[tuple[str, float]]:
    """Blocks reaching below the table surface by more than the overlap tolerance, with the depth (m)."""
    out = []
    for bid in layout.ids:
        low = float(layout.bounds[bid][0][2])
        if low < -OVERLAP_TOL:
            out.append((bid, -low))
    return out


def overlaps(layout: Layout) -> list[tuple[str, str, float]]:
    """Pairs of blocks that overlap by more than the tolerance, with the depth (m)."""
    out = []
    for a, b in layout.pairs(0.0):
        d = parts_overlap(layout.parts[a], layout.parts[b])
        if d > OVERLAP_TOL:
            out.append((a, b, d))
    return out


def _supporting(parts_a: tuple[Convex, ...], parts_b: tuple[Convex, ...]) -> tuple[Contact | None, Contact | None]:
    """Largest face contact carrying ``b`` on ``a``, and carrying ``a`` on ``b``."""
    up: Contact | None = None
    down: Contact | None = None
    for pa in parts_a:
        for pb in parts_b:
            c = face_contact(pa, pb)
            if c is None:
                continue
            if c.normal[2] > SUPPORT_MIN_NZ and (up is None or c.area > up.area):
                up = c
            elif -c.normal[2] > SUPPORT_MIN_NZ and (down is None or c.area > down.area):
                down = c
    return up, down


def supports(layout: Layout) -> list[Support]:
    """Every support relation: table to block and block to block, spec order."""
    out: list[Support] = []
    for bid in layout.ids:
        if float(layout.bounds[bid][0][2]) <= CONTACT_TOL:
            up, _ = _supporting((layout.table,), layout.parts[bid])
            if up is not None:
                out.append(Support(TABLE, bid, up))
    for a, b in layout.pairs(CONTACT_TOL):
        up, down = _supporting(layout.parts[a], layout.parts[b])
        if up is not None:
            out.append(Support(a, b, up))
        if down is not None:
            out.append(Support(b, a, down))
    return out


def approach_sweep(layout: Layout, block_id: str) -> tuple[Convex, ...]:
    """Volume (place frame) a block covers on its way in.

    The block comes straight down from :data:`APPROACH_RISE` above the
    approach's start, then moves :data:`APPROACH_DISTANCE` along its
    ``approach`` direction into its target pose.
    """
    b = layout.structure.block(block_id)
    d = np.asarray(b.approach, dtype=float)
    start = -APPROACH_DISTANCE * d
    out = []
    for p in layout.parts[block_id]:
        out.append(p.swept(start))
        out.append(p.transformed(_shift(start)).swept((0.0, 0.0, APPROACH_RISE)))
    return tuple(out)


def _shift(v: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = v
    return T


def approach_blockers(layout: Layout) -> dict[str, tuple[str, ...]]:
    """For each block, the blocks its approach sweeps through (they must come after it)."""
    out: dict[str, tuple[str, ...]] = {}
    for bid in layout.ids:
        sweep = approach_sweep(layout, bid)
        lo, hi = union_aabb(sweep)
        hits = []
        for other in layout.ids:
            if other == bid:
                continue
            olo, ohi = layout.bounds[other]
            if np.any(olo >= hi) or np.any(lo >= ohi):
                continue
            if parts_overlap(sweep, layout.parts[other]) > OVERLAP_TOL:
                hits.append(other)
        out[bid] = tuple(hits)
    return out
