"""Ordering that scales: region checks, the static-equilibrium test, reuse, progress."""

from __future__ import annotations

from tamp.graph import compile_graph
from tamp.order import find_order
from tamp.spec import load_spec, parse_spec
from tamp.stability import ContactModel, check_addition, check_stable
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


def test_equilibrium_decides_a_clear_case_and_the_settle_test_the_rest():
    # Overhang 0.03 m of a 0.10 m brick: clearly standing, no simulation needed.
    s = _pair(0.03)
    r = check_addition(ContactModel(s), ["a"], "b")
    assert r.stable and r.method == "equilibrium" and r.block_ids == ("a", "b")
    # Past the edge (centre of mass 6 cm out on a 5 cm half length): the equilibrium test cannot
    # hold it, the settle simulation decides, and agrees with settling the whole set.
    s = _pair(0.06)
    r = check_addition(ContactModel(s), ["a"], "b")
    assert not r.stable and r.method == "settle" and r.worst.block_id == "b"
    assert not check_stable(s, ["a", "b"]).stable
    # Without its support a block is never in equilibrium.
    m = ContactModel(load_spec(shipped_path("rect_stack_2.yaml")))
    assert not m.equilibrium(["top"]) and m.equilibrium(["base"]) and m.equilibrium(["base", "top"])


def test_the_region_holds_the_load_path_and_what_stands_on_it():
    s = load_spec(shipped_path("rect_cantilever.yaml"))
    m = ContactModel(s)
    # tip rests on arm, arm on pier: adding tip can move all three; weight stands on arm, so it is
    # free too (fixed, it would clamp the arm down).
    free, fixed = m.region({"pier", "arm", "weight", "tip"}, "tip")
    assert free == {"pier", "arm", "weight", "tip"} and not fixed
    free, _ = m.region({"pier", "arm", "tip"}, "tip")
    assert free == {"pier", "arm", "tip"}
    r = check_addition(m, ["pier", "arm"], "tip")
    assert not r.stable and {x.block_id for x in r.moved()} >= {"tip"}


def _field(n_columns: int, height: int):
    blocks = []
    for c in range(n_columns):
        x, y = -0.3 + 0.15 * (c % 5), -0.3 + 0.15 * (c // 5)
        for k in range(height):
            blocks.append(
                {"id": f"c{c}_{k}", "type": "rect", "position": [x, y, 0.025 + 0.05 * k], "rotation": [0, 0, 90 * k]}
            )
    return parse_spec({"blocks": blocks, "scene": {"pickup": {"pitch": 0.12}}}, source="field.yaml")


def test_a_column_is_checked_alone_whatever_else_stands_on_the_table():
    s = _field(10, 3)  # 30 blocks: ten columns, more blocks than pockets
    m = ContactModel(s)
    free, fixed = m.region(set(s.ids), "c7_2")
    assert free == {"c7_0", "c7_1", "c7_2"} and not fixed
    calls = []
    res = find_order(s, compile_graph(s), progress=lambda placed, n, checks: calls.append((placed, n, checks)))
    assert [st.block_id for st in res.order] == list(s.ids)  # the spec order stands
    assert res.n_checks == 30 and res.n_settles == 0 and res.backtracks == 0
    assert [c[2] for c in calls] == list(range(1, 31)) and all(c[1] == 30 for c in calls)
    assert [c[0] for c in calls] == list(range(30))  # the stable prefix before each check


def test_a_region_reached_from_another_prefix_is_not_checked_again():
    # Two columns side by side; whichever order the search takes, adding c1_1 checks the same region.
    s = _field(2, 2)
    m = ContactModel(s)
    assert m.region({"c0_0", "c1_0", "c1_1"}, "c1_1") == m.region({"c0_0", "c0_1", "c1_0", "c1_1"}, "c1_1")
    res = find_order(s)
    assert res.n_checks == 4
