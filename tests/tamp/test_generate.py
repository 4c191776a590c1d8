"""tamp.generate: random structures are valid specs that stand, vary with the seed, and mix every motif."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tamp.generate import MOTIFS, draw_motif, random_spec, spec_yaml, stands
from tamp.spec import parse_spec


@pytest.fixture(scope="module")
def specs() -> dict[int, dict]:
    return {seed: random_spec(seed) for seed in (0, 1)}


def test_a_random_spec_loads_stands_and_is_repeatable(specs):
    for seed, spec in specs.items():
        s = parse_spec(spec_yaml(spec), source=f"random_{seed}.yaml")  # the YAML round trip a user would load
        assert 1 <= len(s.blocks) <= 10
        assert stands(s)
    assert random_spec(1) == specs[1]
    assert specs[0]["blocks"] != specs[1]["blocks"]


def test_yaws_are_any_and_positions_spread(specs):
    yaws = [b["rotation"][2] for spec in specs.values() for b in spec["blocks"]]
    assert any(abs(y % 90.0) > 1.0 and abs(y % 90.0) < 89.0 for y in yaws)  # not only multiples of 90 deg
    xy = np.array([b["position"][:2] for spec in specs.values() for b in spec["blocks"]])
    assert np.ptp(xy[:, 0]) > 0.05 and np.ptp(xy[:, 1]) > 0.05


@pytest.mark.parametrize("kind", MOTIFS)
def test_every_motif_alone_at_an_odd_yaw_is_valid_and_stands(kind):
    spec = random_spec(3, kinds=(kind,), max_motifs=1)
    s = parse_spec(spec)
    assert {b["id"].split("_", 1)[1].rsplit("_", 1)[0] for b in spec["blocks"]} == {kind}
    assert stands(s)


def test_a_wall_has_joints_and_half_bricks_flush_with_its_ends():
    rng = np.random.default_rng(5)
    walls = [draw_motif(rng, "wall") for _ in range(20)]
    tall = [w for w in walls if max(z for (_x, _y, z), _yaw, _t in w.parts) > 0.05]
    assert tall, "some walls have a second course"
    for w in tall:
        halves = [y for (_x, y, z), _yaw, t in w.parts if t == "half"]
        assert len(halves) == 2 and halves[0] == pytest.approx(-halves[1])
        bottom = sorted(y for (_x, y, z), _yaw, t in w.parts if z < 0.03)
        gaps = {round(b - a - 0.10, 6) for a, b in zip(bottom, bottom[1:], strict=False)}
        assert len(gaps) == 1 and 0.0 <= gaps.pop() <= 0.002  # one joint width per wall, 0-2 mm
        end = bottom[-1] + 0.05
        assert max(halves) + 0.025 == pytest.approx(end)


def test_a_structure_that_does_not_stand_is_told_apart():
    # A brick on a brick, pushed 40 mm over its edge: the loader accepts it (it is supported), it falls.
    falls = parse_spec({"blocks": [{"id": "a", "type": "rect", "position": [0.0, 0.0, 0.025]},
                                   {"id": "b", "type": "rect", "position": [0.09, 0.0, 0.075]}]})  # fmt: skip
    assert not stands(falls)


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="unknown motif 'arch'"):
        random_spec(0, kinds=("arch",))
    with pytest.raises(RuntimeError, match="no valid, stable random structure"):
        random_spec(0, half_extent=(0.05, 0.05), max_tries=3)  # nothing fits in 0.1 x 0.1 m


def test_motif_radius_holds_its_footprint():
    rng = np.random.default_rng(0)
    for kind in MOTIFS:
        mo = draw_motif(rng, kind)
        for (x, y, _z), _yaw, _t in mo.parts:
            assert math.hypot(x, y) < mo.radius
