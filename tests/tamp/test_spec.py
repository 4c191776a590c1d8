"""The spec loader: schema, defaults, frames, pockets, geometric validation."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tamp.blocks import RECT, SL
from tamp.errors import SpecError
from tamp.geometry import rotation_from_rpy_deg
from tamp.spec import DOWN, load_spec, parse_spec
from tests.tamp.conftest import SHIPPED, shipped_path

MINIMAL = """\
name: two_block_stack            # optional
blocks:
  - id: base
    type: rect                   # built-in types: rect, sl
    position: [0.0, 0.0, 0.025]  # metres, block frame origin in the place frame
    rotation: [0, 0, 0]          # roll, pitch, yaw in degrees (extrinsic x-y-z)
  - id: top
    type: rect
    position: [0.0, 0.0, 0.075]
    rotation: [0, 0, 90]
    after: [base]                # optional extra ordering constraint
"""


def _one(pos=(0.0, 0.0, 0.025), **extra):
    return {"blocks": [{"id": "a", "type": "rect", "position": list(pos), **extra}]}


def test_minimal_form_as_written():
    s = parse_spec(MINIMAL, source="two.yaml")
    assert s.name == "two_block_stack" and s.source == "two.yaml"
    assert s.ids == ("base", "top")
    top = s.block("top")
    assert top.type is RECT
    assert top.position == (0.0, 0.0, 0.075) and top.rotation_deg == (0.0, 0.0, 90.0)
    assert top.after == ("base",) and top.approach == DOWN and top.index == 1
    assert s.block("base").after == ()
    assert top.line == 7


def test_text_and_dict_give_the_same_structure():
    import yaml

    assert parse_spec(MINIMAL) == parse_spec(yaml.safe_load(MINIMAL))


def test_name_defaults_to_file_stem(tmp_path):
    p = tmp_path / "my_stack.yaml"
    p.write_text("blocks:\n  - {id: a, type: rect, position: [0, 0, 0.025]}\n")
    s = load_spec(p)
    assert s.name == "my_stack" and s.source == str(p)
    assert s.block("a").rotation_deg == (0.0, 0.0, 0.0)


def test_structure_is_immutable():
    s = parse_spec(MINIMAL)
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.name = "other"  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.blocks[0].position = (1.0, 0.0, 0.0)  # type: ignore[misc]


def test_block_lookup_suggests_a_close_id():
    s = parse_spec(MINIMAL)
    with pytest.raises(KeyError, match="did you mean 'base'"):
        s.block("bas")


def test_world_pose_default_place_frame():
    s = parse_spec(MINIMAL)
    T = s.world_pose("top")
    assert T[:3, 3] == pytest.approx((0.7, 0.0, 0.075))
    assert np.allclose(T[:3, :3], rotation_from_rpy_deg((0, 0, 90)))
    assert np.allclose(s.place_pose("top"), s.block("top").T_place_block)


def test_world_pose_with_scene_override():
    data = _one((0.1, 0.0, 0.025), rotation=[0, 0, 0])
    data["scene"] = {"place_frame": {"position": [0.0, 0.6, 0.02], "rotation": [0, 0, 90]}}
    s = parse_spec(data)
    T = s.world_pose("a")
    # Place frame turned 90 deg: its +x is the world's +y.
    assert T[:3, 3] == pytest.approx((0.0, 0.7, 0.045))
    assert np.allclose(T[:3, 0], (0, 1, 0))
    assert s.scene.place_position == (0.0, 0.6, 0.02)


def test_approach_is_normalised():
    s = parse_spec(_one(approach=[0, -3, -4]))
    assert s.block("a").approach == pytest.approx((0.0, -0.6, -0.8))


def test_pockets_are_distinct_on_the_table_and_sunk():
    s = load_spec(shipped_path("rect_wall.yaml"))
    table = s.scene.pickup_table
    seen = set()
    for bid in s.ids:
        P = s.pocket_pose(bid)
        key = (round(P[0, 3], 6), round(P[1, 3], 6))
        assert key not in seen
        seen.add(key)
        assert table.contains(P[0, 3], P[1, 3])
        assert np.allclose(P[:3, :3], s.world_pose(bid)[:3, :3])
        bottom = (s.block(bid).type.bbox_vertices() @ P[:3, :3].T)[:, 2].min() + P[2, 3]
        assert bottom == pytest.approx(table.top_z - s.scene.pickup.pocket_depth)
    assert s.scene.pocket_xy(0) == s.scene.pocket_xy(s.ids[0])
    assert np.array_equal(s.pocket_pose(3), s.pocket_pose(s.ids[3]))


def test_explicit_pocket_is_used_and_others_avoid_it():
    data = {
        "scene": {"pickup": {"pockets": {"b": [0.3, -0.93]}, "pocket_depth": 0.0}},
        "blocks": [
            {"id": "a", "type": "rect", "position": [0, -0.1, 0.025]},
            {"id": "b", "type": "rect", "position": [0, 0.1, 0.025]},
        ],
    }
    s = parse_spec(data)
    assert s.scene.pocket_xy("b") == (0.3, -0.93)
    assert s.pocket_pose("b")[2, 3] == pytest.approx(0.025)
    assert np.hypot(*(np.subtract(s.scene.pocket_xy("a"), (0.3, -0.93)))) >= 0.12 - 1e-9


def test_custom_box_and_voxel_types():
    text = """
