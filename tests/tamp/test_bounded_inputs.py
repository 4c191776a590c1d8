"""Inputs stay bounded: direction dedupe in O(n log n), mesh block types with a
face cap and one-line errors for paths and files that are not meshes (issue 19, part 6)."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from tamp import blocks
from tamp.blocks import MAX_MESH_FACES, mesh_type
from tamp.errors import SpecError
from tamp.geometry import _dedupe_directions, _unit_rows
from tamp.spec import load_spec

trimesh = pytest.importorskip("trimesh")


# ----------------------------------------------------------------------------- directions


def _dedupe_pairwise(v: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """The former quadratic implementation, the reference."""
    out: list[np.ndarray] = []
    for d in _unit_rows(v):
        if all(abs(abs(float(d @ o)) - 1.0) > tol for o in out):
            out.append(d)
    return np.array(out).reshape(-1, 3)


def _messy_directions(rng: np.random.Generator, n: int) -> np.ndarray:
    """Random directions mixed with copies: scaled, negated, nudged by 1e-12, axes, near-ties, zeros."""
    base = rng.normal(size=(n, 3))
    base[: n // 5] = np.round(base[: n // 5])  # many with zero components
    ties = np.array([[1.0, -1.0, 0.0], [1.0, 1.0, 1.0], [-1.0, 1.0, -1.0], [0.0, 1.0, -1.0]])
    copies = [
        base[rng.integers(0, n, n)] * rng.uniform(0.1, 10.0, (n, 1)),
        -base[rng.integers(0, n, n)],
        base[rng.integers(0, n, n)] + rng.normal(scale=1e-12, size=(n, 3)),
        -ties + rng.normal(scale=1e-13, size=ties.shape),
        ties,
        np.eye(3),
        -np.eye(3),
        np.zeros((3, 3)),
    ]
    v = np.vstack([base, *copies])
    return v[rng.permutation(len(v))]


@pytest.mark.parametrize("seed", range(8))
def test_dedupe_matches_the_pairwise_rule(seed):
    rng = np.random.default_rng(seed)
    v = _messy_directions(rng, int(rng.integers(5, 120)))
    new, old = _dedupe_directions(v), _dedupe_pairwise(v)
    assert new.shape == old.shape
    np.testing.assert_array_equal(new, old)


@pytest.mark.parametrize("v", [np.zeros((0, 3)), np.zeros((2, 3)), np.array([[0.0, 0.0, 2.0]]), np.eye(3)])
def test_dedupe_small_cases(v):
    np.testing.assert_array_equal(_dedupe_directions(v), _dedupe_pairwise(v))


def test_dedupe_300k_directions_in_seconds():
    sphere = trimesh.creation.icosphere(subdivisions=7)  # centrally symmetric: every normal has its opposite
    normals = np.asarray(sphere.face_normals)
    rng = np.random.default_rng(0)
    extra = normals[rng.integers(0, len(normals), 20_000)] * -3.0
    v = np.vstack([normals, extra])
    assert len(v) > 300_000
    t0 = time.perf_counter()
    out = _dedupe_directions(v)
    elapsed = time.perf_counter() - t0
    assert len(out) == len(normals) // 2
    assert elapsed < 10.0, f"{elapsed:.1f} s"


# ----------------------------------------------------------------------------- mesh files


def one_line(exc_info: pytest.ExceptionInfo, *parts: str) -> str:
    msg = str(exc_info.value)
    assert "\n" not in msg
    for part in parts:
        assert part in msg, msg
    return msg


def test_a_mesh_over_the_face_cap_is_refused_quickly(tmp_path):
    path = tmp_path / "big.stl"
    trimesh.creation.icosphere(subdivisions=7).export(path)  # 327,680 faces, binary STL
    t0 = time.perf_counter()
    with pytest.raises(ValueError, match="faces") as info:
        mesh_type("big", path)
    assert time.perf_counter() - t0 < 2.0
    one_line(info, str(path), "327680 faces", f"at most {MAX_MESH_FACES}", "simplify")


def test_an_obj_over_the_face_cap_is_refused(tmp_path):
    path = tmp_path / "big.obj"
    trimesh.creation.icosphere(subdivisions=6).export(path)  # 81,920 faces: counted after loading
    with pytest.raises(ValueError, match="faces") as info:
        mesh_type("big", path)
    one_line(info, str(path), "81920 faces", "simplify")


def test_a_mesh_under_the_cap_still_loads(tmp_path):
    path = tmp_path / "ball.stl"
    trimesh.creation.icosphere(subdivisions=3, radius=0.03).export(path)  # 1,280 faces, convex
    t = mesh_type("ball", path)
    assert t.extents == pytest.approx((0.06, 0.06, 0.06), abs=2e-3)


def test_a_mesh_file_over_the_size_cap_is_refused_before_loading(tmp_path, monkeypatch):
    path = tmp_path / "ball.obj"
    trimesh.creation.icosphere(subdivisions=3).export(path)
    monkeypatch.setattr(blocks, "MAX_MESH_BYTES", 1024)
    monkeypatch.setattr(trimesh, "load", lambda *_a, **_k: pytest.fail("loaded an oversized file"))
    with pytest.raises(ValueError) as info:
        mesh_type("ball", path)
    one_line(info, str(path), "MiB", "simplify")


def test_a_directory_is_reported_as_such(tmp_path):
    (tmp_path / "parts.stl").mkdir()
    with pytest.raises(ValueError) as info:
        mesh_type("d", tmp_path / "parts.stl")
    msg = one_line(info, "parts.stl", "is a directory")
    assert "not found" not in msg


def test_a_device_is_not_a_regular_file():
    if not Path("/dev/zero").exists():
        pytest.skip("no /dev/zero here")
    t0 = time.perf_counter()
    with pytest.raises(ValueError) as info:
        mesh_type("z", "/dev/zero")
    assert time.perf_counter() - t0 < 2.0
    msg = one_line(info, "/dev/zero", "not a regular file")
    assert "not found" not in msg


@pytest.mark.parametrize(
    "name, data",
    [
        ("noise.stl", bytes(np.random.default_rng(1).integers(0, 256, 3000, dtype=np.uint8))),
        ("noise.obj", bytes(np.random.default_rng(2).integers(0, 256, 3000, dtype=np.uint8))),
        ("broken.obj", b"v 1 2\nf 1 2 3 4\nhello\n"),
        ("empty.stl", b""),
        ("lies.stl", b"\0" * 80 + (10**9).to_bytes(4, "little") + b"\0" * 100),
        ("text.stl", b"solid x\nfacet normal garbage\nendsolid\n"),
    ],
)
def test_a_corrupt_mesh_is_one_line(tmp_path, name, data):
    path = tmp_path / name
    path.write_bytes(data)
    with pytest.raises(ValueError) as info:
        mesh_type("bad", path)
    msg = one_line(info, str(path))
    assert "Traceback" not in msg and len(msg) < 300


def test_a_loader_import_error_does_not_leak(tmp_path, monkeypatch):
    path = tmp_path / "x.obj"
    path.write_text("v 0 0 0\n")

    def broken_load(*_a, **_k):
        raise ModuleNotFoundError("No module named 'charset_normalizer'")

    monkeypatch.setattr(trimesh, "load", broken_load)
    with pytest.raises(ValueError) as info:
        mesh_type("x", path)
    msg = one_line(info, str(path), "cannot read mesh", "corrupt or not a .obj file")
    assert "charset_normalizer" not in msg and "module" not in msg


# ----------------------------------------------------------------------------- through a spec


def _spec(tmp_path: Path, mesh: str) -> Path:
    spec = tmp_path / "s.yaml"
    spec.write_text(
        f"block_types:\n  statue: {{mesh: {mesh}, scale: 0.001}}\n"
        "blocks:\n  - {id: a, type: statue, position: [0, 0, 0.05]}\n"
    )
    return spec


@pytest.mark.parametrize(
    "make, expect",
    [
        (lambda d: (d / "statue.stl").mkdir(), "is a directory"),
        (lambda d: trimesh.creation.icosphere(subdivisions=7).export(d / "statue.stl"), "327680 faces"),
        (lambda d: (d / "statue.stl").write_bytes(b"\xff" * 500), "statue.stl"),
    ],
    ids=["directory", "too-many-faces", "garbage"],
)
def test_spec_errors_name_the_spec_and_the_block_type(tmp_path, make, expect):
    make(tmp_path)
    spec = _spec(tmp_path, "statue.stl")
    with pytest.raises(SpecError) as info:
        load_spec(spec)
    one_line(info, f"{spec}:2", "block_types.statue.mesh", expect)
