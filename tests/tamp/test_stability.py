"""The settle test in PyBullet DIRECT."""

from __future__ import annotations

import pybullet as pb
import pytest

from tamp.spec import load_spec, parse_spec
from tamp.stability import MAX_MOVE, check_stable
from tests.tamp.conftest import shipped_path


def _pair(dx: float):
    return parse_spec(
        {
            "blocks": [
                {"id": "a", "type": "rect", "position": [0, 0, 0.025]},
                {"id": "b", "type": "rect", "position": [dx, 0, 0.075]},
            ]
        }
    )


def test_stack_is_stable():
    r = check_stable(load_spec(shipped_path("rect_stack_2.yaml")), ["base", "top"])
    assert r.stable and r.block_ids == ("base", "top")
    assert r.settled_s == pytest.approx(1.0, abs=1e-9)
    assert all(m.displacement < MAX_MOVE for m in r.motions)
    assert "stable" in r.describe()


def test_overhang_past_the_edge_falls():
    assert check_stable(_pair(0.04), ["a", "b"]).stable
    r = check_stable(_pair(0.06), ["a", "b"])
    assert not r.stable and r.worst.block_id == "b"
    assert [m.block_id for m in r.moved()][-1] == "b"
    assert "'b' moved" in r.describe()


def test_block_without_its_support_falls():
    r = check_stable(load_spec(shipped_path("rect_stack_2.yaml")), ["top"])
    assert not r.stable and r.worst.displacement > 0.01


def test_sl_block_alone_stands_with_its_real_centre_of_mass():
    s = load_spec(shipped_path("sl_tower.yaml"))
    assert check_stable(s, ["s0"]).stable


def test_unknown_id_is_a_key_error():
    with pytest.raises(KeyError):
        check_stable(_pair(0.0), ["a", "zz"])


def test_each_call_disconnects_its_client():
    before = pb.connect(pb.DIRECT)
    pb.disconnect(before)
    check_stable(_pair(0.0), ["a", "b"])
    after = pb.connect(pb.DIRECT)
    pb.disconnect(after)
    # Client ids are reused once freed: the check left no client behind.
    assert after == before
