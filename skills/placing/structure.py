"""Placing among placed blocks: what the placing environment never shows.

The block the observation takes as its base (:func:`support_block`), the
scripted controller's options for a placement in a structure
(:func:`placing_options`: approach direction, alignment above the tallest
neighbour, slow last stretch, offsets off flush faces, careful release), the
release opening (:func:`release_opening`) and where a residual policy's gate
sits there (:func:`residual_gate_for`).  Frames: world = robot base frame;
units: metres, radians.
"""

from __future__ import annotations

from typing import Any, cast

import numpy as np

from robots.models import RH_P12_RN
from skills.placing.scripted import APPROACH_HEIGHT
from skills.placing.targets import fingertip_depth
from tamp.geometry import face_contact
from tamp.structure import Structure

PREPLACE_HEIGHT = 0.3
"""Height (m) of the held block above its target where transport hands over (its default offset)."""

RELEASE_GAP = 0.008
"""Gap (m) the release opens between each finger and the block (the RH-P12-RN
would open to its full 106 mm stroke and sweep whatever stands beside the block)."""

NEIGHBOUR_GAP = 0.005
"""A placed block within this distance (m) of the target's footprint stands beside it."""

HOVER_MARGIN = 0.005
"""Height (m) above the tallest neighbour at which the held block is aligned before it goes down."""

LATERAL_APPROACH = 0.03
"""How far (m) back along a sideways approach direction the held block is aligned."""

NEAR_SPEED = 0.05
"""Greatest speed (m/s) of the held block while it moves in past its neighbours."""

RETREAT_CLEARANCE = 0.003
"""Height (m) of the fingertips above the released block's top where the retreat speeds up."""

FLUSH_GAP = 0.0002
"""Gap (m) left at those faces: pressed against a neighbour by the arm, a block springs off it when let go."""

FLUSH_OFFSET = 0.001
"""How far (m) the held block stays off the side faces it must end up flush against until it is
almost down (see :class:`skills.placing.scripted.ScriptedPlacer`'s ``offset``)."""

LEAN_RELEASE_TOL = 0.00015
"""Release tolerance (m) of a block that leans on the side faces it closes in to (:func:`leans_on_side_faces`)."""

SUPPORT_MARGIN = 0.002
"""A centre of mass closer than this (m) to the edge of what a block rests on counts as outside it."""

SCRIPTED_EPISODES = 3
"""Most placing-environment episodes (3 s each) the scripted controller may take for one block."""

STRUCTURE_GATE_MARGIN = 0.03
"""Extra distance (m) by which a residual policy's gate is moved out among placed blocks."""


def support_block(structure: Structure, block_id: str, placed: dict[str, np.ndarray]) -> tuple[str | None, np.ndarray]:
    """The placed block the observation takes as the base, and its pose.

    The nearest placed block whose target lies below the target of
    ``block_id`` (what it rests on); failing that the nearest placed block
    within 0.15 m; failing that a virtual block exactly under the target.
    """
    T_t = np.asarray(structure.world_pose(block_id), dtype=float)
    best: tuple[float, str] | None = None
    for bid in placed:
        Tt = np.asarray(structure.world_pose(bid), dtype=float)
        d = float(np.linalg.norm(Tt[:3, 3] - T_t[:3, 3]))
        below = Tt[2, 3] < T_t[2, 3] - 1e-3
        key = d if below else d + 1.0
        if (below or d < 0.15) and (best is None or key < best[0]):
            best = (key, bid)
    if best is not None:
        return best[1], np.asarray(placed[best[1]], dtype=float)
    h = structure.block(block_id).type.extents[2]
    T_virtual = T_t.copy()
    T_virtual[2, 3] -= h
    return None, T_virtual


def relaxed(options: dict[str, Any], factor: float) -> dict[str, Any]:
    """``options`` with the alignment and release tolerances times ``factor``."""
    out = dict(options)
    for key in ("align_tol", "align_rot_tol", "align_tilt_tol", "release_tol"):
        if key in out:
            out[key] = out[key] * factor
    return out


