"""Block types: geometry, mass, and their PyBullet bodies.

A block's frame has its origin at the centre of the block's axis-aligned
bounding box, with axes along the box.  Geometry is a union of boxes (built
from a box size or a voxel set) or of convex hulls (from a mesh, decomposed
into convex parts).  Units: metres, kilograms.

The factories (:func:`box_type`, :func:`voxel_type`, :func:`mesh_type`) raise
``ValueError`` with a message a person can act on; the spec loader adds the
file and the field and raises it as a ``SpecError``.
"""

from __future__ import annotations

import contextlib
import hashlib
import itertools
import os
import tempfile
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, cast

import numpy as np

from tamp.geometry import Convex, Vec3, matrix_from_quat_xyzw, quat_xyzw_from_matrix
from tamp.isolate import IsolatedFailure, run_isolated

if TYPE_CHECKING:
    import trimesh

WOOD_DENSITY = 600.0
"""Density (kg/m^3) used for a type's mass when it sets none (softwood, about 600)."""

HULL_MARGIN = 1e-4
"""Collision margin (m) of convex-hull (mesh) shapes in PyBullet; boxes need none."""

MAX_MESH_FACES = 20_000
"""Most triangles a mesh block type may have (more makes the convex split and SAT slow)."""

MAX_PARTS = 16
"""Most boxes or convex parts of one block type: PyBullet keeps at most 16 child shapes in one
compound collision shape (``createCollisionShapeArray``) and silently drops the rest."""
MAX_MESH_BYTES = 64 * 1024 * 1024
"""Largest mesh file read (bytes); :data:`MAX_MESH_FACES` triangles need far less."""

MESH_TIMEOUT_S = 120.0
"""Longest the convex split and the trial PyBullet body of one mesh block type may take (s)."""

_SIMPLIFY = "simplify it (e.g. decimate it in Blender or MeshLab)"

Box = tuple[Vec3, Vec3]
"""(centre, half extents) of a box in the block frame (m)."""


def _vec(v: Sequence[float] | np.ndarray) -> Vec3:
    return (float(v[0]), float(v[1]), float(v[2]))


@dataclass(frozen=True)
class BlockType:
    """The shape and mass of a kind of block.

    ``boxes``: (centre, half extents) of each box, block frame (m); empty for
    a mesh type, whose shape is ``hulls`` (vertex lists of convex parts,
    block frame).  ``mass`` (kg), ``volume`` (m^3), ``com``: centre of mass in
    the block frame (m), ``inertia``: inertia tensor about the centre of mass
    in block axes (kg m^2).  ``source`` says where the type was defined.
    """

    name: str
    boxes: tuple[Box, ...]
    mass: float
    volume: float
    com: Vec3
    inertia: tuple[Vec3, Vec3, Vec3]
    hulls: tuple[tuple[Vec3, ...], ...] = ()
    source: str = "built-in"

    @cached_property
    def parts(self) -> tuple[Convex, ...]:
        """The convex parts of the shape in the block frame (derived, not cached across types)."""
        boxes = tuple(Convex.box(c, h) for c, h in self.boxes)
        return boxes + tuple(Convex.hull(np.array(h)) for h in self.hulls)

    @cached_property
    def hull_objs(self) -> tuple[str, ...]:
        """OBJ text of each convex hull part (made once per type, written for each body)."""
        return tuple(_hull_obj_text(np.array(h)) for h in self.hulls)

    @property
    def extents(self) -> Vec3:
        """Size (m) of the bounding box along the block's x, y, z axes."""
        lo, hi = self._bounds()
        return _vec(hi - lo)

    def _bounds(self) -> tuple[np.ndarray, np.ndarray]:
        pts = [np.array(c) + s * np.array(h) for c, h in self.boxes for s in (-1.0, 1.0)]
        pts += [np.array(v) for hull in self.hulls for v in hull]
        arr = np.array(pts)
        return arr.min(axis=0), arr.max(axis=0)

    def bbox_vertices(self) -> np.ndarray:
        """The 8 corners (8x3, m) of the bounding box in the block frame."""
        lo, hi = self._bounds()
        return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])

    def create_body(
        self,
        client: int,
        position: Sequence[float] | np.ndarray,
        orientation_xyzw: Sequence[float] | np.ndarray,
        *,
        fixed: bool = False,
        rgba: Sequence[float] | None = None,
    ) -> int:
        """Make a PyBullet multibody of this block and return its body id.

        ``position`` and ``orientation_xyzw`` are the pose of the *block frame*
        in the client's world frame.  Boxes become one compound box collision
        shape (exact and fast), mesh parts convex-hull shapes.  The body's
        centre of mass and inertia are this type's (``fixed`` makes it static,
        mass 0).

        PyBullet reports and resets a base by its centre-of-mass frame, which
        differs from the block frame when ``com`` is not the bbox centre (the
        ``sl`` block): use :func:`get_block_pose` and :func:`set_block_pose`
        rather than ``getBasePositionAndOrientation``.
        """
        import pybullet as pb

        colour = list(rgba) if rgba is not None else [0.76, 0.6, 0.42, 1.0]
        with _shape_arrays(self, client, colour) as (col, vis):
            body = pb.createMultiBody(
                baseMass=0.0 if fixed else self.mass,
                baseCollisionShapeIndex=col,
                baseVisualShapeIndex=vis,
                basePosition=list(position),
                baseOrientation=list(orientation_xyzw),
                baseInertialFramePosition=list(self.com),
                physicsClientId=client,
            )
        if self.hulls:
            # Bullet pads convex hulls by a 1 mm margin by default: blocks
            # would rest that high on their neighbours.
            pb.changeDynamics(body, -1, collisionMargin=HULL_MARGIN, physicsClientId=client)
        if not fixed:
            # PyBullet would take the inertia of the compound's bounding box.
            diag = [self.inertia[i][i] for i in range(3)]
            pb.changeDynamics(body, -1, localInertiaDiagonal=diag, physicsClientId=client)
        return cast("int", body)


