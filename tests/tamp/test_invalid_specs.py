"""The corpus of invalid specs: each fails with its pinned one-line message.

Every file in ``invalid_specs/`` has a row in ``EXPECTED``: the line the
message must name (``None`` where the problem has no single line) and
fragments the message must contain.  The loader, the graph compiler and the
order search are all run, as ``--plan-only`` does.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from tamp.build import main
from tamp.errors import SpecError
from tamp.order import UnbuildableError
from tamp.plan import plan_structure

HERE = Path(__file__).parent / "invalid_specs"

EXPECTED: dict[str, tuple[int | None, tuple[str, ...]]] = {
    # YAML and document shape
    "yaml_syntax.yaml": (6, ("YAML syntax error", "flow sequence", "column 7")),
    "yaml_tab.yaml": (3, ("YAML syntax error", "'\\t'")),
    "empty.yaml": (None, ("the file is empty",)),
    "comments_only.yaml": (None, ("the file is empty",)),
    "not_mapping.yaml": (2, ("top level", "expected a mapping with a 'blocks:' list", "got a list")),
    "scalar_document.yaml": (1, ("expected a mapping", "got the text 'just some words'")),
    "no_blocks.yaml": (2, ("blocks: the list is empty",)),
    "missing_blocks.yaml": (1, ("missing field 'blocks'",)),
    # fields
    "missing_position.yaml": (2, ("block 'a' (blocks[0])", "missing field 'position'")),
    "unknown_field.yaml": (5, ("block 'a' (blocks[0].rotaton)", "unknown field 'rotaton'", "did you mean 'rotation'")),
    "unknown_top_field.yaml": (3, ("unknown field 'sceen'", "did you mean 'scene'")),
    "scene_unknown_field.yaml": (2, ("scene.place_frme", "did you mean 'place_frame'")),
    "duplicate_key.yaml": (5, ("blocks[0]", "duplicate key 'position'")),
    "block_not_mapping.yaml": (2, ("blocks[0]", "expected a mapping (a block)", "got the text 'a'")),
    # values
    "position_length.yaml": (4, ("block 'a' (blocks[0].position)", "expected 3 numbers, got 2")),
    "position_not_number.yaml": (4, ("blocks[0].position[1]", "expected a number, got the text 'zero'")),
    "rotation_not_list.yaml": (5, ("blocks[0].rotation", "expected a list of 3 numbers, got int 90")),
    "scientific_notation.yaml": (5, ("blocks[0].position[2]", "'25e-3'", "write 1.0e-3")),
    "not_finite.yaml": (4, ("blocks[0].position[0]", "expected a finite number, got nan")),
    "boolean_number.yaml": (5, ("blocks[0].rotation[2]", "got a boolean (True)")),
    "id_not_text.yaml": (2, ("blocks[0].id", "expected text, got int 7", "quote it")),
    "approach_up.yaml": (2, ("block 'a' (blocks[0].approach)", "points up")),
    "approach_zero.yaml": (2, ("blocks[0].approach", "must not be zero")),
    "place_frame_tilted.yaml": (2, ("scene.place_frame.rotation", "only yaw may be non-zero")),
    # ids, types, references
    "duplicate_id.yaml": (3, ("block 'a' (blocks[1].id)", "duplicate id 'a' (also blocks[0])")),
    "unknown_type.yaml": (3, ("blocks[0].type", "unknown block type 'rct'", "did you mean 'rect'", "rect, sl")),
    "after_unknown.yaml": (3, ("block 'top' (blocks[1].after[0])", "unknown block 'bse'", "did you mean 'base'")),
    "after_self.yaml": (2, ("block 'base'", "cannot come after itself")),
    "shape_twice.yaml": (2, ("block_types.odd", "exactly one shape", "both 'box' and 'voxels'")),
    "voxels_disconnected.yaml": (2, ("block_types.pair.voxels", "not face-connected")),
    "builtin_redefined.yaml": (2, ("block_types.rect", "'rect' is a built-in type")),
    "mesh_missing.yaml": (2, ("block_types.statue.mesh", "no_such_mesh.stl", "not found")),
    # geometry
    "overlap.yaml": (4, ("blocks 'a' (blocks[0]) and 'b' (blocks[1]) overlap by 20.00 mm",)),
    "overlap_sl.yaml": (5, ("blocks 's0' (blocks[0]) and 's1' (blocks[1]) overlap by 30.00 mm",)),
    "below_table.yaml": (2, ("block 'a'", "5.0 mm below the table surface")),
    "floating.yaml": (3, ("block 'hover' (blocks[1].position)", "no support (floating)", "z = 0.0650 m")),
    "off_table.yaml": (3, ("block 'a'", "no support", "not on the place table")),
    "out_of_reach.yaml": (5, ("block 'far' (blocks[0].position)", "out of the arm's reach", "(1.700, 0.000, 0.025)")),
    # pickup
    "too_few_pockets.yaml": (
        3,
        (
            "scene.pickup",
            "3 blocks but no free pickup pocket",
        ),
    ),
    "pocket_unknown_block.yaml": (3, ("scene.pickup.pockets", "unknown block 'bse'", "did you mean 'base'")),
    "pocket_off_table.yaml": (5, ("block 'a'", "does not fit on the pickup table", "(0.000, -0.300)")),
    # regrasping (issue 18)
    "pickup_rotation_unstable.yaml": (
        5,
        ("block 'tilted' (blocks[0].pickup_rotation)", "not stand a 'rect' block on a stable face", "[0.0, 0.0, 0.0]"),
    ),
    "regrasp_area_not_free.yaml": (4, ("scene.regrasp_area", "is not free: block 'a' (blocks[0])")),
    "regrasp_area_off_table.yaml": (4, ("scene.regrasp_area", "reaches past the place table")),
    "regrasp_no_area.yaml": (3, ("block 'soldier'", "must be regrasped", "scene.regrasp_area")),
    "regrasp_impossible.yaml": (8, ("block 'slab': no regrasp sequence", "on its -z face", "its +x face")),
    # ordering
    "cycle_after.yaml": (2, ("ordering cycle: a -(after)-> b -(after)-> a",)),
    "cycle_support.yaml": (3, ("ordering cycle: base -(support)-> top -(after)-> base",)),
    "cycle_approach.yaml": (4, ("ordering cycle: post -(after)-> slider -(approach)-> post",)),
    "unbuildable.yaml": (
        None,
        ("no construction order keeps every intermediate structure stable", "after [pier]", "adding 'arm'"),
    ),
}

FILES = sorted(p.name for p in HERE.glob("*.yaml"))


def test_corpus_and_table_agree():
    assert len(FILES) >= 25
    assert set(FILES) == set(EXPECTED), set(FILES) ^ set(EXPECTED)


@pytest.mark.parametrize("name", FILES)
def test_invalid_spec_message(name):
    path = HERE / name
    line, fragments = EXPECTED[name]
    with pytest.raises(SpecError) as exc:
        plan_structure(path)
    msg = str(exc.value)
    assert "\n" not in msg
    prefix = f"{path}:{line}: " if line is not None else f"{path}: "
    assert msg.startswith(prefix), msg
    for frag in fragments:
        assert frag in msg, f"{frag!r} not in {msg!r}"


def test_unbuildable_is_an_order_error_too():
    from tamp.errors import OrderError

    with pytest.raises(UnbuildableError) as exc:
        plan_structure(HERE / "unbuildable.yaml")
    assert isinstance(exc.value, OrderError)


@pytest.mark.parametrize("name", FILES)
def test_cli_prints_one_error_line_and_exits_2(name, capsys, tmp_path):
    code = main([str(HERE / name), "--plan-only", "--out", str(tmp_path)])
    out, err = capsys.readouterr()
    assert code == 2
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: {HERE / name}"), err
    assert EXPECTED[name][1][0] in lines[0]
    assert "Traceback" not in err + out