def release_opening(width: float, gripper: Any = None, gap: float = RELEASE_GAP) -> float:
    """Opening (m) of a careful release of a block grasped ``width`` wide: ``gap`` per side, at most the stroke."""
    g = gripper or RH_P12_RN
    return float(min(g.stroke, width + 2 * gap))


def approach_direction(structure: Structure, block_id: str) -> np.ndarray:
    """Unit direction (world) of the last motion of ``block_id`` into its target (the spec's ``approach``)."""
    a = np.asarray(structure.block(block_id).approach, dtype=float)
    a = np.asarray(structure.scene.T_world_place, dtype=float)[:3, :3] @ a
    return cast("np.ndarray", a / float(np.linalg.norm(a)))


def placed_parts(structure: Structure, placed: dict[str, np.ndarray]) -> list[tuple[str, Any]]:
    return [(bid, part.transformed(np.asarray(T, dtype=float))) for bid, T in placed.items()
            for part in structure.block(bid).type.parts]  # fmt: skip


def residual_gate_for(trained: tuple[float, float], options: dict[str, Any]) -> tuple[float, float]:
    """A residual policy's gate (inner, outer, m) for a placement with scripted ``options``.

    In training the residual has faded out by the time the block reaches the
    script's hover point (2 cm above the target); here the gate moves out by
    however much farther this placement's hover point is (a taller
    neighbour, a sideways approach, an offset off flush faces), and by
    :data:`STRUCTURE_GATE_MARGIN` more when the block goes in among placed
    blocks or sideways, so that the learned residual never acts near a
    neighbour: there only the structure-aware script moves the block.
    """
    inner, outer = (float(x) for x in trained)
    hover = float(options.get("approach_height", APPROACH_HEIGHT))
    shift = max(0.0, hover - APPROACH_HEIGHT) + float(np.linalg.norm(options.get("offset", (0.0, 0.0, 0.0))))
    if "near_speed" in options or "approach" in options:
        shift += STRUCTURE_GATE_MARGIN
    return inner + shift, outer + shift


def flush_offset(normals: list[np.ndarray], clearance: float = FLUSH_OFFSET) -> np.ndarray | None:
    """The shortest horizontal offset (m, world) that stands ``clearance`` off every face with these normals.

    ``normals``: outward normals (from the held block to the placed block) of
    the side faces the block must end up flush against.  Against one face, or
    parallel ones, that is ``clearance`` straight away from them; in a corner
    (an SL block going down into the L of the one below, a brick between two
    neighbours at right angles) it is ``clearance`` off *each* face, not only
    off their area-weighted mean: a mean that leaves 0.3 mm to the smaller face
    lets a block aligned to within 0.5 mm catch that face's top edge on the way
    down.  ``None`` when the faces face each other (no way out within 3 x
    ``clearance``, e.g. a block going in between two neighbours).
    """
    ns = [np.array([n[0], n[1]], dtype=float) for n in normals]
    ns = [n / float(np.linalg.norm(n)) for n in ns if float(np.linalg.norm(n)) > 1e-9]
    unique: list[np.ndarray] = []
    for n in ns:
        if all(float(n @ u) < 1.0 - 1e-6 for u in unique):
            unique.append(n)
    candidates = [-clearance * n for n in unique]
    for i, n1 in enumerate(unique):
        for n2 in unique[i + 1 :]:
            A = np.vstack([n1, n2])
            if abs(float(np.linalg.det(A))) > 1e-6:
                candidates.append(np.linalg.solve(A, [-clearance, -clearance]))
    ok = [o for o in candidates if all(float(-(n @ o)) >= clearance * (1.0 - 1e-6) for n in unique)]
    if not ok:
        return None
    best = min(ok, key=lambda o: float(np.linalg.norm(o)))
    if float(np.linalg.norm(best)) > 3.0 * clearance:
        return None
    return np.array([best[0], best[1], 0.0])