@contextlib.contextmanager
def _shape_arrays(bt: BlockType, client: int, rgba: list[float]) -> Iterator[tuple[int, int]]:
    import pybullet as pb

    n_box = len(bt.boxes)
    with tempfile.TemporaryDirectory(prefix="tamp_hull_") as tmp:
        files = []
        for i in range(len(bt.hulls)):
            f = Path(tmp) / f"part{i}.obj"
            f.write_text(bt.hull_objs[i])
            files.append(str(f))
        types = [pb.GEOM_BOX] * n_box + [pb.GEOM_MESH] * len(files)
        half = [list(h) for _, h in bt.boxes] + [[0.0, 0.0, 0.0]] * len(files)
        names = [""] * n_box + files
        frames = [list(c) for c, _ in bt.boxes] + [[0.0, 0.0, 0.0]] * len(files)
        scales = [[1.0, 1.0, 1.0]] * len(types)
        col = pb.createCollisionShapeArray(
            shapeTypes=types,
            halfExtents=half,
            fileNames=names,
            meshScales=scales,
            collisionFramePositions=frames,
            physicsClientId=client,
        )
        vis = pb.createVisualShapeArray(
            shapeTypes=types,
            halfExtents=half,
            fileNames=names,
            meshScales=scales,
            rgbaColors=[rgba] * len(types),
            visualFramePositions=frames,
            physicsClientId=client,
        )
        yield col, vis


def _hull_obj_text(points: np.ndarray) -> str:
    """An OBJ of the convex hull of ``points`` (m), its faces wound outwards (so the visual mesh renders)."""
    from scipy.spatial import ConvexHull

    hull = ConvexHull(points)
    tri = np.array(hull.simplices)
    a, b, c = points[tri[:, 0]], points[tri[:, 1]], points[tri[:, 2]]
    inward = np.einsum("ij,ij->i", np.cross(b - a, c - a), a - points.mean(axis=0)) < 0
    tri[inward] = tri[inward][:, [0, 2, 1]]
    lines = [f"v {x:.9f} {y:.9f} {z:.9f}" for x, y, z in points]
    lines += [f"f {i + 1} {j + 1} {k + 1}" for i, j, k in tri]
    return "\n".join(lines) + "\n"


def get_block_pose(client: int, body: int) -> tuple[Vec3, tuple[float, float, float, float]]:
    """Pose (position m, quaternion xyzw) of a block body's block frame, world frame."""
    import pybullet as pb

    pos, orn = pb.getBasePositionAndOrientation(body, physicsClientId=client)
    info = pb.getDynamicsInfo(body, -1, physicsClientId=client)
    T_w_com = _T(pos, orn)
    T_b_com = _T(info[3], info[4])
    T = T_w_com @ np.linalg.inv(T_b_com)
    return _vec(T[:3, 3]), quat_xyzw_from_matrix(T[:3, :3])


