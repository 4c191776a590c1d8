"""Stable resting poses of a block on a flat table, from its shape alone.

A block put down on a table rests on a face of its convex hull.  The rest is
*stable* when the centre of mass projects onto that face at least
:data:`STABILITY_MARGIN` inside its edges (tipping needs the centre of mass
to pass over an edge).  :func:`stable_rests` finds every such face: coplanar
hull triangles are merged into one face, the centre of mass is projected onto
its plane, and its distance to the face's polygon edges is the margin.

A rest is named by the outward normal of the face the block stands on, in
the block frame (``down``): ``(0, 0, -1)`` is a brick lying flat as it was
modelled.  The rotation of a rest (:attr:`Rest.R`) takes ``down`` to world
``-z``; any turn about the world z axis keeps the same rest.

Frames: block frame (the block type's), world z up.  Units: metres, degrees.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.spatial import ConvexHull
from scipy.spatial.transform import Rotation

from tamp.blocks import BlockType

STABILITY_MARGIN = 0.002
"""Least distance (m) of the projected centre of mass from the edges of the face a stable rest stands on."""
SAME_REST_DEG = 1.0
"""Two down directions closer than this (deg) are the same rest."""


@dataclass(frozen=True)
class Rest:
    """A stable resting pose: ``down`` (block frame unit normal of the face it stands on), ``margin`` (m,
    the centre of mass from the face's nearest edge), ``height`` (m, the centre of mass above the table),
    ``area`` (m^2, of the face)."""

    down: tuple[float, float, float]
    margin: float
    height: float
    area: float

    @property
    def R(self) -> np.ndarray:
        """World-from-block rotation (3x3) of this rest with its canonical yaw: ``down`` to world -z."""
        return rotation_taking(np.asarray(self.down), np.array([0.0, 0.0, -1.0]))

    @property
    def rpy_deg(self) -> tuple[float, float, float]:
        """:attr:`R` as roll, pitch, yaw (deg, extrinsic x-y-z, as specs write rotations), rounded."""
        with warnings.catch_warnings():  # a rest about a vertical axis has no unique roll/yaw split
            warnings.simplefilter("ignore", UserWarning)
            r = Rotation.from_matrix(self.R).as_euler("xyz", degrees=True)
        return tuple(float(round(v, 3)) + 0.0 for v in r)  # type: ignore[return-value]

    def name(self) -> str:
        """The down face as text, e.g. ``"-z"`` for an axis face, else the normal's components."""
        d = np.asarray(self.down)
        k = int(np.argmax(np.abs(d)))
        if abs(abs(d[k]) - 1.0) < 1e-6:
            return ("+" if d[k] > 0 else "-") + "xyz"[k]
        return "(" + ", ".join(f"{v:.3f}" for v in d) + ")"

    def matches(self, down: np.ndarray) -> bool:
        """Whether a down direction (block frame) is this rest's."""
        return angle_deg(np.asarray(self.down), down) < SAME_REST_DEG


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Angle (deg) between two vectors."""
    c = float(np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b)))
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def rotation_taking(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation (3x3) taking unit vector ``a`` to unit vector ``b`` (half a turn about an axis
    normal to ``a`` when they are opposite)."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    v = np.cross(a, b)
    c = float(np.dot(a, b))
    if c < -1.0 + 1e-9:
        axis = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(axis) < 1e-6:
            axis = np.cross(a, [0.0, 1.0, 0.0])
        return np.asarray(Rotation.from_rotvec(math.pi * axis / np.linalg.norm(axis)).as_matrix(), dtype=float)
    K = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return np.asarray(np.eye(3) + K + K @ K / (1.0 + c), dtype=float)


def down_of(R_world_block: np.ndarray) -> np.ndarray:
    """The block-frame direction that points down (world -z) in orientation ``R_world_block``."""
    return np.asarray(np.asarray(R_world_block, dtype=float).T @ np.array([0.0, 0.0, -1.0]), dtype=float)


def rest_of(block_type: BlockType, R_world_block: np.ndarray) -> Rest | None:
    """The stable rest an orientation stands the block in, or ``None`` when it stands on no stable face."""
    d = down_of(R_world_block)
    return next((r for r in stable_rests(block_type) if r.matches(d)), None)


def stable_rests(block_type: BlockType) -> tuple[Rest, ...]:
    """Every stable rest of a block type, the most stable (largest margin) first."""
    return _stable_rests(block_type)


@lru_cache(maxsize=128)
def _stable_rests(block_type: BlockType) -> tuple[Rest, ...]:
    pts = np.vstack([np.asarray(p.vertices, dtype=float) for p in block_type.parts])
    hull = ConvexHull(pts)
    com = np.asarray(block_type.com, dtype=float)
    faces: list[tuple[np.ndarray, float]] = []
    for eq in hull.equations:  # n . x + d <= 0 inside; n outward, unit
        n, d = eq[:3], float(eq[3])
        if not any(angle_deg(n, m) < 0.01 and abs(d - e) < 1e-9 for m, e in faces):
            faces.append((n, d))
    scale = float(np.max(np.ptp(pts, axis=0)))
    out: list[Rest] = []
    for n, d in faces:
        on = pts[np.abs(pts @ n + d) < 1e-7 * max(1.0, scale)]
        # The face's polygon in 2-D coordinates on its plane.
        u = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
        u /= np.linalg.norm(u)
        v = np.cross(n, u)
        xy = np.column_stack([on @ u, on @ v])
        try:
            poly = ConvexHull(xy)
        except Exception:  # noqa: BLE001 - a degenerate (sliver) face: no rest on it
            continue
        c = np.array([com @ u, com @ v])
        # Equations of the 2-D hull: a . p + b <= 0 inside; the margin is the least distance inside.
        margin = float(-np.max(poly.equations[:, :2] @ c + poly.equations[:, 2]))
        if margin < STABILITY_MARGIN:
            continue
        height = float(-(com @ n + d))
        out.append(Rest(tuple(float(x) + 0.0 for x in n), margin, height, float(poly.volume)))  # type: ignore[arg-type]
    out.sort(key=lambda r: (-round(r.margin, 6), r.height, r.down))
    return tuple(out)
