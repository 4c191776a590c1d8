"""Static stability of a partial structure, checked by simulation.

:func:`check_stable`: the given blocks are put at their target poses on the
place table in a fresh PyBullet DIRECT client, released together, and left
to settle.  The set is stable when no block has moved more than ``max_move``
(m) nor turned more than ``max_turn_deg`` (degrees) after ``settle_s``
seconds.  Each call makes and disconnects its own client, so no result
depends on an earlier call.

:func:`check_addition` answers the question the order search asks -- does
a stable set stay stable when one more block is added? -- looking only at
the part of the structure the new block can affect (:meth:`ContactModel.region`):
first a rigid-block static-equilibrium test (a linear program over the
contact forces, :meth:`ContactModel.equilibrium`) with a safety margin, and
only when that is not conclusive the settle simulation of that part, the
blocks around it fixed.

Frames: world (robot base) frame; the table is the scene's place table.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Iterable
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linprog

from tamp import analysis
from tamp.blocks import get_block_pose
from tamp.geometry import Contact, face_contact, matrix_from_quat_xyzw, quat_xyzw_from_matrix, rotation_angle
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
    falling and the test stopped early.  ``method``: ``"settle"`` (a settle
    simulation of ``motions``' blocks) or ``"equilibrium"`` (the static
    equilibrium test was conclusive: no simulation, no motions).
    """

    block_ids: tuple[str, ...]
    stable: bool
    motions: tuple[BlockMotion, ...]
    settled_s: float
    max_move: float = MAX_MOVE
    max_turn_deg: float = MAX_TURN_DEG
    method: str = "settle"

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
        if self.method == "equilibrium":
            return "stable (static equilibrium with margin, no simulation needed)"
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
    ids = tuple(block_ids)
    for bid in ids:
        structure.block(bid)
    return _settle(structure, ids, (), settle_s=settle_s, max_move=max_move, max_turn_deg=max_turn_deg)


def _settle(
    structure: Structure,
    ids: tuple[str, ...],
    fixed: Collection[str],
    *,
    settle_s: float,
    max_move: float,
    max_turn_deg: float,
    report_ids: tuple[str, ...] | None = None,
) -> StabilityResult:
    """Settle ``ids`` (free) with ``fixed`` (static) around them; the result names ``report_ids`` (default ``ids``)."""
    import pybullet as pb

    client = pb.connect(pb.DIRECT)
    try:
        bodies = _build_world(client, structure, ids, fixed)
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
    return StabilityResult(report_ids or ids, stable, tuple(motions), done * TIME_STEP, max_move, max_turn_deg)


def _build_world(
    client: int, structure: Structure, ids: tuple[str, ...], fixed: Collection[str] = ()
) -> dict[str, int]:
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
    for bid in (*ids, *fixed):
        Tb = structure.world_pose(bid)
        body = structure.block(bid).type.create_body(
            client, Tb[:3, 3], quat_xyzw_from_matrix(Tb[:3, :3]), fixed=bid in fixed
        )
        pb.changeDynamics(body, -1, lateralFriction=FRICTION, restitution=0.0, physicsClientId=client)
        if bid not in fixed:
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


# --------------------------------------------------------------------------- local checks

GRAVITY = 9.81
"""m/s^2."""

EQUILIBRIUM_FRICTION = 0.8 * FRICTION
"""Friction coefficient the equilibrium test assumes: the settle test's, with a margin."""

EQUILIBRIUM_SHRINK = 0.85
"""The equilibrium test shrinks every contact patch about its centroid by this factor (a margin for tipping)."""


@dataclass(frozen=True)
class _Contact:
    """A face contact; a force of ``generators @ x`` (x >= 0) acts on ``upper``, its opposite on ``lower``.

    ``wrench[block]``: (6, m) force (N) and torque about the block's centre of
    mass (in N * 5 cm, to keep the rows alike in size) per unit of each of
    the m friction-pyramid generators at the patch corners, place frame.
    """

    lower: str  # a block id or analysis.TABLE
    upper: str
    wrench: dict[str, np.ndarray]


def _pyramid(normal: np.ndarray, points: np.ndarray, mu: float) -> tuple[np.ndarray, np.ndarray]:
    """The friction pyramid's generators at every corner: (m, 3) directions and (m, 3) points of action."""
    n = normal / np.linalg.norm(normal)
    t1 = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    t1 /= np.linalg.norm(t1)
    t2 = np.cross(n, t1)
    gens = np.stack([n + mu * t1, n - mu * t1, n + mu * t2, n - mu * t2])
    return np.tile(gens, (len(points), 1)), np.repeat(points, len(gens), axis=0)


