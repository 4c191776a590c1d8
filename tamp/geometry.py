"""Exact geometry of convex parts: rotations, overlap, contact patches, sweeps.

Everything here is plain numpy and knows nothing about PyBullet or YAML.  A
block is a union of convex parts (boxes, or convex hulls for meshes); two
blocks overlap, touch or are swept through by testing their parts pairwise
with the separating-axis theorem (SAT), which is exact for convex polyhedra:
the smallest overlap over the candidate axes (face normals of both parts and
cross products of their edge directions) is the penetration depth.

Units: metres and radians unless a name ends in ``_deg``.  Poses are 4x4
homogeneous matrices; ``T_a_b`` maps coordinates in frame ``b`` to frame ``a``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TypeAlias, cast

import numpy as np

Vec3 = tuple[float, float, float]

Vector: TypeAlias = "Sequence[float] | np.ndarray"
"""A vector of floats (a joint configuration, a point): a sequence or a NumPy array."""

Vectors: TypeAlias = "Sequence[Vector] | np.ndarray"
"""A sequence of vectors (a path): a sequence of vectors or a 2-D NumPy array."""

OVERLAP_TOL = 2.5e-4
"""Penetration (m) above which two parts count as overlapping."""

CONTACT_TOL = 5e-4
"""Gap (m) below which two faces count as touching."""

MIN_CONTACT_AREA = 1e-6
"""Smallest face-contact patch (m^2) that counts as a contact that can carry load."""

_AXIS_EPS = 1e-9


def rotation_from_rpy_deg(rpy_deg: Vector) -> np.ndarray:
    """Rotation matrix of roll, pitch, yaw in degrees, extrinsic x-y-z.

    Extrinsic x-y-z means: rotate about the fixed x axis by roll, then the
    fixed y axis by pitch, then the fixed z axis by yaw, so
    ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (the convention of PyBullet's
    ``getQuaternionFromEuler``).
    """
    r, p, y = (math.radians(float(a)) for a in rpy_deg)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    Ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    Rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    return cast("np.ndarray", Rz @ Ry @ Rx)


def pose_matrix(position: Vector, rpy_deg: Vector = (0.0, 0.0, 0.0)) -> np.ndarray:
    """4x4 pose from a position (m) and roll, pitch, yaw (degrees, extrinsic x-y-z)."""
    T = np.eye(4)
    T[:3, :3] = rotation_from_rpy_deg(rpy_deg)
    T[:3, 3] = np.asarray(position, dtype=float)
    return T


def quat_xyzw_from_matrix(R: np.ndarray) -> tuple[float, float, float, float]:
    """Unit quaternion (x, y, z, w), w >= 0, of a 3x3 rotation matrix."""
    R = np.asarray(R, dtype=float)
    tr = float(np.trace(R))
    if tr > 0.0:
        s = math.sqrt(tr + 1.0) * 2.0
        w, x, y, z = 0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2]) * 2.0
        w, x, y, z = (R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s
    elif R[1, 1] > R[2, 2]:
        s = math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2]) * 2.0
        w, x, y, z = (R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s
    else:
        s = math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1]) * 2.0
        w, x, y, z = (R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s
    q = np.array([x, y, z, w])
    q /= np.linalg.norm(q)
    if q[3] < 0.0:
        q = -q
    return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))


def matrix_from_quat_xyzw(q: Vector) -> np.ndarray:
    """3x3 rotation matrix of a quaternion (x, y, z, w); need not be normalised."""
    x, y, z, w = (float(v) for v in q)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def rotation_angle(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Angle (rad) of the rotation that takes ``R_a`` to ``R_b``."""
    Rr = np.asarray(R_a).T @ np.asarray(R_b)
    c = max(-1.0, min(1.0, (float(np.trace(Rr)) - 1.0) / 2.0))
    s = 0.5 * float(np.linalg.norm([Rr[2, 1] - Rr[1, 2], Rr[0, 2] - Rr[2, 0], Rr[1, 0] - Rr[0, 1]]))
    return math.atan2(s, c)


def _unit_rows(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, dtype=float).reshape(-1, 3)
    n = np.linalg.norm(v, axis=1)
    keep = n > _AXIS_EPS
    return cast("np.ndarray", v[keep] / n[keep, None])


