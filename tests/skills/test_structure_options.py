"""Placing among placed blocks (skills.placing.structure): the flush offset and the leaning release.

The SL block seated on another in an SL tower rests on one 30 mm cube of the
block below, its centre of mass beyond that cube's edge, and stands by
leaning its lower layer on the lower block's upper layer.  Two things decide
whether it lands square (issue 14's last random-structure misses, seeds 26
and 63): the way down must stay clear of *both* faces of the L it goes into,
and it must be let go against the face it leans on, not 0.2-0.4 mm off it.
"""

from __future__ import annotations

import json
import textwrap
from pathlib import Path

import numpy as np
import pytest

from skills.placing.structure import (
    FLUSH_OFFSET,
    flush_offset,
    leans_on_side_faces,
    placed_parts,
    placing_options,
)
from tamp.build import main
from tamp.geometry import face_contact
from tamp.spec import load_spec, parse_spec

TOWER = """\
name: sl_pair
blocks:
- id: lower
  type: sl
  position: [0.07418, 0.03282, 0.03]
  rotation: [0, 0, 228.351]
- id: upper
  type: sl
  position: [0.0966, 0.01288, 0.06]
  rotation: [0, 0, 48.351]
"""


def test_the_flush_offset_stands_off_every_face_not_their_mean() -> None:
    c = FLUSH_OFFSET
    one = flush_offset([np.array([1.0, 0.0, 0.0])])
    np.testing.assert_allclose(one, [-c, 0.0, 0.0])
    a, b = np.array([np.cos(0.3), np.sin(0.3), 0.0]), np.array([-np.sin(0.3), np.cos(0.3), 0.0])
    corner = flush_offset([a, a, b])  # a corner; one face counted twice (two parts touch it)
    assert corner is not None
    for n in (a, b):
        assert -float(n @ corner) == pytest.approx(c)  # off each face by the full clearance
    assert np.linalg.norm(corner) == pytest.approx(c * np.sqrt(2))
    assert flush_offset([a, -a]) is None  # between two faces: no way to stay off both
    assert flush_offset([a, -b, b]) is None


def test_an_sl_block_going_into_the_l_of_the_one_below_clears_both_faces() -> None:
    s = parse_spec(TOWER)
    placed = {"lower": np.asarray(s.world_pose("lower"))}
    opts = placing_options(s, "upper", placed)
    off = np.asarray(opts["offset"])
    T = np.asarray(s.world_pose("upper"))
    held = [p.transformed(T) for p in s.block("upper").type.parts]
    side = set()
    for _, part in placed_parts(s, placed):
        for h in held:
            c = face_contact(h, part, tol=0.001)
            if c is not None and abs(c.normal[2]) < 0.1:
                side.add(tuple(np.round(c.normal, 6)))
    assert len(side) == 2  # the two walls of the L
    # The area-weighted mean the options took before left 0.32 mm to the smaller wall.
    assert min(-float(np.asarray(n) @ off) for n in side) == pytest.approx(FLUSH_OFFSET, abs=1e-9)


def test_leaning_blocks_are_found_and_let_go_flush() -> None:
    s = parse_spec(TOWER)
    lower = {"lower": np.asarray(s.world_pose("lower"))}
    assert not leans_on_side_faces(s, "lower", {})  # on the table, centre of mass well inside
    assert leans_on_side_faces(s, "upper", lower)
    opts = placing_options(s, "upper", lower)
    assert opts["offset_kept"] == 0.0 and opts["release_tol"] < 0.0005
    tower = load_spec(Path(__file__).resolve().parents[2] / "specs" / "sl_tower.yaml")
    placed: dict[str, np.ndarray] = {}
    leaning = []
    for bid in tower.ids:
        leaning.append(leans_on_side_faces(tower, bid, placed))
        placed[bid] = np.asarray(tower.world_pose(bid))
    assert leaning[0] is False and True in leaning and False in leaning[1:]


def test_an_sl_block_seated_on_another_lands_square(tmp_path: Path) -> None:
    """Built in the sim: the upper block within 0.5 deg (it sat 1.1-1.3 deg off, wedged, before)."""
    spec = tmp_path / "sl_pair.yaml"
    spec.write_text(textwrap.dedent(TOWER))
    report = tmp_path / "r.json"
    rc = main([str(spec), "--backend", "sim", "--seed", "26", "--no-progress", "-q",
               "--out", str(tmp_path / "out"), "--report", str(report)])  # fmt: skip
    assert rc == 0
    blocks = {b["id"]: b for b in json.loads(report.read_text())["blocks"]}
    assert blocks["upper"]["success"] and blocks["upper"]["rot_err_deg"] < 0.5
    assert blocks["upper"]["pos_err_mm"] < 0.5 and blocks["lower"]["moved_after_place_mm"] < 0.3