def set_block_pose(client: int, body: int, position: Sequence[float], orientation_xyzw: Sequence[float]) -> None:
    """Move a block body so that its block frame has the given world pose."""
    import pybullet as pb

    info = pb.getDynamicsInfo(body, -1, physicsClientId=client)
    T = _T(position, orientation_xyzw) @ _T(info[3], info[4])
    pb.resetBasePositionAndOrientation(
        body, list(T[:3, 3]), list(quat_xyzw_from_matrix(T[:3, :3])), physicsClientId=client
    )


def _T(pos: Sequence[float], orn: Sequence[float]) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = matrix_from_quat_xyzw(orn)
    T[:3, 3] = np.asarray(pos, dtype=float)
    return T


def _mass_of(volume: float, mass: float | None, density: float) -> float:
    if mass is not None:
        if not mass > 0:
            raise ValueError(f"mass must be positive, got {mass}")
        return float(mass)
    if not density > 0:
        raise ValueError(f"density must be positive, got {density}")
    return density * volume


def _boxes_mass_properties(boxes: Sequence[Box], mass: float) -> tuple[Vec3, tuple[Vec3, Vec3, Vec3]]:
    """Centre of mass and inertia about it of disjoint boxes of uniform density."""
    c = np.array([b[0] for b in boxes])
    h = np.array([b[1] for b in boxes])
    vols = np.prod(2.0 * h, axis=1)
    m = mass * vols / vols.sum()
    com = (m[:, None] * c).sum(axis=0) / mass
    inertia = np.zeros((3, 3))
    for mi, ci, hi in zip(m, c, h, strict=True):
        s = (2.0 * hi) ** 2
        own = np.diag([s[1] + s[2], s[0] + s[2], s[0] + s[1]]) * mi / 12.0
        d = ci - com
        inertia += own + mi * (float(d @ d) * np.eye(3) - np.outer(d, d))
    return _vec(com), (_vec(inertia[0]), _vec(inertia[1]), _vec(inertia[2]))


def box_type(
    name: str,
    size: Sequence[float],
    *,
    mass: float | None = None,
    density: float = WOOD_DENSITY,
    source: str = "built-in",
) -> BlockType:
    """A solid box of ``size`` (x, y, z, m) centred on the block frame."""
    s = np.asarray(size, dtype=float)
    if s.shape != (3,) or not np.all(np.isfinite(s)) or np.any(s <= 0):
        raise ValueError(f"box size must be 3 positive lengths in metres, got {list(size)}")
    boxes = (((0.0, 0.0, 0.0), _vec(s / 2.0)),)
    volume = float(np.prod(s))
    m = _mass_of(volume, mass, density)
    com, inertia = _boxes_mass_properties(boxes, m)
    return BlockType(name, boxes, m, volume, com, inertia, source=source)


