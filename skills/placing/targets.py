"""Target configurations and grasps of the placing task (paper, section III-A).

A *target configuration* is the pose of the block to be placed (the *held*
block) in the frame of the block already on the table (the *base* block):
stacked, rotated, offset, like the paper's figure 3.  Every configuration
shipped here is checked with exact geometry (:mod:`tamp.geometry`): the two
blocks do not overlap, the held block rests on the base block with its centre
of mass inside the support patch, both blocks together stand on the table,
the held block can be lowered straight down into place, and the gripper's
fingers, wherever the grasp is sampled, clear the base block on the way.

A *grasp region* says where the fingers may hold a block: the TCP's
orientation in the block frame and the ranges over which the grasp position is
randomized along the block's ridge (the TCP x axis) and its up axis.  Both
fingers always meet flat faces of the block.

Frames: block frames are at the centre of the block's bounding box
(:mod:`tamp.blocks`); the TCP frame has z out of the flange (down for a top
grasp) and the fingers close along its y axis.  Units: metres, radians.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from functools import cache
from typing import cast

import numpy as np

from robots.models import RH_P12_RN, GripperModel
from tamp.blocks import BUILTIN_TYPES, SL_UNIT, SL_VOXELS, BlockType, merge_voxels
from tamp.geometry import Convex, face_contact, parts_overlap

# Finger geometry of the generated gripper URDF (robots/urdfgen.py,
# gripper_links_and_joints): a pad of DEPTH (TCP x) x THICK (TCP y) whose inner
# face is at y = +-opening/2, reaching from PALM_GAP above the TCP to
# FINGERTIP below it (finger_pad_height / 2 + 5 mm).  tests check these
# against the collision shapes PyBullet loads.
FINGER_DEPTH = 0.025
FINGER_THICK = 0.012
PALM_GAP = 0.045

OVERLAP_TOL = 2e-4
"""Penetration (m) tolerated between parts that merely touch."""

COM_MARGIN = 0.003
"""Least distance (m) of a centre of mass from the edge of its support polygon."""

FINGER_CLEARANCE = 0.003
"""Gap (m) the fingers keep from the base block, wherever the grasp is sampled."""

INSERT_HEIGHT = 0.15
"""Height (m) of the straight vertical approach that must be free of collisions."""


def fingertip_depth(gripper: GripperModel = RH_P12_RN) -> float:
    """Distance (m) from the TCP down (TCP +z) to the fingertips."""
    return gripper.finger_pad_height / 2 + 0.005


def finger_boxes_tcp(opening: float, gripper: GripperModel = RH_P12_RN) -> list[tuple[np.ndarray, np.ndarray]]:
    """(centre, half extents) of both finger pads in the TCP frame for an opening (m)."""
    z_top, z_bot = -PALM_GAP, fingertip_depth(gripper)
    half = np.array([FINGER_DEPTH / 2, FINGER_THICK / 2, (z_bot - z_top) / 2])
    zc = (z_top + z_bot) / 2
    return [(np.array([0.0, s * (opening / 2 + FINGER_THICK / 2), zc]), half) for s in (1.0, -1.0)]


@dataclass(frozen=True)
class GraspRegion:
    """Where the gripper holds a block type, in the block frame.

    The nominal TCP pose in the block frame is ``R_block_tcp`` at ``origin``;
    a sampled grasp adds ``s`` (in ``ridge_range``) along the TCP's x axis
    (the block ridge the fingers straddle) and ``h`` (in ``up_range``) along
    the block's z axis.  ``width`` (m) is the distance between the two flat
    faces the fingers squeeze.
    """

    R_block_tcp: tuple[tuple[float, float, float], ...]
    origin: tuple[float, float, float]
    ridge_range: tuple[float, float]
    up_range: tuple[float, float]
    width: float

    def T_block_tcp(self, s: float, h: float, *, flip: bool = False) -> np.ndarray:
        """TCP pose in the block frame for ridge offset ``s`` and height ``h`` (m).

        ``flip`` turns the gripper by pi about its z axis (the fingers swap
        sides); the parallel gripper holds the block the same way.
        """
        R = np.array(self.R_block_tcp)
        if flip:
            R = R @ np.diag([-1.0, -1.0, 1.0])
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = np.array(self.origin) + s * np.array(self.R_block_tcp)[:, 0] + np.array([0.0, 0.0, h])
        return T


# TCP pointing down (-z of the block), fingers closing along the block's y axis.
_DOWN_Y = ((-1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, -1.0))

GRASPS: dict[str, GraspRegion] = {
    # Across the 0.05 m width, anywhere along the 0.10 m ridge that keeps the
    # 25 mm pads 7.5 mm from the ends; fingertips 5..15 mm above the bottom face.
    "rect": GraspRegion(_DOWN_Y, (0.0, 0.0, 0.0), (-0.03, 0.03), (0.005, 0.015), 0.05),
    # The SL block's only column with flat faces on both sides over its full
    # height: voxels (0,0,0) and (0,0,1), 0.03 m wide in y, x in [-45, -15] mm.
    # The 25 mm pads sit at its outer end (up to 4 mm past it) so that they
    # keep >= 6 mm from the step at voxel (1,1,1) when they open and leave.
    "sl": GraspRegion(_DOWN_Y, (-0.035, -0.015, 0.0), (-0.0015, 0.0015), (0.0, 0.012), 0.03),
}
"""Grasp region per built-in block type."""


@dataclass(frozen=True)
class TargetConfig:
    """A stable pose of the held block relative to the base block.

    ``xyz`` (m) and ``yaw`` (rad) give the held block's frame in the base
    block's frame (both upright).  ``grasp``: where the fingers hold the
    block for this target, where the block type's region (:data:`GRASPS`)
    would not do (``None``: the block type's).
    """

    name: str
    xyz: tuple[float, float, float]
    yaw: float
    grasp: GraspRegion | None = None

    @property
    def T_base_held(self) -> np.ndarray:
        """4x4 pose of the held block in the base block frame."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        T = np.eye(4)
        T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
        T[:3, 3] = self.xyz
        return T


def block_type(name: str) -> BlockType:
    """The built-in block type ``name``; KeyError names the known ones."""
    if name not in BUILTIN_TYPES or name not in GRASPS:
        known = ", ".join(sorted(set(BUILTIN_TYPES) & set(GRASPS)))
        raise KeyError(f"unknown block type '{name}' for placing; known: {known}")
    return BUILTIN_TYPES[name]


def collision_boxes(block: str) -> tuple[tuple[tuple[float, ...], tuple[float, ...]], ...]:
    """(centre, half extents) of the boxes the simulation builds ``block`` from (block frame, m).

    The union is exactly the block type's shape.  For the SL block the cubes
    are merged column-first (3 boxes instead of :attr:`BlockType.boxes`' 4)
    so that each finger pad of the grasp (see :data:`GRASPS`) presses on one
    box: fewer contact manifolds, about 30 % fewer physics-step costs.
    Other types keep :attr:`BlockType.boxes`.
    """
    bt = block_type(block)
    if block != "sl":
        return bt.boxes
    cells = {tuple(int(c) for c in v) for v in SL_VOXELS}
    arr = np.array(sorted(cells), dtype=float)
    centre = (arr.min(axis=0) + arr.max(axis=0) + 1.0) / 2.0 * SL_UNIT
    return tuple(
        (
            tuple(float(v) for v in (lo + hi) / 2.0 * SL_UNIT - centre),
            tuple(float(v) for v in (hi - lo) / 2.0 * SL_UNIT),
        )
        for lo, hi in merge_voxels(cells, order=(2, 0, 1))  # columns first: fewer, taller boxes
    )


def _parts(bt: BlockType, T: np.ndarray) -> list[Convex]:
    return [p.transformed(T) for p in bt.parts]


def _inside_margin(poly_xy: np.ndarray, pt: np.ndarray) -> float:
    """Signed distance (m) of ``pt`` inside the convex hull of ``poly_xy`` (negative: outside)."""
    from scipy.spatial import ConvexHull, QhullError

    if len(poly_xy) < 3:
        return -1.0
    try:
        hull = ConvexHull(poly_xy)
    except QhullError:  # degenerate (collinear) support: a line carries no tipping moment
        return -1.0
    # equations: n.x + d <= 0 inside, n unit
    return float(-np.max(hull.equations[:, :2] @ pt + hull.equations[:, 2]))


def _support_points(lower: list[Convex], upper: list[Convex]) -> np.ndarray:
    pts: list[tuple[float, ...]] = []
    for a in lower:
        for b in upper:
            c = face_contact(a, b)
            if c is not None and c.normal[2] > 0.99:
                pts.extend(c.points)
    return np.array(pts, dtype=float).reshape(-1, 3)


def _leans_on_base(lower: list[Convex], upper: list[Convex], sup: np.ndarray, com: np.ndarray) -> bool:
    """Whether the held block (``upper``), its centre of mass ``com`` beyond the patch ``sup`` it rests
    on, is held up by the base block's side: it would tip over the patch's edge towards the overhang,
    and a side face of its below that edge presses on a face of the base facing the other way (the
    lower layer of an SL block hooked over another leans on the wall of the one below)."""
    c = sup[:, :2].mean(axis=0)
    d = com[:2] - c
    if float(np.linalg.norm(d)) < 1e-9:
        return False
    d = d / float(np.linalg.norm(d))
    z_pivot = float(sup[:, 2].min())
    for b in upper:
        for a in lower:
            contact = face_contact(b, a, tol=OVERLAP_TOL)
            if contact is None or abs(float(contact.normal[2])) > 0.1:
                continue
            below = float(np.min(np.asarray(contact.points, dtype=float)[:, 2])) < z_pivot - 0.005
            # The normal points from the held part to the base part: it pushes back against the tip.
            if below and float(np.asarray(contact.normal, dtype=float)[:2] @ d) < -0.9:
                return True
    return False


def check_target(block: str, cfg: TargetConfig, *, gripper: GripperModel = RH_P12_RN, hooked: bool = False) -> str:
    """Why ``cfg`` is not a usable target for ``block`` blocks; ``""`` if it is.

    The base block stands on the table (z = 0) at the origin; the check is
    exact for the blocks' box parts (separating-axis tests).  ``hooked``: the
    held block's centre of mass must lie *beyond* what it rests on, and a
    side face of it below that edge must lean on the base block (the hooked
    SL placement every SL column of a build starts with); otherwise it must
    lie over what it rests on.
    """
    bt = block_type(block)
    grasp = GRASPS[block]
    T_base = np.eye(4)
    T_base[2, 3] = bt.extents[2] / 2
    T_held = T_base @ cfg.T_base_held
    lower, upper = _parts(bt, T_base), _parts(bt, T_held)
    if parts_overlap(lower, upper) > OVERLAP_TOL:
        return "the blocks overlap"
    up = np.array([0.0, 0.0, INSERT_HEIGHT])
    if parts_overlap(lower, [u.swept(up) for u in upper]) > OVERLAP_TOL:
        return "the held block cannot be lowered straight into place"
    sup = _support_points(lower, upper)
    if len(sup) == 0:
        return "the held block does not rest on the base block"
    com_held = (T_held @ np.r_[bt.com, 1.0])[:3]
    over = _inside_margin(sup[:, :2], com_held[:2]) >= COM_MARGIN
    if hooked and over:
        return "the held block rests on the base block without leaning on it"
    if hooked and not _leans_on_base(lower, upper, sup, com_held):
        return "the held block's centre of mass is beyond its support and nothing holds it up"
    if not hooked and not over:
        return "the held block's centre of mass is not over its support"
    table = Convex.box((0.0, 0.0, -0.05), (1.0, 1.0, 0.05))
    foot = _support_points([table], lower)
    com_base = (T_base @ np.r_[bt.com, 1.0])[:3]
    com_both = (com_base + com_held) / 2
    if _inside_margin(foot[:, :2], com_both[:2]) < COM_MARGIN:
        return "the two blocks together tip over the base block's edge"
    # Fingers: the envelope of the pads over the whole grasp region, grown by
    # the clearance, swept up along the approach.
    fingers: list[Convex] = []
    grasp = cfg.grasp or grasp
    for s in grasp.ridge_range:
        for h in grasp.up_range:
            T_tcp = T_held @ grasp.T_block_tcp(s, h)
            for c, half in finger_boxes_tcp(grasp.width, gripper):
                box = Convex.box(c, half + FINGER_CLEARANCE).transformed(T_tcp)
                fingers.append(box.swept(up))
    if parts_overlap(lower, fingers) > OVERLAP_TOL:
        return "the fingers would hit the base block"
    return ""


_RECT_CANDIDATES = (
    TargetConfig("stacked", (0.0, 0.0, 0.05), 0.0),
    TargetConfig("offset_x+", (0.025, 0.0, 0.05), 0.0),
    TargetConfig("offset_x-", (-0.025, 0.0, 0.05), 0.0),
    TargetConfig("offset_y+", (0.0, 0.01, 0.05), 0.0),
    TargetConfig("offset_y-", (0.0, -0.01, 0.05), 0.0),
    TargetConfig("rotated_90", (0.0, 0.0, 0.05), math.pi / 2),
    TargetConfig("rotated_45", (0.0, 0.0, 0.05), math.pi / 4),
    TargetConfig("rotated_-45", (0.0, 0.0, 0.05), -math.pi / 4),
    TargetConfig("rotated_30_offset", (0.02, 0.0, 0.05), math.pi / 6),
    TargetConfig("cross_end+", (0.025, 0.0, 0.05), math.pi / 2),
    TargetConfig("cross_end-", (-0.025, 0.0, 0.05), math.pi / 2),
)


def _sl_candidates() -> list[TargetConfig]:
    """Upright SL poses on the 3 cm voxel grid: resting on top or interlocked one layer down."""
    bt = block_type("sl")
    unit = 0.03
    ext = np.array(bt.extents) / unit  # (3, 2, 2) voxels
    out = []
    for k in range(4):
        yaw = k * math.pi / 2
        # bbox of the turned block in voxels: its centre sits on a half-voxel
        # grid offset so that the cubes of both blocks line up.
        ex, ey = (ext[0], ext[1]) if k % 2 == 0 else (ext[1], ext[0])
        cx0 = (ex - ext[0]) / 2
        cy0 = (ey - ext[1]) / 2
        for layer in (1, 2):
            for ix in range(-3, 4):
                for iy in range(-3, 4):
                    xyz = ((ix + cx0) * unit, (iy + cy0) * unit, layer * unit)
                    deg = round(math.degrees(yaw))
                    name = f"{'interlock' if layer == 1 else 'stacked'}_yaw{deg}_x{ix:+d}_y{iy:+d}"
                    out.append(
                        TargetConfig(name, cast("tuple[float, float, float]", tuple(float(v) for v in xyz)), yaw)
                    )
    return out


TARGET_FAMILIES = ("resting", "hooked", "all")
"""Which target configurations an env draws (:func:`target_configs`): those that rest on the base block
(the default, every figure before 2026-12-25), the hooked ones (SL only), or both."""

SL_HOOK_GRASP = GraspRegion(
    ((0.0, 1.0, 0.0), (1.0, 0.0, 0.0), (0.0, 0.0, -1.0)),
    (-0.015, -0.015, 0.0),
    (-0.0015, 0.0015),
    (0.0285, 0.0305),
    0.06,
)
"""How the hooked SL target is held: as :func:`skills.grasp.grasps_for_target` holds ``sl_tower``'s second
block (its first choices among :func:`skills.grasp.place_grasp_candidates` put the TCP 27.5 and 30 mm up).
The fingers close along the block's x axis across the 60 mm of its full-height column, the TCP
28.5-30.5 mm above the block's centre: the fingertips 3.5-5.5 mm above the top of the block below,
which :func:`check_target`'s 3 mm finger clearance allows.  The block type's region squeezes that
column across its 30 mm instead, low down; raised 30 mm to clear the block below, it held the hook far
worse (docs/results.md)."""

SL_COLUMN_HOOK = "interlock_yaw180_x+0_y+1"
"""The hooked SL placement of a build: every SL block set on another in ``specs/`` and in
:mod:`tamp.generate`'s columns is turned 180 degrees and set 30 mm over and one cube up, its lower layer
leaning on the wall of the one below (``specs/sl_tower.yaml``).  Two more candidates pass
:func:`check_target` with ``hooked=True``, the same hook turned by +-90 degrees; they are left out: the
check does not model that such a block can also pivot about the lower edge of the face it leans on,
and in the env one of them tips over when let go (scripted and guarded, under ``none``;
docs/results.md)."""


@cache
def target_configs(block: str, family: str = "resting") -> tuple[TargetConfig, ...]:
    """The usable target configurations of ``family`` for ``block`` ("rect" or "sl"), in a fixed order.

    Computed once per process from the candidates (figure-3-like for rect, the
    voxel grid for sl) by :func:`check_target`: ``"resting"`` ones, whose
    centre of mass is over the base block; ``"hooked"`` ones (sl), which lean
    on its side (``check_target(..., hooked=True)``); ``"all"``: both, the
    resting ones first.  ValueError names an unknown family.
    """
    if family not in TARGET_FAMILIES:
        raise ValueError(f"unknown target family '{family}'; known: {', '.join(TARGET_FAMILIES)}")
    block_type(block)
    if family == "all":
        return target_configs(block, "resting") + target_configs(block, "hooked")
    cands = _RECT_CANDIDATES if block == "rect" else _sl_candidates()
    if family == "resting":
        return tuple(c for c in cands if check_target(block, c) == "")
    out = []
    for c in cands:
        if c.name != SL_COLUMN_HOOK:
            continue
        # Held as a build's grasp planner holds it: the block type's region would put a finger into the
        # block below.
        c = dataclasses.replace(c, grasp=SL_HOOK_GRASP)
        if check_target(block, c, hooked=True) == "":
            out.append(c)
    return tuple(out)
