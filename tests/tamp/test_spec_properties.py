"""Property tests: whatever the input, the loader raises nothing but SpecError.

And for layouts of axis-aligned bricks, where overlap and support are easy to
decide with interval arithmetic, the loader accepts a layout exactly when that
independent check finds it valid.
"""

from __future__ import annotations

import itertools

import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tamp.errors import SpecError
from tamp.spec import parse_spec

SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])

FIELDS = ["name", "blocks", "block_types", "scene", "id", "type", "position", "rotation", "after", "approach",
          "box", "voxels", "unit", "mesh", "place_frame", "pickup", "pockets", "pitch", "size", "center"]  # fmt: skip

TOKENS = ["blocks:", "\n", "  ", "- ", "id: a", "id: b", "type: rect", "type: sl", "position: ", "[0, 0, 0.025]",
          "[0, 0, 0.075]", "rotation: [0, 0, 90]", "after: [a]", "[", "]", "{", "}", ",", ":", "&x ", "*x", "!!binary ",
          "!!python/object ", "~", ".nan", ".inf", "1e400", "'", '"', "#", "---", "...", "? ", "<<: *x", "\t", "0x1F",
          "scene:", "block_types:", "box: [0.1, 0.1, 0.1]", "voxels: [[0, 0, 0]]", "yes", "-1"]  # fmt: skip


def _only_spec_errors(doc: object) -> object | None:
    try:
        return parse_spec(doc)  # type: ignore[arg-type]
    except SpecError as exc:
        assert str(exc) and "\n" not in str(exc)
        return None


scalars = (
    st.none()
    | st.booleans()
    | st.integers(min_value=-(10**30), max_value=10**30)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=10)
    | st.sampled_from(["rect", "sl", "a", "b"])
)
documents = st.recursive(
    scalars,
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.sampled_from(FIELDS) | st.text(max_size=6), inner, max_size=5)
    ),
    max_leaves=25,
)


@SETTINGS
@given(st.text(max_size=200))
def test_random_text(text):
    _only_spec_errors(text)


@SETTINGS
@given(st.lists(st.sampled_from(TOKENS), max_size=40).map("".join))
def test_yaml_like_text(text):
    _only_spec_errors(text)


@SETTINGS
@given(documents)
def test_random_documents_as_data_and_as_yaml(doc):
    _only_spec_errors(doc)
    _only_spec_errors(yaml.safe_dump(doc))


VALID_BLOCK = {"id": "a", "type": "rect", "position": [0.0, 0.0, 0.025], "rotation": [0, 0, 0]}


@SETTINGS
@given(st.sampled_from([*VALID_BLOCK, "after", "approach"]), documents)
def test_one_bad_field_in_a_valid_spec(field, value):
    block = dict(VALID_BLOCK)
    block[field] = value
    _only_spec_errors({"blocks": [block, {"id": "b", "type": "sl", "position": [0.2, 0.0, 0.03]}]})


@SETTINGS
@given(
    st.lists(
        st.tuples(
            st.sampled_from(["rect", "sl", "sl", "rct"]),
            st.floats(-0.5, 0.5),
            st.floats(-0.5, 0.5),
            st.floats(-0.05, 0.4),
            st.tuples(st.sampled_from([0, 90, 180, 270, 45]), st.sampled_from([0, 90, 180]), st.floats(-360, 360)),
        ),
        min_size=1,
        max_size=6,
    )
)
def test_random_layouts(blocks):
    spec = {
        "blocks": [
            {"id": f"b{i}", "type": t, "position": [x, y, z], "rotation": list(rpy)}
            for i, (t, x, y, z, rpy) in enumerate(blocks)
        ]
    }
    _only_spec_errors(spec)


# --------------------------------------------------------------------------- an independent oracle

GRID = 0.025
BRICK = (0.10, 0.05, 0.05)


def _aabb(x, y, z, yaw):
    lx, ly = (BRICK[0], BRICK[1]) if yaw in (0, 180) else (BRICK[1], BRICK[0])
    return ((x - lx / 2, x + lx / 2), (y - ly / 2, y + ly / 2), (z - BRICK[2] / 2, z + BRICK[2] / 2))


def _overlap(a, b):
    return min(min(a[i][1], b[i][1]) - max(a[i][0], b[i][0]) for i in range(3))


def _footprint_shared(a, b):
    return all(min(a[i][1], b[i][1]) - max(a[i][0], b[i][0]) > 1e-9 for i in range(2))


def _oracle_valid(boxes) -> bool:
    if any(b[2][0] < -1e-9 for b in boxes):
        return False
    for a, b in itertools.combinations(boxes, 2):
        if _overlap(a, b) > 1e-9:
            return False
    for b in boxes:
        on_table = abs(b[2][0]) < 1e-9  # the grid stays well inside the 0.8 x 0.8 m table
        on_block = any(abs(o[2][1] - b[2][0]) < 1e-9 and _footprint_shared(o, b) for o in boxes if o is not b)
        if not (on_table or on_block):
            return False
    return True


@SETTINGS
@given(
    st.lists(
        st.tuples(
            st.integers(-4, 4),
            st.integers(-4, 4),
            st.sampled_from([0.025, 0.025, 0.025, 0.075, 0.075, 0.125, 0.1]),
            st.sampled_from([0, 90, 180, 270]),
        ),
        min_size=1,
        max_size=6,
    )
)
def test_brick_layouts_are_accepted_exactly_when_valid(cells):
    placed = [(i * GRID, j * GRID, z, yaw) for i, j, z, yaw in cells]
    spec = {
        "blocks": [
            {"id": f"b{k}", "type": "rect", "position": [x, y, z], "rotation": [0, 0, yaw]}
            for k, (x, y, z, yaw) in enumerate(placed)
        ]
    }
    structure = _only_spec_errors(spec)
    assert (structure is not None) == _oracle_valid([_aabb(*p) for p in placed]), spec