def _dedupe_directions(v: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """Drop directions parallel (or antiparallel) to an earlier one; unit rows, first ones kept.

    Two unit directions ``d``, ``o`` are parallel when ``||d . o| - 1| <= tol``
    (dimensionless).  O(n log n): rows are given one sign (largest component
    positive) and rounded to a grid much finer than ``tol`` allows, so equal
    directions collapse in ``np.unique``; a k-d tree then finds the remaining
    parallel pairs among the first row of each cell, and each is dropped if a
    kept earlier one is parallel to it.  This is the pairwise rule exactly,
    except for directions that chain within a few ``tol`` of each other.
    """
    from scipy.spatial import cKDTree  # scipy ships with trimesh's dependencies

    u = _unit_rows(v)
    if len(u) < 2:
        return u.reshape(-1, 3)
    big = np.argmax(np.abs(u), axis=1)
    c = u * np.sign(u[np.arange(len(u)), big])[:, None]
    r = math.sqrt(2.0 * tol)  # |d - o| <= r  <=>  d . o >= 1 - tol, for unit d, o
    cell = r / 4.0  # a cell's diagonal is 0.43 r: rows in one cell are parallel
    _, first = np.unique(np.round(c / cell), axis=0, return_index=True)
    reps = np.sort(first)  # the first row of each cell, in input order
    m = len(reps)
    cr = c[reps]
    # Both signs: rows with two near-equal largest components may get opposite signs.
    pairs = cKDTree(np.vstack([cr, -cr])).query_pairs(r * (1.0 + 1e-6) + 1e-15, output_type="ndarray")
    a, b = pairs[:, 0] % m, pairs[:, 1] % m
    a, b = np.minimum(a, b), np.maximum(a, b)
    same = (a != b) & (np.abs(np.abs(np.einsum("ij,ij->i", cr[a], cr[b])) - 1.0) <= tol)
    a, b = a[same], b[same]
    keep = np.ones(m, dtype=bool)
    if len(a):
        order = np.lexsort((a, b))
        a, b = a[order], b[order]
        starts = np.flatnonzero(np.r_[True, b[1:] != b[:-1]])
        for lo, hi in zip(starts, np.r_[starts[1:], len(b)], strict=False):
            later = b[lo]
            if keep[a[lo:hi]].any():
                keep[later] = False
    return u[reps[keep]].reshape(-1, 3)


@dataclass(frozen=True, eq=False)
class Convex:
    """A convex polyhedron given by its vertices and the directions SAT needs.

    ``normals`` are the face normals and ``edges`` the edge directions (unit
    rows; their sign does not matter).  Frame: whatever frame the vertices are
    in; :meth:`transformed` moves the part to another frame.
    """

    vertices: np.ndarray
    normals: np.ndarray
    edges: np.ndarray

    @staticmethod
    def box(center: Vector, half_extents: Vector) -> Convex:
        """Axis-aligned box with the given centre and half extents (m)."""
        c = np.asarray(center, dtype=float)
        h = np.asarray(half_extents, dtype=float)
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
        return Convex(c + signs * h, np.eye(3), np.eye(3))

    @staticmethod
    def hull(points: np.ndarray) -> Convex:
        """Convex hull of a point cloud (at least 4 points, not coplanar)."""
        from scipy.spatial import ConvexHull  # scipy ships with trimesh's dependencies

        pts = np.asarray(points, dtype=float).reshape(-1, 3)
        hull = ConvexHull(pts)
        verts = pts[hull.vertices]
        normals = _dedupe_directions(hull.equations[:, :3])
        edge_dirs = []
        for simplex in hull.simplices:
            a, b, c = pts[simplex]
            edge_dirs.extend([b - a, c - b, a - c])
        # Triangulation adds diagonals across flat faces; they lie in a face
        # plane and only add redundant (still valid) axes, so keep them.
        return Convex(verts, normals, _dedupe_directions(np.array(edge_dirs)))

    def transformed(self, T: np.ndarray) -> Convex:
        """The same part expressed in another frame (``T`` maps old to new)."""
        R, t = T[:3, :3], T[:3, 3]
        return Convex(self.vertices @ R.T + t, self.normals @ R.T, self.edges @ R.T)

    def swept(self, v: Vector) -> Convex:
        """Volume covered when the part moves straight by the vector ``v`` (m).

        The Minkowski sum of a convex polyhedron and a segment is convex; its
        faces are the part's faces and the planes spanned by an edge and ``v``,
        its edges the part's edges and ``v``.
        """
        v = np.asarray(v, dtype=float)
        if float(np.linalg.norm(v)) < _AXIS_EPS:
            return self
        verts = np.vstack([self.vertices, self.vertices + v])
        normals = _dedupe_directions(np.vstack([self.normals, np.cross(self.edges, v)]))
        edges = _dedupe_directions(np.vstack([self.edges, v[None, :]]))
        return Convex(verts, normals, edges)

    def aabb(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounds (min corner, max corner)."""
        return self.vertices.min(axis=0), self.vertices.max(axis=0)


def _axes(a: Convex, b: Convex) -> np.ndarray:
    cross = np.cross(a.edges[:, None, :], b.edges[None, :, :]).reshape(-1, 3)
    return np.vstack([a.normals, b.normals, _unit_rows(cross)])


def depth(a: Convex, b: Convex) -> tuple[float, np.ndarray]:
    """Signed overlap of two convex parts and its axis.

    Returns ``(d, n)``: ``d > 0`` is the penetration depth (m), the shortest
    translation that separates the parts; ``d <= 0`` means separated, by at
    least ``-d`` along ``n``.  ``n`` is a unit axis pointing from ``a`` to ``b``.
    """
    axes = _axes(a, b)
    pa = axes @ a.vertices.T
    pb = axes @ b.vertices.T
    amin, amax = pa.min(axis=1), pa.max(axis=1)
    bmin, bmax = pb.min(axis=1), pb.max(axis=1)
    up = amax - bmin  # overlap if b lies on the + side of a
    down = bmax - amin  # overlap if b lies on the - side of a
    overlap = np.minimum(up, down)
    i = int(np.argmin(overlap))
    n = axes[i] if up[i] <= down[i] else -axes[i]
    return float(overlap[i]), n


@dataclass(frozen=True)
class Contact:
    """A face contact between two parts: the plane normal and the patch.

    ``normal`` points from the first part to the second (world frame when the
    parts are); ``area`` is the area (m^2) of the touching patch; ``points`` its
    polygon's corners (m); ``gap`` the signed distance across the plane (m,
    negative for a slight overlap).
    """

    normal: Vec3
    area: float
    points: tuple[Vec3, ...]
    gap: float


def _cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    # np.cross is slow for single 3-vectors, and this runs for every contact.
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _plane_basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    helper = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = _cross3(n, helper)
    u /= float(np.sqrt(u @ u))
    return u, _cross3(n, u)


def _hull_2d(pts: np.ndarray) -> np.ndarray:
    """Counter-clockwise convex hull of 2D points (monotone chain)."""
    uniq = sorted({(round(float(x), 12), round(float(y), 12)) for x, y in pts})
    if len(uniq) < 3:
        return np.array(uniq, dtype=float).reshape(-1, 2)

    def cross(o: tuple[float, float], a: tuple[float, float], b: tuple[float, float]) -> float:
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list[tuple[float, float]] = []
    for p in uniq:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 1e-15:
            lower.pop()
        lower.append(p)
    upper: list[tuple[float, float]] = []
    for p in reversed(uniq):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 1e-15:
            upper.pop()
        upper.append(p)
    return np.array(lower[:-1] + upper[:-1], dtype=float)


def _clip(subject: np.ndarray, clipper: np.ndarray) -> np.ndarray:
    """Intersection of two convex CCW polygons (Sutherland-Hodgman)."""
    out = [tuple(p) for p in subject]
    m = len(clipper)
    for i in range(m):
        if not out:
            break
        a, b = clipper[i], clipper[(i + 1) % m]
        edge = b - a

        def inside(p: tuple[float, float], a: np.ndarray = a, edge: np.ndarray = edge) -> bool:
            return cast("bool", edge[0] * (p[1] - a[1]) - edge[1] * (p[0] - a[0]) >= -1e-15)

        def cut(p: tuple[float, float], q: tuple[float, float], a: np.ndarray = a, edge: np.ndarray = edge) -> tuple:
            dp = (q[0] - p[0], q[1] - p[1])
            den = edge[0] * dp[1] - edge[1] * dp[0]
            t = (edge[0] * (a[1] - p[1]) - edge[1] * (a[0] - p[0])) / den if abs(den) > 1e-18 else 0.0
            return (p[0] + t * dp[0], p[1] + t * dp[1])

        src, out = out, []
        for j, p in enumerate(src):
            q = src[(j + 1) % len(src)]
            if inside(q):
                if not inside(p):
                    out.append(cut(p, q))
                out.append(q)
            elif inside(p):
                out.append(cut(p, q))
    return np.array(out, dtype=float).reshape(-1, 2)


def _area(poly: np.ndarray) -> float:
    if len(poly) < 3:
        return 0.0
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def _patch(a: Convex, b: Convex, n: np.ndarray, tol: float) -> Contact | None:
    """Touching patch across the plane normal to ``n`` (from ``a`` to ``b``)."""
    pa = a.vertices @ n
    pb = b.vertices @ n
    top_a, bot_b = float(pa.max()), float(pb.min())
    fa = a.vertices[pa >= top_a - tol]
    fb = b.vertices[pb <= bot_b + tol]
    if len(fa) < 3 or len(fb) < 3:
        return None
    u, w = _plane_basis(n)
    ha = _hull_2d(np.c_[fa @ u, fa @ w])
    hb = _hull_2d(np.c_[fb @ u, fb @ w])
    if len(ha) < 3 or len(hb) < 3:
        return None
    poly = _clip(ha, hb)
    area = _area(poly)
    if area < MIN_CONTACT_AREA:
        return None
    mid = 0.5 * (top_a + bot_b)
    pts = tuple(tuple(float(c) for c in (p[0] * u + p[1] * w + mid * n)) for p in poly)
    return Contact(tuple(float(c) for c in n), area, pts, bot_b - top_a)  # type: ignore[arg-type]


def face_contact(a: Convex, b: Convex, *, tol: float = CONTACT_TOL) -> Contact | None:
    """The face contact between two parts that touch, or ``None``.

    Parts touch when they are neither separated nor overlapping by more than
    ``tol`` (m).  Edge and point contacts (a patch under
    :data:`MIN_CONTACT_AREA`) give ``None``: they carry no load reliably.
    """
    amin, amax = a.aabb()
    bmin, bmax = b.aabb()
    if np.any(amin > bmax + tol) or np.any(bmin > amax + tol):
        return None
    axes = _axes(a, b)
    pa = axes @ a.vertices.T
    pb = axes @ b.vertices.T
    up = pa.max(axis=1) - pb.min(axis=1)
    down = pb.max(axis=1) - pa.min(axis=1)
    overlap = np.minimum(up, down)
    if float(overlap.min()) < -tol:
        return None
    best: Contact | None = None
    n_faces = len(a.normals) + len(b.normals)
    tried: list[np.ndarray] = []
    for i in np.flatnonzero(np.abs(overlap[:n_faces]) <= tol):
        n = axes[i] if up[i] <= down[i] else -axes[i]
        if any(float(n @ t) > 1.0 - 1e-9 for t in tried):
            continue  # the same plane seen from the other part's face
        tried.append(n)
        c = _patch(a, b, n, tol)
        if c is not None and (best is None or c.area > best.area):
            best = c
    return best


def parts_overlap(parts_a: Sequence[Convex], parts_b: Sequence[Convex]) -> float:
    """Largest penetration depth (m) between any part of ``a`` and any of ``b``; 0 if none."""
    worst = 0.0
    for pa in parts_a:
        amin, amax = pa.aabb()
        for pb in parts_b:
            bmin, bmax = pb.aabb()
            if np.any(amin >= bmax) or np.any(bmin >= amax):
                continue
            d, _ = depth(pa, pb)
            worst = max(worst, d)
    return worst


def union_aabb(parts: Sequence[Convex]) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned bounds of several parts."""
    lo = np.min([p.aabb()[0] for p in parts], axis=0)
    hi = np.max([p.aabb()[1] for p in parts], axis=0)
    return lo, hi
