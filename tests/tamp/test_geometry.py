"""Exact convex geometry: SAT depth, face contacts, sweeps, rotations."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tamp.geometry import (
    Convex,
    face_contact,
    matrix_from_quat_xyzw,
    parts_overlap,
    pose_matrix,
    quat_xyzw_from_matrix,
    rotation_from_rpy_deg,
)


def test_rpy_is_extrinsic_xyz():
    # Extrinsic x then z: x axis first (no effect on x), then yaw 90 maps x to y.
    R = rotation_from_rpy_deg((90, 0, 90))
    assert np.allclose(R @ [1, 0, 0], [0, 1, 0])
    # roll 90 about fixed x takes y to z; then yaw 90 leaves z alone.
    assert np.allclose(R @ [0, 1, 0], [0, 0, 1])


def test_rpy_matches_pybullet():
    import pybullet as pb

    rpy = (12.0, -37.0, 101.0)
    q = pb.getQuaternionFromEuler([math.radians(a) for a in rpy])
    assert np.allclose(np.array(pb.getMatrixFromQuaternion(q)).reshape(3, 3), rotation_from_rpy_deg(rpy))


def test_quaternion_round_trip():
    rng = np.random.default_rng(3)
    for _ in range(50):
        R = rotation_from_rpy_deg(rng.uniform(-180, 180, 3))
        assert np.allclose(matrix_from_quat_xyzw(quat_xyzw_from_matrix(R)), R, atol=1e-12)


def test_depth_of_axis_aligned_boxes():
    a = Convex.box((0, 0, 0), (0.05, 0.025, 0.025))
    b = Convex.box((0.09, 0, 0), (0.05, 0.025, 0.025))
    assert parts_overlap([a], [b]) == pytest.approx(0.01)
    c = Convex.box((0.1005, 0, 0), (0.05, 0.025, 0.025))
    assert parts_overlap([a], [c]) == 0.0


def test_depth_of_rotated_box_is_exact():
    # A unit cube turned 45 deg about z, its corner pushed 0.1 into another cube.
    a = Convex.box((0, 0, 0), (0.5, 0.5, 0.5))
    T = pose_matrix((0.5 + math.sqrt(0.5) - 0.1, 0, 0), (0, 0, 45))
    b = Convex.box((0, 0, 0), (0.5, 0.5, 0.5)).transformed(T)
    assert parts_overlap([a], [b]) == pytest.approx(0.1, abs=1e-9)


def test_face_contact_area_and_normal():
    base = Convex.box((0, 0, 0.025), (0.05, 0.025, 0.025))
    top = Convex.box((0, 0, 0.075), (0.05, 0.025, 0.025)).transformed(np.eye(4))
    crossed = Convex.box((0, 0, 0), (0.05, 0.025, 0.025)).transformed(pose_matrix((0, 0, 0.075), (0, 0, 90)))
    c = face_contact(base, top)
    assert c is not None and c.area == pytest.approx(0.1 * 0.05) and c.normal[2] == pytest.approx(1.0)
    c2 = face_contact(base, crossed)
    assert c2 is not None and c2.area == pytest.approx(0.05 * 0.05)
    # Reversed order: the normal points from the first part to the second.
    assert face_contact(top, base).normal[2] == pytest.approx(-1.0)


def test_edge_contact_and_gap_are_not_face_contacts():
    a = Convex.box((0, 0, 0), (0.5, 0.5, 0.5))
    edge = Convex.box((1.0, 0, 1.0), (0.5, 0.5, 0.5))  # touches a along one edge only
    assert face_contact(a, edge) is None
    gap = Convex.box((0, 0, 1.002), (0.5, 0.5, 0.5))  # 2 mm above
    assert face_contact(a, gap) is None
    near = Convex.box((0, 0, 1.0003), (0.5, 0.5, 0.5))  # 0.3 mm: within the contact tolerance
    assert face_contact(a, near) is not None


def test_sweep_covers_the_path():
    block = Convex.box((0, 0, 0), (0.05, 0.05, 0.05))
    obstacle = Convex.box((0, 0, 0.5), (0.05, 0.05, 0.05))
    assert parts_overlap([block], [obstacle]) == 0.0
    assert parts_overlap([block.swept((0, 0, 1.0))], [obstacle]) == pytest.approx(0.1)
    # A diagonal sweep passes beside an obstacle that a vertical one would hit.
    beside = Convex.box((0.3, 0, 0.5), (0.05, 0.05, 0.05))
    assert parts_overlap([block.swept((0, 0, 1.0))], [beside]) == 0.0
    assert parts_overlap([block.swept((0.6, 0, 1.0))], [beside]) > 0.01


def test_hull_of_box_points_matches_box():
    pts = Convex.box((0.1, 0.2, 0.3), (0.1, 0.2, 0.3)).vertices
    h = Convex.hull(pts)
    other = Convex.box((0.25, 0.2, 0.3), (0.1, 0.2, 0.3))
    assert parts_overlap([h], [other]) == pytest.approx(0.05)
