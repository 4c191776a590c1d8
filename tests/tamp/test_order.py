"""Construction order: topological, every prefix stable, search when the spec order fails."""

from __future__ import annotations

import networkx as nx
import pytest

from tamp.errors import OrderError, SpecError
from tamp.graph import compile_graph
from tamp.order import UnbuildableError, construction_order, find_order
from tamp.spec import load_spec, parse_spec
from tamp.stability import check_stable
from tests.tamp.conftest import SHIPPED, shipped_path


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_order_is_topological_and_every_prefix_stable(name, planned):
    outcome = planned[name]
    order, g = outcome.order.order, outcome.graph
    assert sorted(s.block_id for s in order) == sorted(outcome.structure.ids)
    pos = {s: i for i, s in enumerate(order)}
    for u, v in g.edges:
        assert pos[u] < pos[v], (u, v)
    assert len(outcome.order.checks) == len(order)
    for i, check in enumerate(outcome.order.checks):
        assert check.stable, (name, i, check.describe())
        assert set(check.block_ids) == {s.block_id for s in order[: i + 1]}


def test_spec_order_is_kept_when_it_works(planned):
    for name in ("rect_wall.yaml", "sl_tower.yaml", "rect_pyramid.yaml"):
        res = planned[name].order
        assert [s.block_id for s in res.order] == list(planned[name].structure.ids)
        assert res.first_failure is None and res.backtracks == 0


def test_search_finds_the_counterweight_order(planned):
    res = planned["rect_cantilever.yaml"].order
    assert [s.block_id for s in res.order] == ["pier", "arm", "weight", "tip"]
    f = res.first_failure
    assert f is not None and f.prefix == ("pier", "arm") and f.step == "tip" and not f.result.stable
    # The failing prefix really is unstable on its own.
    s = planned["rect_cantilever.yaml"].structure
    assert not check_stable(s, ["pier", "arm", "tip"]).stable


def test_construction_order_returns_add_block_steps():
    s = load_spec(shipped_path("rect_stack_2.yaml"))
    steps = construction_order(s)
    assert [(st.block_id, st.index) for st in steps] == [("base", 0), ("top", 1)]


def test_no_stable_order_names_the_prefix():
    # arm overhangs pier too far and weight can only come after it.
    s = parse_spec(
        {
            "blocks": [
                {"id": "pier", "type": "rect", "position": [0, 0, 0.025]},
                {"id": "arm", "type": "rect", "position": [0.065, 0, 0.075]},
                {"id": "weight", "type": "rect", "position": [0, 0, 0.125], "rotation": [0, 0, 90]},
            ]
        },
        source="cant.yaml",
    )
    with pytest.raises(UnbuildableError) as exc:
        construction_order(s)
    msg = str(exc.value)
    assert isinstance(exc.value, OrderError) and isinstance(exc.value, SpecError)
    assert msg.startswith("cant.yaml: no construction order keeps every intermediate structure stable")
    assert "after [pier]" in msg and "adding 'arm'" in msg and "'arm' moved" in msg


def test_search_budget_is_respected():
    s = load_spec(shipped_path("rect_cantilever.yaml"))
    with pytest.raises(UnbuildableError, match="gave up .* after 3 stability checks"):
        find_order(s, max_checks=3)


def test_search_checks_each_set_once():
    # The spec order fails at tip; the search then needs only the two new sets.
    s = load_spec(shipped_path("rect_cantilever.yaml"))
    g = compile_graph(s)
    res = find_order(s, g)
    assert res.n_checks == 5  # pier, arm, +tip (fails), +weight, +tip
    assert nx.is_directed_acyclic_graph(g)


def test_results_do_not_depend_on_the_order_of_runs():
    a = load_spec(shipped_path("rect_stack_2.yaml"))
    b = load_spec(shipped_path("rect_cantilever.yaml"))
    first = (find_order(a).order, find_order(b).order)
    second = (find_order(b).order, find_order(a).order)
    assert first == (second[1], second[0])
    r1 = check_stable(b, b.ids)
    check_stable(a, a.ids)
    r2 = check_stable(b, b.ids)
    assert r1 == r2