def leans_on_side_faces(structure: Structure, block_id: str, placed: dict[str, np.ndarray]) -> bool:
    """Whether ``block_id``, at its target, stands only by leaning on the side of a placed block.

    True when its centre of mass does not lie :data:`SUPPORT_MARGIN` inside
    the convex hull of what it rests on (the patches where its parts sit on
    placed parts, and its parts' bottoms on the place table).  An SL block
    seated on another in an SL tower is one: it rests on the 30 mm cube of the
    one below, its centre of mass 3.75 mm beyond that cube's edge, and its
    lower layer leans on the lower block's upper layer.  Such a block tips
    about the edge by as much as the gap it is let go at allows (0.4 mm over
    its 30 mm lower layer: 0.8 deg), so it must be let go flush.
    """
    others = [part for bid, part in placed_parts(structure, placed) if bid != block_id]
    table_z = float(np.asarray(structure.scene.T_world_place, dtype=float)[2, 3])
    T_t = np.asarray(structure.world_pose(block_id), dtype=float)
    return leans_on_parts(structure.block(block_id).type, T_t, others, table_z)


def leans_on_parts(bt: Any, T_t: np.ndarray, others: list[Any], table_z: float) -> bool:
    """:func:`leans_on_side_faces` for a block of type ``bt`` at ``T_t`` (world) among the parts
    ``others`` (world) on a table at height ``table_z`` (m)."""
    from scipy.spatial import ConvexHull, QhullError

    held = [part.transformed(T_t) for part in bt.parts]
    pts: list[np.ndarray] = []
    for h in held:
        v = h.vertices
        bottom = v[np.abs(v[:, 2] - v[:, 2].min()) < 1e-6]
        if abs(float(v[:, 2].min()) - table_z) < 1e-3:
            pts.extend(bottom[:, :2])
    for part in others:
        for h in held:
            c = face_contact(h, part, tol=0.001)
            if c is not None and c.normal[2] < -0.9:
                pts.extend(np.asarray(c.points, dtype=float)[:, :2])
    com = (T_t[:3, :3] @ np.asarray(bt.com, dtype=float) + T_t[:3, 3])[:2]
    if len(pts) < 3:
        return True
    try:
        hull = ConvexHull(np.asarray(pts))
    except QhullError:  # the support is a line or a point
        return True
    return bool(np.any(hull.equations[:, :2] @ com + hull.equations[:, 2] > -SUPPORT_MARGIN))


def placing_options(
    structure: Structure, block_id: str, placed: dict[str, np.ndarray], grasp: Any = None, gripper: Any = None
) -> dict[str, Any]:
    """:class:`skills.placing.scripted.ScriptedPlacer` options for placing ``block_id`` among the ``placed`` blocks.

    The grasped width, a careful release opening (:func:`release_opening`) and
    a slow start of the retreat until the fingertips clear the block's top;
    the spec's approach direction; when placed blocks stand beside the
    target (within :data:`NEIGHBOUR_GAP` of its footprint, rising above its
    bottom), the block is aligned tightly (0.5 mm, turned 0.2 deg, tilted 0.6 deg) :data:`HOVER_MARGIN`
    above the tallest of them and moves in at most :data:`NEAR_SPEED`; where it
    must end up flush against side faces of placed blocks (that do not face
    each other), it comes down :data:`FLUSH_OFFSET` off each of them
    (:func:`flush_offset`), closes in to :data:`FLUSH_GAP` over the last 3 mm
    and is let go only within 0.5 mm of its target; a block that stands by
    leaning on those faces (:func:`leans_on_side_faces`) closes in all the way
    and is let go within :data:`LEAN_RELEASE_TOL` (and ``leans`` says so: the guarded controller then
    takes a firmer push for contact, :data:`skills.placing.guarded.LEAN_CONTACT_FORCE`).
    """
    others = [part for bid, part in placed_parts(structure, placed) if bid != block_id]
    table_z = float(np.asarray(structure.scene.T_world_place, dtype=float)[2, 3])
    return options_among(
        structure.block(block_id).type, np.asarray(structure.world_pose(block_id), dtype=float),
        approach_direction(structure, block_id), others, table_z, grasp=grasp, gripper=gripper,
    )  # fmt: skip