def merge_voxels(
    voxels: Iterable[Sequence[int]], order: tuple[int, int, int] = (0, 1, 2)
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Cover a voxel set exactly with few disjoint boxes.

    Greedy: from the lowest remaining voxel (compared along ``order``
    reversed), grow a run along axis ``order[0]``, then rows along
    ``order[1]``, then layers along ``order[2]`` (default x, y, z).
    Returns (lower corner, upper corner) in voxel units, upper exclusive.
    """
    left = {tuple(int(c) for c in v) for v in voxels}
    out = []
    while left:
        lo = np.array(min(left, key=lambda v: tuple(v[a] for a in reversed(order))), dtype=int)
        hi = lo + 1
        for k, axis in enumerate(order):
            grown = order[:k]  # axes already at full extent; the others stay one voxel thick

            def layer_full(
                i: int,
                axis: int = axis,
                grown: tuple[int, ...] = grown,
                lo: np.ndarray = lo,
                hi: np.ndarray = hi,  # the same array the loop below grows in place
            ) -> bool:
                ranges = [range(lo[a], hi[a]) if a in grown else range(lo[a], lo[a] + 1) for a in range(3)]
                ranges[axis] = range(i, i + 1)
                return all(c in left for c in itertools.product(*ranges))

            while layer_full(hi[axis]):
                hi[axis] += 1
        for c in itertools.product(*(range(lo[a], hi[a]) for a in range(3))):
            left.discard(c)
        out.append((lo.astype(float), hi.astype(float)))
    return out


def _connected(cells: set[tuple[int, int, int]]) -> bool:
    start = next(iter(cells))
    seen = {start}
    todo = [start]
    while todo:
        x, y, z = todo.pop()
        for d in ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)):
            n = (x + d[0], y + d[1], z + d[2])
            if n in cells and n not in seen:
                seen.add(n)
                todo.append(n)
    return len(seen) == len(cells)


def voxel_type(
    name: str,
    voxels: Sequence[Sequence[int]],
    unit: float,
    *,
    mass: float | None = None,
    density: float = WOOD_DENSITY,
    source: str = "built-in",
) -> BlockType:
    """A block made of unit cubes (edge ``unit``, m) at integer ``voxels`` (x, y, z).

    The cubes must be face-connected and distinct.  The block frame is moved
    to the centre of their bounding box.
    """
    if not unit > 0 or not np.isfinite(unit):
        raise ValueError(f"unit must be a positive length in metres, got {unit}")
    cells = [tuple(v) for v in voxels]
    if not cells:
        raise ValueError("voxels is empty; give at least one [x, y, z] cell")
    dupes = sorted({c for c in cells if cells.count(c) > 1})
    if dupes:
        raise ValueError(f"voxel {list(dupes[0])} is listed twice")
    cellset = {(int(a), int(b), int(c)) for a, b, c in cells}
    if not _connected(cellset):
        raise ValueError("voxels are not face-connected; a block must be one piece")
    arr = np.array(sorted(cellset), dtype=float)
    centre = (arr.min(axis=0) + arr.max(axis=0) + 1.0) / 2.0 * unit
    # The fewest boxes over the six growth orders (the first order that gives them): every box is a
    # child of the body's compound shape, and more of them make more contact manifolds, points and
    # seams for the contact solver (see tamp.backends.sim.SOLVER_ITERATIONS): SL is 3 boxes, not 4.
    orders: list[tuple[int, int, int]] = [(a, b, c) for a, b, c in itertools.permutations(range(3))]
    cover = min((merge_voxels(list(cellset), order=o) for o in orders), key=len)
    if len(cover) > MAX_PARTS:
        raise ValueError(
            f"voxels need {len(cover)} boxes; a block may have at most {MAX_PARTS} (PyBullet's limit per "
            "collision shape): use fewer cells or a simpler shape"
        )
    boxes = tuple((_vec((lo + hi) / 2.0 * unit - centre), _vec((hi - lo) / 2.0 * unit)) for lo, hi in cover)
    volume = len(cellset) * unit**3
    m = _mass_of(volume, mass, density)
    com, inertia = _boxes_mass_properties(boxes, m)
    return BlockType(name, boxes, m, volume, com, inertia, source=source)


def mesh_type(
    name: str,
    path: str | os.PathLike[str],
    *,
    scale: float = 1.0,
    mass: float | None = None,
    density: float = WOOD_DENSITY,
) -> BlockType:
    """A block from a mesh file (any format trimesh reads), scaled to metres.

    The mesh is moved so its bounding-box centre is the block frame origin.
    A convex mesh is one part; otherwise it is split into convex parts with
    PyBullet's V-HACD.  The mass needs a watertight mesh unless ``mass`` is set.
    A path that is missing, a directory or not a regular file, a file over
    :data:`MAX_MESH_BYTES`, a mesh over :data:`MAX_MESH_FACES` triangles and
    a file trimesh cannot read are one-line ``ValueError`` naming the file;
    so is a split that crashes or takes over :data:`MESH_TIMEOUT_S` (it runs in
    a child process, once per distinct mesh: see :func:`_isolated_parts`).
    """
    import trimesh

    p = Path(path)
    _check_mesh_file(p)
    if not scale > 0 or not np.isfinite(scale):
        raise ValueError(f"scale must be positive, got {scale}")
    try:
        mesh = trimesh.load(str(p), force="mesh")
    except Exception as exc:  # noqa: BLE001 - trimesh raises many kinds (even ImportError) for unreadable files
        why = "" if isinstance(exc, ImportError) else f" ({_first_line(exc)})"
        raise ValueError(
            f"cannot read mesh {str(p)!r}: corrupt or not a {p.suffix or 'mesh'} file{why}; "
            "export it again (STL or OBJ)"
        ) from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) < 4:
        raise ValueError(f"mesh {str(p)!r} has no usable triangles: it is empty, corrupt or not a mesh file")
    if len(mesh.faces) > MAX_MESH_FACES:
        raise ValueError(_too_many_faces(p, len(mesh.faces)))
    mesh = mesh.copy()
    mesh.apply_scale(scale)
    lo, hi = mesh.bounds
    mesh.apply_translation(-(lo + hi) / 2.0)
    if mesh.is_watertight:
        volume = float(abs(mesh.volume))
    elif mass is not None:
        volume = float(mesh.convex_hull.volume)
    else:
        raise ValueError(f"mesh {str(p)!r} is not watertight, so its volume is unknown; set 'mass' for the type")
    m = _mass_of(volume, mass, density)
    if mesh.is_watertight:
        com = _vec(mesh.center_mass)
        inertia_np = np.asarray(mesh.moment_inertia) * (m / max(float(mesh.mass), 1e-18))
    else:
        com = (0.0, 0.0, 0.0)
        hull = mesh.convex_hull
        inertia_np = np.asarray(hull.moment_inertia) * (m / max(float(hull.mass), 1e-18))
    inertia = (_vec(inertia_np[0]), _vec(inertia_np[1]), _vec(inertia_np[2]))
    if float(mesh.convex_hull.volume) <= 1e-12:
        raise ValueError(f"mesh {str(p)!r} is flat: it encloses no volume")
    try:
        hulls = _isolated_parts(name, p, mesh)
        bt = BlockType(name, (), m, volume, com, inertia, hulls=hulls, source=str(p))
        _ = bt.parts  # build the convex parts now, so a bad mesh fails here
    except ValueError:
        raise
    except Exception as exc:  # noqa: BLE001 - qhull and V-HACD fail in many ways on degenerate input
        raise ValueError(f"cannot split mesh {str(p)!r} into convex parts: {exc}") from None
    return bt


def _check_mesh_file(p: Path) -> None:
    """Raise ``ValueError`` unless ``p`` is a regular file of a size a mesh block may have.

    A binary STL's face count is read from its header, so an oversized one
    fails before it is loaded.
    """
    if not p.exists():
        raise ValueError(f"mesh file {str(p)!r} not found")
    if p.is_dir():
        raise ValueError(f"mesh file {str(p)!r} is a directory; give the path of a mesh file (STL, OBJ, ...)")
    if not p.is_file():
        raise ValueError(f"mesh file {str(p)!r} is not a regular file (a device or a pipe?); give a mesh file")
    try:
        size = p.stat().st_size
        with p.open("rb") as f:
            head = f.read(84)
    except OSError as exc:
        raise ValueError(f"cannot read mesh {str(p)!r}: {exc.strerror}") from None
    if size > MAX_MESH_BYTES:
        mib = f"{size / 2**20:.0f} MiB; at most {MAX_MESH_BYTES // 2**20} MiB"
        raise ValueError(f"mesh file {str(p)!r} is {mib}: {_SIMPLIFY}")
    if p.suffix.lower() == ".stl" and len(head) == 84:
        count = int.from_bytes(head[80:84], "little")
        if size == 84 + 50 * count and count > MAX_MESH_FACES:  # binary STL: 50 bytes a triangle
            raise ValueError(_too_many_faces(p, count))


def _too_many_faces(p: Path, count: int) -> str:
    return f"mesh {str(p)!r} has {count} faces; at most {MAX_MESH_FACES} are supported: {_SIMPLIFY}"


def _first_line(exc: BaseException) -> str:
    """An exception as one short line: its type, then the first line of its message."""
    text = str(exc).strip().splitlines()
    msg = text[0][:120] if text else ""
    return f"{type(exc).__name__}: {msg}" if msg else type(exc).__name__


_PARTS_CACHE: dict[str, tuple[tuple[Vec3, ...], ...]] = {}
"""Convex parts of each mesh already split in this process, by a digest of its vertices and faces."""


def _isolated_parts(name: str, p: Path, mesh: trimesh.Trimesh) -> tuple[tuple[Vec3, ...], ...]:
    """The convex parts of ``mesh`` (block frame, m), split and tried as a PyBullet body in a child process.

    V-HACD, qhull and PyBullet's shape creation are native code: a mesh that
    crashes them (PyBullet segfaults on very large non-convex meshes) ends
    the child, not the build, and becomes a one-line ``ValueError`` naming the
    block type and the file; so does a split that takes over
    :data:`MESH_TIMEOUT_S`.  The result is cached by the mesh's content, so
    a type is split once per process however often specs naming it are
    loaded; bodies are then made here from the parts the child has already
    made a body of (:meth:`BlockType.create_body`).
    """
    vertices = np.ascontiguousarray(mesh.vertices, dtype=np.float64)
    faces = np.ascontiguousarray(mesh.faces, dtype=np.int64)
    key = hashlib.sha256(vertices.tobytes() + b"|" + faces.tobytes()).hexdigest()
    if key not in _PARTS_CACHE:
        try:
            _PARTS_CACHE[key] = run_isolated(_parts_in_child, vertices, faces, timeout_s=MESH_TIMEOUT_S)
        except IsolatedFailure as exc:
            why = f"took over {MESH_TIMEOUT_S:g} s" if exc.timed_out else str(exc)
            raise ValueError(
                f"block type {name!r}: splitting mesh {str(p)!r} into convex parts and making its PyBullet body "
                f"{why}: {_SIMPLIFY}"
            ) from None
    return _PARTS_CACHE[key]


def _parts_in_child(vertices: np.ndarray, faces: np.ndarray) -> tuple[tuple[Vec3, ...], ...]:
    """Run in the child of :func:`_isolated_parts`: the convex parts, checked by making a body of them."""
    import pybullet as pb
    import trimesh

    hulls = _convex_parts(trimesh.Trimesh(vertices, faces, process=False))
    trial = BlockType("trial", (), 1.0, 1.0, (0.0, 0.0, 0.0), ((1e-3, 0, 0), (0, 1e-3, 0), (0, 0, 1e-3)), hulls=hulls)
    _ = trial.parts
    client = pb.connect(pb.DIRECT)
    try:
        trial.create_body(client, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
    finally:
        pb.disconnect(client)
    return hulls


def _convex_parts(mesh: trimesh.Trimesh) -> tuple[tuple[Vec3, ...], ...]:
    if mesh.is_convex:
        return (tuple(_vec(v) for v in mesh.convex_hull.vertices),)
    import pybullet as pb

    with tempfile.TemporaryDirectory(prefix="tamp_vhacd_") as tmp:
        src, dst, log = (str(Path(tmp) / n) for n in ("in.obj", "out.obj", "log.txt"))
        mesh.export(src)
        with _quiet_stdout():
            pb.vhacd(src, dst, log)
        parts = _read_obj_objects(Path(dst))
    if not parts:
        raise ValueError("convex decomposition of the mesh gave no parts")
    if len(parts) > MAX_PARTS:
        raise ValueError(
            f"convex decomposition of the mesh gave {len(parts)} parts; a block may have at most {MAX_PARTS} "
            "(PyBullet's limit per collision shape)"
        )
    # V-HACD's hulls bulge a little past the mesh; keep them inside its
    # bounding box so flat faces (a bottom resting on the table) stay exact.
    lo, hi = mesh.bounds
    return tuple(tuple(_vec(v) for v in np.clip(part, lo, hi)) for part in parts)


def _read_obj_objects(path: Path) -> list[np.ndarray]:
    """Vertex sets of each ``o`` object of an OBJ file (V-HACD output)."""
    verts: list[list[float]] = []
    groups: list[set[int]] = []
    for line in path.read_text().splitlines():
        if line.startswith("v "):
            verts.append([float(t) for t in line.split()[1:4]])
        elif line.startswith("o ") or (line.startswith("f ") and not groups):
            groups.append(set())
        if line.startswith("f "):
            groups[-1].update(int(t.split("/")[0]) - 1 for t in line.split()[1:])
    arr = np.array(verts)
    return [arr[sorted(g)] for g in groups if len(g) >= 4]


@contextlib.contextmanager
def _quiet_stdout() -> Iterator[None]:
    """Silence C-level stdout (V-HACD prints progress bars)."""
    try:
        fd = os.dup(1)
    except OSError:
        yield
        return
    with open(os.devnull, "w") as null:
        os.dup2(null.fileno(), 1)
        try:
            yield
        finally:
            os.dup2(fd, 1)
            os.close(fd)


RECT = box_type("rect", (0.10, 0.05, 0.05))
"""The rectangular brick: 0.10 x 0.05 x 0.05 m (x, y, z)."""

SL_UNIT = 0.03
SL_VOXELS: tuple[tuple[int, int, int], ...] = (
    (0, 0, 0), (1, 0, 0), (2, 0, 0), (2, 1, 0),  # L tetracube, bottom layer
    (0, 0, 1), (1, 0, 1), (1, 1, 1), (2, 1, 1),  # S tetracube, top layer
)  # fmt: skip
"""Cells of the SL octocube: a notch under (1,1,1) and a step at (2,0,1)."""

SL = voxel_type("sl", SL_VOXELS, SL_UNIT)
"""The SL block: 8 cubes of 0.03 m (bounding box 0.09 x 0.06 x 0.06 m)."""

BUILTIN_TYPES: dict[str, BlockType] = {RECT.name: RECT, SL.name: SL}
"""Block types every spec can use by name."""
