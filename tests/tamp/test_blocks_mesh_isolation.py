"""Mesh block types split in a child process (issue 19 item 6): a native crash or a split that runs too
long while splitting a mesh and making its PyBullet body is one line naming the block type and the file
(exit 2 from the CLI), never a dead process; each distinct mesh is split once per process."""

from __future__ import annotations

import ctypes
import time
from pathlib import Path

import numpy as np
import pytest

from tamp import blocks
from tamp import build as build_cli
from tamp.blocks import mesh_type
from tamp.isolate import IsolatedFailure, run_isolated

trimesh = pytest.importorskip("trimesh")


def _segfault(*_args: object) -> None:
    """Read address 0: the child dies of SIGSEGV, as PyBullet did on a 654k-face mesh."""
    ctypes.string_at(0)


def _sleep(*_args: object) -> None:
    time.sleep(60)


def _l_mesh(tmp_path: Path, name: str = "l.obj") -> Path:
    """An L-shaped prism, 0.09 x 0.06 x 0.03 m (non-convex: split by V-HACD)."""
    from tests.tamp.test_blocks import _l_prism

    mesh = _l_prism(0.03)
    assert mesh.is_watertight and not mesh.is_convex
    out = tmp_path / name
    mesh.export(out)
    return out


def test_a_native_crash_in_the_child_is_an_isolated_failure():
    with pytest.raises(IsolatedFailure, match="crashed \\(SIGSEGV\\)"):
        run_isolated(ctypes.string_at, 0, timeout_s=30.0)


def test_run_isolated_returns_the_result_and_the_value_error():
    assert run_isolated(sorted, [3, 1, 2], timeout_s=30.0) == [1, 2, 3]
    with pytest.raises(ValueError, match="invalid literal"):
        run_isolated(int, "x", timeout_s=30.0)


def test_a_child_past_its_time_is_killed():
    t0 = time.monotonic()
    with pytest.raises(IsolatedFailure, match="still running after 0.5 s") as info:
        run_isolated(_sleep, timeout_s=0.5)
    assert info.value.timed_out and time.monotonic() - t0 < 10.0


def test_a_crash_while_splitting_names_the_block_type_and_the_file(tmp_path, monkeypatch):
    path = _l_mesh(tmp_path)
    monkeypatch.setattr(blocks, "_parts_in_child", _segfault)
    monkeypatch.setattr(blocks, "_PARTS_CACHE", {})
    with pytest.raises(ValueError) as info:
        mesh_type("statue", path)
    msg = str(info.value)
    assert "\n" not in msg
    assert "block type 'statue'" in msg and str(path) in msg and "crashed (SIGSEGV)" in msg and "simplify" in msg


def test_a_split_past_the_time_limit_is_one_line(tmp_path, monkeypatch):
    path = _l_mesh(tmp_path)
    monkeypatch.setattr(blocks, "_parts_in_child", _sleep)
    monkeypatch.setattr(blocks, "_PARTS_CACHE", {})
    monkeypatch.setattr(blocks, "MESH_TIMEOUT_S", 0.5)
    with pytest.raises(ValueError, match=r"block type 'statue': .* took over 0.5 s: simplify") as info:
        mesh_type("statue", path)
    assert str(path) in str(info.value)


def test_the_cli_says_one_line_and_exits_2_when_the_split_crashes(tmp_path, monkeypatch, capsys):
    path = _l_mesh(tmp_path)
    spec = tmp_path / "s.yaml"
    spec.write_text(
        f"block_types:\n  statue: {{mesh: {path}}}\nblocks:\n  - {{id: a, type: statue, position: [0, 0, 0.015]}}\n"
    )
    monkeypatch.setattr(blocks, "_parts_in_child", _segfault)
    monkeypatch.setattr(blocks, "_PARTS_CACHE", {})
    rc = build_cli.main([str(spec), "--plan-only", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert len(err) == 1 and err[0].startswith("error: ")
    assert "statue" in err[0] and str(path) in err[0] and "SIGSEGV" in err[0] and "Traceback" not in err[0]
    assert not (tmp_path / "o").exists()


def test_each_mesh_is_split_once_per_process(tmp_path, monkeypatch):
    path = tmp_path / "brick.stl"
    trimesh.creation.box(extents=(0.1, 0.05, 0.05)).export(path)  # convex: one part, no V-HACD (slow here)
    monkeypatch.setattr(blocks, "_PARTS_CACHE", {})
    calls: list[int] = []
    real = blocks.run_isolated

    def counted(fn, *args, timeout_s):  # noqa: ANN001, ANN202
        calls.append(1)
        return real(fn, *args, timeout_s=timeout_s)

    monkeypatch.setattr(blocks, "run_isolated", counted)
    a = mesh_type("a", path)
    b = mesh_type("b", path)  # the same mesh under another name: from the cache
    assert len(calls) == 1 and a.hulls == b.hulls and len(a.hulls) == 1
    np.testing.assert_allclose(a.extents, (0.1, 0.05, 0.05), atol=1e-9)
    c = mesh_type("c", path, scale=0.5)  # another scale is another mesh: split again
    assert len(calls) == 2
    np.testing.assert_allclose(c.extents, (0.05, 0.025, 0.025), atol=1e-9)


def test_hull_obj_faces_point_outwards():
    pts = np.array(trimesh.creation.icosphere(subdivisions=1).vertices)
    text = blocks._hull_obj_text(pts)
    faces = np.array([[int(t) - 1 for t in line.split()[1:]] for line in text.splitlines() if line.startswith("f ")])
    a, b, c = pts[faces[:, 0]], pts[faces[:, 1]], pts[faces[:, 2]]
    outward = np.einsum("ij,ij->i", np.cross(b - a, c - a), a)
    assert len(faces) == 80 and (outward > 0).all()