def release_options(bt: Any, T_t: np.ndarray, grasp: Any, gripper: Any = None) -> dict[str, Any]:
    """The grasp's part of :func:`options_among`: the grasped ``width``, a careful ``release_opening``
    (:func:`release_opening`) and ``retreat_clear``, where the opened fingers rising from a block of type
    ``bt`` at ``T_t`` (world) clear its top and may speed up."""
    top = float((bt.bbox_vertices() @ T_t[:3, :3].T + T_t[:3, 3])[:, 2].max())
    return {
        "width": float(grasp.width),
        "release_opening": release_opening(float(grasp.width), gripper),
        # The opened fingers rise slowly until their tips clear the block's top.
        "retreat_clear": top - float(T_t[2, 3]) + fingertip_depth() + RETREAT_CLEARANCE,
    }


def options_among(
    bt: Any,
    T_t: np.ndarray,
    approach: np.ndarray,
    others: list[Any],
    table_z: float,
    *,
    grasp: Any = None,
    gripper: Any = None,
) -> dict[str, Any]:
    """:func:`placing_options` for a block of type ``bt`` going to ``T_t`` (world) along the unit
    ``approach`` among the placed parts ``others`` (:class:`tamp.geometry.Convex`, world) on a table
    at height ``table_z`` (m); what the placing env gives its controllers for its target
    (:attr:`skills.placing.env.PlaceBlockEnv.task_options`).  ``{}`` for a block that goes straight
    down onto what it rests on, with nothing beside it (and no ``grasp``)."""
    opts: dict[str, Any] = release_options(bt, T_t, grasp, gripper) if grasp is not None else {}
    a = np.asarray(approach, dtype=float)
    corners = bt.bbox_vertices() @ T_t[:3, :3].T + T_t[:3, 3]
    lo, hi = corners.min(axis=0), corners.max(axis=0)
    held = [part.transformed(T_t) for part in bt.parts]
    top = -np.inf
    flush: list[np.ndarray] = []
    for part in others:
        plo, phi = part.aabb()
        beside = np.all(plo[:2] < hi[:2] + NEIGHBOUR_GAP) and np.all(phi[:2] > lo[:2] - NEIGHBOUR_GAP)
        if beside and phi[2] > lo[2] + 1e-3:
            top = max(top, float(phi[2]))
            for h in held:
                c = face_contact(h, part, tol=0.001)
                if c is not None and abs(c.normal[2]) < 0.1:
                    flush.append(np.asarray(c.normal, dtype=float))
    if a[2] > -0.999:
        opts["approach"] = tuple(float(x) for x in a)
        opts["approach_height"] = LATERAL_APPROACH
    if np.isfinite(top):
        opts.update(align_tol=0.0005, align_ramp=0.001, align_rot_tol=0.003, align_tilt_tol=0.01,
                    align_rot_ramp=0.005, near_speed=NEAR_SPEED)  # fmt: skip
        if "approach" not in opts:
            opts["approach_height"] = max(0.02, top - lo[2] + HOVER_MARGIN)
        opts["near_height"] = opts["approach_height"]
    offset = flush_offset(flush) if flush else None
    if offset is not None:
        opts["offset"] = tuple(float(x) for x in offset)
        # What is kept at the end scales with it: FLUSH_GAP off the nearest faces.
        opts["offset_kept"] = FLUSH_GAP * float(np.linalg.norm(offset)) / FLUSH_OFFSET
        opts["release_tol"] = 0.0005
        if leans_on_parts(bt, T_t, others, table_z):
            # It stands by leaning on those faces: let go against them, not off them.
            opts["offset_kept"] = 0.0
            opts["release_tol"] = LEAN_RELEASE_TOL
            opts["leans"] = True
    return opts