block_types:
  plank: {box: [0.2, 0.05, 0.02], mass: 0.3}
  tee: {voxels: [[0, 0, 0], [1, 0, 0], [2, 0, 0], [1, 1, 0]], unit: 0.02}
scene:
  pickup: {pitch: 0.22, margin: 0.11}   # the plank is longer than the default pitch
blocks:
  - {id: p, type: plank, position: [0.0, 0.0, 0.01]}
  - {id: t, type: tee, position: [0.0, 0.0, 0.03]}
"""
    s = parse_spec(text)
    assert s.block("p").type.mass == 0.3
    assert s.block("t").type.extents == pytest.approx((0.06, 0.04, 0.02))
    assert [t.name for t in s.types] == ["plank", "tee"]


def test_mesh_type_from_spec_relative_path(tmp_path):
    trimesh = pytest.importorskip("trimesh")
    trimesh.creation.box(extents=(100.0, 50.0, 50.0)).export(tmp_path / "brick.stl")
    spec = tmp_path / "s.yaml"
    spec.write_text(
        "block_types:\n  mb: {mesh: brick.stl, scale: 0.001}\n"
        "blocks:\n  - {id: a, type: mb, position: [0, 0, 0.025]}\n  - {id: b, type: rect, position: [0, 0, 0.075]}\n"
    )
    s = load_spec(spec)
    assert s.block("a").type.hulls and s.block("a").type.extents == pytest.approx((0.1, 0.05, 0.05))


def test_interlocking_sl_pair_is_not_an_overlap():
    # Bounding boxes overlap by a cube layer, the cubes do not.
    s = load_spec(shipped_path("sl_tower.yaml"))
    lo0 = s.block("s0").position[2] + SL.extents[2] / 2
    lo1 = s.block("s1").position[2] - SL.extents[2] / 2
    assert lo1 < lo0 - 0.02


@pytest.mark.parametrize("dz, ok", [(0.0, True), (0.0003, True), (0.001, False)])
def test_support_tolerance(dz, ok):
    data = {
        "blocks": [
            {"id": "a", "type": "rect", "position": [0, 0, 0.025]},
            {"id": "b", "type": "rect", "position": [0, 0, 0.075 + dz]},
        ]
    }
    if ok:
        parse_spec(data)
    else:
        with pytest.raises(SpecError, match="'b'.*no support"):
            parse_spec(data)


@pytest.mark.parametrize("depth, ok", [(0.0002, True), (0.0004, False)])
def test_overlap_tolerance(depth, ok):
    data = {
        "blocks": [
            {"id": "a", "type": "rect", "position": [0, 0, 0.025]},
            {"id": "b", "type": "rect", "position": [0.1 - depth, 0, 0.025]},
        ]
    }
    if ok:
        parse_spec(data)
    else:
        with pytest.raises(SpecError, match=r"'a' \(blocks\[0\]\) and 'b' \(blocks\[1\]\) overlap by 0\.40 mm"):
            parse_spec(data)


def test_reach_check_can_be_skipped():
    data = _one()
    data["scene"] = {"place_frame": {"position": [1.9, 0.0, 0.0]}}
    with pytest.raises(SpecError, match="out of the arm's reach"):
        parse_spec(data)
    assert parse_spec(data, check_reach=False).ids == ("a",)


def test_every_unreachable_block_is_named():
    data = {
        "scene": {"place_frame": {"position": [1.7, 0.0, 0.0]}},
        "blocks": [
            {"id": "a", "type": "rect", "position": [0, -0.1, 0.025]},
            {"id": "b", "type": "rect", "position": [0, 0.1, 0.025]},
        ],
    }
    with pytest.raises(SpecError, match=r"block 'a' .*out of the arm's reach.*\(also out of reach: 'b'\)"):
        parse_spec(data)


def test_unreachable_pocket_is_reported():
    data = _one()
    data["scene"] = {"pickup_table": {"center": [0.0, -1.6, 0.0]}}
    with pytest.raises(SpecError, match="'a'.*pickup pocket.*no IK solution"):
        parse_spec(data)


def test_load_spec_file_errors(tmp_path):
    with pytest.raises(SpecError, match="no such spec file"):
        load_spec(tmp_path / "missing.yaml")
    with pytest.raises(SpecError, match="not a file"):
        load_spec(tmp_path)
    bad = tmp_path / "bin.yaml"
    bad.write_bytes(b"blocks: \xff\xfe\n")
    with pytest.raises(SpecError, match=r"bin\.yaml: not a UTF-8 text file"):
        load_spec(bad)


def test_error_in_a_dict_spec_has_no_line():
    with pytest.raises(SpecError) as exc:
        parse_spec({"blocks": [{"id": "a", "type": "rect", "position": [0, 0]}]}, source="api")
    assert str(exc.value) == "api: block 'a' (blocks[0].position): expected 3 numbers, got 2"


@pytest.mark.parametrize("name", SHIPPED)
def test_every_shipped_spec_loads(name):
    s = load_spec(shipped_path(name))
    assert s.blocks and s.name == name.removesuffix(".yaml")


def test_structure_built_in_code_gets_pockets():
    from tamp.spec import BlockSpec, Structure

    s = Structure("api", (BlockSpec("a", RECT, (0.0, 0.0, 0.025)), BlockSpec("b", SL, (0.2, 0.0, 0.03), index=1)))
    assert s.scene.block_ids == ("a", "b")
    assert s.pocket_pose("b")[:2, 3] == pytest.approx(s.scene.slots()[1])