class ContactModel:
    """The contacts of a structure at its target poses, for checks of partial structures.

    Built once per structure (one pass over the touching pairs, place frame);
    holds nothing between structures.  Answers which part of a partial
    structure a new block can affect (:meth:`region`) and whether a set of
    blocks can stand in rigid-block static equilibrium (:meth:`equilibrium`).
    """

    def __init__(self, structure: Structure) -> None:
        self.structure = structure
        layout = analysis.Layout(structure)
        self.mass = {b.id: b.type.mass for b in structure.blocks}
        self.com = {
            b.id: b.T_place_block[:3, :3] @ np.asarray(b.type.com) + b.T_place_block[:3, 3] for b in structure.blocks
        }
        self.contacts: list[_Contact] = []
        self.touching: dict[str, set[str]] = {b: set() for b in layout.ids}
        self.below: dict[str, set[str]] = {b: set() for b in layout.ids}
        self.above: dict[str, set[str]] = {b: set() for b in layout.ids}
        for bid in layout.ids:
            if float(layout.bounds[bid][0][2]) <= analysis.CONTACT_TOL:
                for part in layout.parts[bid]:
                    self._add(analysis.TABLE, bid, face_contact(layout.table, part))
        for a, b in layout.pairs(analysis.CONTACT_TOL):
            for pa in layout.parts[a]:
                for pb_ in layout.parts[b]:
                    self._add(a, b, face_contact(pa, pb_))
        self._of: dict[str, list[int]] = {b: [] for b in layout.ids}
        for i, c in enumerate(self.contacts):
            for bid in (c.lower, c.upper):
                if bid != analysis.TABLE:
                    self._of[bid].append(i)

    def _add(self, a: str, b: str, c: Contact | None) -> None:
        if c is None:
            return
        n = np.asarray(c.normal, dtype=float)
        pts = np.asarray(c.points, dtype=float)
        centre = pts.mean(axis=0)
        pts = centre + EQUILIBRIUM_SHRINK * (pts - centre)
        if a != analysis.TABLE:
            self.touching[a].add(b)
            self.touching[b].add(a)
        if n[2] < 0.0:  # keep the normal pointing up, from the lower block to the upper
            a, b, n = b, a, -n
        gens, at = _pyramid(n, pts, EQUILIBRIUM_FRICTION)
        wrench = {}
        for bid, sign in ((b, 1.0), (a, -1.0)):
            if bid != analysis.TABLE:
                f = sign * gens
                wrench[bid] = np.vstack([f.T, (np.cross(at - self.com[bid], f) / 0.05).T])
        self.contacts.append(_Contact(a, b, wrench))
        if n[2] > analysis.SUPPORT_MIN_NZ and a != analysis.TABLE and b != analysis.TABLE:
            self.below[b].add(a)
            self.above[a].add(b)

    def region(self, placed: Collection[str], new: str) -> tuple[frozenset[str], frozenset[str]]:
        """The blocks of ``placed`` (which holds ``new``) that adding ``new`` can move, and those fixed around them.

        Free: ``new``, the blocks touching it, everything that carries it
        (down to the table), and everything standing on those (up to the
        top), so no fixed block stands on a free one and holds it down like a
        clamp.  Fixed: the other placed blocks that touch a free one (from
        below or beside it).
        """
        placed = set(placed)
        free = {new} | (self.touching[new] & placed)
        todo = list(free)
        while todo:  # everything that carries them
            for lower in self.below[todo.pop()] & placed:
                if lower not in free:
                    free.add(lower)
                    todo.append(lower)
        todo = list(free)
        while todo:  # everything standing on them
            for upper in self.above[todo.pop()] & placed:
                if upper not in free:
                    free.add(upper)
                    todo.append(upper)
        fixed = {t for f in free for t in self.touching[f] & placed} - free
        return frozenset(free), frozenset(fixed)

    def equilibrium(self, free: Collection[str], fixed: Collection[str] = ()) -> bool:
        """Whether ``free`` can stand in static equilibrium on the table and on ``fixed`` (which do not move).

        Rigid blocks, compressive forces at the corners of each contact patch
        (shrunk by :data:`EQUILIBRIUM_SHRINK`), Coulomb friction of
        :data:`EQUILIBRIUM_FRICTION` as a four-sided pyramid inside the cone:
        a feasibility linear program (HiGHS).  Contacts with blocks outside
        ``free`` and ``fixed``, and contacts where a fixed block lies on a
        free one, carry nothing.
        """
        free_l = list(free)
        row = {b: 6 * i for i, b in enumerate(free_l)}
        fixed_s = set(fixed)
        seen: set[int] = set()
        blocks: list[np.ndarray] = []
        for b in free_l:
            for ci in self._of[b]:
                if ci in seen:
                    continue
                seen.add(ci)
                c = self.contacts[ci]
                other = c.lower if c.upper == b else c.upper
                if other != analysis.TABLE and other not in row and (other not in fixed_s or other == c.upper):
                    continue  # absent, or a fixed block resting on a free one
                col = np.zeros((6 * len(free_l), next(iter(c.wrench.values())).shape[1]))
                for bid, w in c.wrench.items():
                    if bid in row:
                        col[row[bid] : row[bid] + 6] = w
                blocks.append(col)
        if not blocks:
            return False
        A = np.hstack(blocks)
        rhs = np.zeros(6 * len(free_l))
        for b, r in row.items():
            rhs[r + 2] = self.mass[b] * GRAVITY  # the contact forces carry the weight
        res = linprog(np.zeros(A.shape[1]), A_eq=A, b_eq=rhs, bounds=(0, None), method="highs")
        return bool(res.status == 0)


def check_addition(
    model: ContactModel,
    placed: Iterable[str],
    new: str,
    *,
    settle_s: float = 1.0,
    max_move: float = MAX_MOVE,
    max_turn_deg: float = MAX_TURN_DEG,
) -> StabilityResult:
    """Whether the stable set ``placed`` stays stable when ``new`` is added (the result names both).

    Looks only at :meth:`ContactModel.region`: conclusive static equilibrium
    there (with the margins of :meth:`ContactModel.equilibrium`) is stable
    without a simulation; otherwise the free blocks of the region are
    settled as in :func:`check_stable`, the fixed ones static around them.
    """
    ids = (*tuple(placed), new)
    free, fixed = model.region(ids, new)
    if model.equilibrium(free, fixed):
        return StabilityResult(ids, True, (), 0.0, max_move, max_turn_deg, method="equilibrium")
    order = tuple(b for b in ids if b in free)
    return _settle(model.structure, order, fixed, settle_s=settle_s, max_move=max_move, max_turn_deg=max_turn_deg,
                   report_ids=ids)  # fmt: skip
