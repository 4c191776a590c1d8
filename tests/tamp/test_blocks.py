"""Block types: built-in geometry, mass properties, custom types, PyBullet bodies."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from tamp.blocks import (
    BUILTIN_TYPES,
    RECT,
    SL,
    SL_VOXELS,
    WOOD_DENSITY,
    box_type,
    get_block_pose,
    merge_voxels,
    mesh_type,
    set_block_pose,
    voxel_type,
)
from tamp.geometry import quat_xyzw_from_matrix, rotation_from_rpy_deg


def _inside(boxes, p):
    return [i for i, (c, h) in enumerate(boxes) if np.all(np.abs(np.array(p) - c) < np.array(h))]


def test_registry_has_rect_and_sl():
    assert set(BUILTIN_TYPES) == {"rect", "sl"}
    assert BUILTIN_TYPES["rect"] is RECT and BUILTIN_TYPES["sl"] is SL


def test_rect_brick():
    assert RECT.extents == pytest.approx((0.10, 0.05, 0.05))
    assert RECT.volume == pytest.approx(2.5e-4)
    assert RECT.mass == pytest.approx(2.5e-4 * WOOD_DENSITY)
    assert RECT.com == pytest.approx((0, 0, 0))
    # Solid box: I_xx = m (y^2 + z^2) / 12.
    assert RECT.inertia[0][0] == pytest.approx(RECT.mass * (0.05**2 + 0.05**2) / 12)


def test_sl_boxes_cover_exactly_its_voxels():
    u = 0.03
    lo = np.array([0.0, 0.0, 0.0])
    centre = np.array([1.5, 1.0, 1.0]) * u  # bbox of 3 x 2 x 2 cubes
    for cell in itertools.product(range(3), range(2), range(2)):
        p = (np.array(cell) + 0.5) * u + lo - centre
        hits = _inside(SL.boxes, p)
        assert len(hits) == (1 if cell in SL_VOXELS else 0), cell
    assert SL.extents == pytest.approx((0.09, 0.06, 0.06))
    assert len(SL.boxes) <= 4
    assert SL.volume == pytest.approx(8 * u**3)
    assert SL.mass == pytest.approx(8 * u**3 * WOOD_DENSITY)


def test_sl_notch_and_step_are_empty():
    centre = np.array([1.5, 1.0, 1.0]) * 0.03
    for cell in ((1, 1, 0), (2, 0, 1)):
        assert not _inside(SL.boxes, (np.array(cell) + 0.5) * 0.03 - centre)


def test_sl_centre_of_mass_is_off_the_bbox_centre():
    # Cube centres average to (13/8, 7/8, 1) units; the bbox centre is (1.5, 1, 1).
    assert SL.com == pytest.approx((0.125 * 0.03, -0.125 * 0.03, 0.0))


def test_bbox_vertices():
    v = RECT.bbox_vertices()
    assert v.shape == (8, 3)
    assert np.allclose(np.abs(v), [0.05, 0.025, 0.025])


def test_merge_voxels_is_exact_cover():
    cells = {(x, y, z) for x in range(3) for y in range(3) for z in range(2)} - {(1, 1, 1)}
    boxes = merge_voxels(sorted(cells))
    covered = set()
    for lo, hi in boxes:
        for c in itertools.product(*(range(int(a), int(b)) for a, b in zip(lo, hi, strict=False))):
            assert c not in covered
            covered.add(c)
    assert covered == cells and len(boxes) < len(cells)


def test_voxel_type_rejects_bad_sets():
    with pytest.raises(ValueError, match="face-connected"):
        voxel_type("x", [(0, 0, 0), (1, 1, 0)], 0.03)
    with pytest.raises(ValueError, match="twice"):
        voxel_type("x", [(0, 0, 0), (0, 0, 0)], 0.03)
    with pytest.raises(ValueError, match="empty"):
        voxel_type("x", [], 0.03)


def test_box_type_mass_override():
    t = box_type("plank", (0.2, 0.05, 0.02), mass=0.5)
    assert t.mass == 0.5 and t.volume == pytest.approx(0.2 * 0.05 * 0.02)
    with pytest.raises(ValueError):
        box_type("bad", (0.1, -0.1, 0.1))


def test_mesh_type_convex(tmp_path):
    trimesh = pytest.importorskip("trimesh")
    path = tmp_path / "brick.stl"
    trimesh.creation.box(extents=(100.0, 50.0, 50.0)).apply_translation((7, 7, 7)).export(path)
    t = mesh_type("meshbrick", path, scale=0.001)
    assert t.extents == pytest.approx((0.1, 0.05, 0.05))
    assert t.mass == pytest.approx(RECT.mass)
    assert len(t.hulls) == 1 and t.com == pytest.approx((0, 0, 0), abs=1e-9)


def _l_prism(unit: float):
    """A watertight L-shaped prism (3 x 1 plus 1 x 1 cells of ``unit``, one cell high)."""
    trimesh = pytest.importorskip("trimesh")
    outline = np.array([[0, 0], [3, 0], [3, 2], [2, 2], [2, 1], [0, 1]], dtype=float) * unit
    n = len(outline)
    verts = np.vstack([np.c_[outline, np.zeros(n)], np.c_[outline, np.full(n, unit)]])
    cap = [(0, 1, 4), (0, 4, 5), (1, 2, 3), (1, 3, 4)]  # the L's faces, counter-clockwise
    faces = [(a, c, b) for a, b, c in cap] + [(a + n, b + n, c + n) for a, b, c in cap]
    for i in range(n):
        j = (i + 1) % n
        faces += [(i, j, j + n), (i, j + n, i + n)]
    return trimesh.Trimesh(verts, faces, process=True)


def test_mesh_type_non_convex_is_decomposed(tmp_path):
    mesh = _l_prism(0.03)
    assert mesh.is_watertight and not mesh.is_convex
    path = tmp_path / "l.obj"
    mesh.export(path)
    t = mesh_type("lmesh", path)
    assert len(t.hulls) >= 2
    assert t.volume == pytest.approx(4 * 0.03**3, rel=1e-6)
    assert t.extents == pytest.approx((0.09, 0.06, 0.03), abs=1e-9)


def test_mesh_type_missing_file(tmp_path):
    with pytest.raises(ValueError, match="not found"):
        mesh_type("x", tmp_path / "nope.stl")


@pytest.mark.parametrize("bt", [RECT, SL], ids=lambda t: t.name)
def test_create_body_geometry_and_pose(bt):
    import pybullet as pb

    client = pb.connect(pb.DIRECT)
    try:
        R = rotation_from_rpy_deg((0, 0, 90))
        pos = (0.7, 0.1, 0.2)
        body = bt.create_body(client, pos, quat_xyzw_from_matrix(R))
        lo, hi = pb.getAABB(body, physicsClientId=client)
        ext = np.array(hi) - np.array(lo)
        # Turned 90 deg about z: x and y extents swap (PyBullet pads AABBs slightly).
        assert ext == pytest.approx((bt.extents[1], bt.extents[0], bt.extents[2]), abs=2e-3)
        assert (np.array(hi) + np.array(lo)) / 2 == pytest.approx(pos, abs=1e-6)
        p, q = get_block_pose(client, body)
        assert p == pytest.approx(pos, abs=1e-9)
        assert np.allclose(pb.getMatrixFromQuaternion(q), R.ravel(), atol=1e-9)
        set_block_pose(client, body, (0.1, 0.2, 0.3), (0, 0, 0, 1))
        assert get_block_pose(client, body)[0] == pytest.approx((0.1, 0.2, 0.3), abs=1e-9)
        info = pb.getDynamicsInfo(body, -1, physicsClientId=client)
        assert info[0] == pytest.approx(bt.mass)
        assert info[3] == pytest.approx(bt.com, abs=1e-12)
        assert info[2][2] == pytest.approx(bt.inertia[2][2])
    finally:
        pb.disconnect(client)


def test_create_body_fixed_has_no_mass():
    import pybullet as pb

    client = pb.connect(pb.DIRECT)
    try:
        body = RECT.create_body(client, (0, 0, 0), (0, 0, 0, 1), fixed=True, rgba=(1, 0, 0, 1))
        assert pb.getDynamicsInfo(body, -1, physicsClientId=client)[0] == 0.0
    finally:
        pb.disconnect(client)


def test_mesh_body_stands_on_the_table(tmp_path):
    import pybullet as pb

    from tamp.spec import parse_spec
    from tamp.stability import check_stable

    mesh = _l_prism(0.03)
    mesh.export(tmp_path / "l.obj")
    t = mesh_type("lmesh", tmp_path / "l.obj")
    client = pb.connect(pb.DIRECT)
    try:
        body = t.create_body(client, (0, 0, 1), (0, 0, 0, 1))
        assert pb.getDynamicsInfo(body, -1, physicsClientId=client)[0] == pytest.approx(t.mass)
    finally:
        pb.disconnect(client)
    text = (
        f"block_types:\n  l: {{mesh: {tmp_path / 'l.obj'}}}\nblocks:\n  - {{id: a, type: l, position: [0, 0, 0.015]}}\n"
    )
    r = check_stable(parse_spec(text), ["a"])
    # Resting on its true faces: it neither sinks nor floats on a collision margin.
    assert r.stable and r.worst.displacement < 3e-4
