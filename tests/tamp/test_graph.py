"""The dependency graph: support, approach and after edges, cycles, export."""

from __future__ import annotations

import networkx as nx
import pytest

from tamp.errors import SpecError
from tamp.graph import AddBlock, compile_graph, expand_step, layers, steps_by_id, to_dot, to_png
from tamp.spec import load_spec, parse_spec
from tests.tamp.conftest import REQUIRED_SHIPPED, SHIPPED, shipped_path


def _edges(g):
    return {(u.block_id, v.block_id): d["kinds"] for u, v, d in g.edges(data=True)}


def test_required_specs_are_shipped():
    assert set(REQUIRED_SHIPPED) <= set(SHIPPED)
    mixed = [n for n in SHIPPED if {"rect", "sl"} <= {b.type.name for b in load_spec(shipped_path(n)).blocks}]
    assert mixed, "no shipped spec mixes rect and sl blocks"


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_spec_compiles_to_an_acyclic_graph(name):
    s = load_spec(shipped_path(name))
    g = compile_graph(s)
    assert isinstance(g, nx.DiGraph) and nx.is_directed_acyclic_graph(g)
    assert {n.block_id for n in g.nodes} == set(s.ids)
    assert all(isinstance(n, AddBlock) and s.block(n.block_id).index == n.index for n in g.nodes)
    for n in g.nodes:
        assert expand_step(n) == ("grasp", "transport", "place")
    # Every block off the table rests on something that comes before it.
    for n, d in g.nodes(data=True):
        assert d["supported_by"], n
        for lower in d["supported_by"]:
            if lower != "<table>":
                assert "support" in g.edges[steps_by_id(g)[lower], n]["kinds"]


def test_two_block_stack_edges():
    g = compile_graph(load_spec(shipped_path("rect_stack_2.yaml")))
    e = _edges(g)
    assert e == {("base", "top"): ("support", "approach", "after")}
    base = steps_by_id(g)["base"]
    assert g.nodes[base]["supported_by"] == ("<table>",)
    assert g.edges[base, steps_by_id(g)["top"]]["kind"] == "support"


def test_running_bond_has_two_supports_per_upper_brick():
    g = compile_graph(load_spec(shipped_path("rect_wall.yaml")))
    sup = {}
    for u, v, d in g.edges(data=True):
        if "support" in d["kinds"]:
            sup.setdefault(v.block_id, set()).add(u.block_id)
    assert sup["c2_0"] == {"c1_0", "c1_1"}
    assert sup["c3_1"] == {"c2_0", "c2_1"}
    assert sup["c2_h0"] == {"c1_0"}
    assert "c1_0" not in sup  # on the table


def test_sl_tower_blocks_rest_on_the_two_below():
    g = compile_graph(load_spec(shipped_path("sl_tower.yaml")))
    e = _edges(g)
    for i in range(2, 7):
        assert "support" in e[(f"s{i - 1}", f"s{i}")] and "support" in e[(f"s{i - 2}", f"s{i}")]


def test_side_contact_is_not_support():
    s = parse_spec(
        {
            "blocks": [
                {"id": "a", "type": "rect", "position": [0, 0, 0.025]},
                {"id": "b", "type": "rect", "position": [0.1, 0, 0.025]},
            ]
        }
    )
    assert _edges(compile_graph(s)) == {}


def test_approach_edge_from_a_sideways_approach():
    # b slides in along -x for its last 10 cm, through where c stands: b first.
    s = parse_spec(
        {
            "blocks": [
                {"id": "b", "type": "rect", "position": [0.0, 0, 0.025], "approach": [-1, 0, 0]},
                {"id": "c", "type": "rect", "position": [0.15, 0, 0.025]},
                {"id": "d", "type": "rect", "position": [-0.15, 0, 0.025]},
            ]
        }
    )
    e = _edges(compile_graph(s))
    assert e == {("b", "c"): ("approach",)}


def test_approach_from_above_must_precede_an_overhang():
    # t overhangs the low slab u without touching it: u's way down passes
    # through t, so u must come first, though nothing rests on u.
    s = parse_spec(
        {
            "block_types": {"slab": {"box": [0.1, 0.05, 0.02]}},
            "blocks": [
                {"id": "p", "type": "rect", "position": [0.0, 0, 0.025]},
                {"id": "t", "type": "rect", "position": [0.04, 0, 0.075]},
                {"id": "u", "type": "slab", "position": [0.1, 0, 0.01]},
            ],
        }
    )
    e = _edges(compile_graph(s))
    assert e == {("p", "t"): ("support", "approach"), ("u", "t"): ("approach",)}


def test_cycle_is_named():
    text = (
        "blocks:\n"
        "  - {id: a, type: rect, position: [0, 0, 0.025], after: [b]}\n"
        "  - {id: b, type: rect, position: [0, 0, 0.075]}\n"
    )
    with pytest.raises(SpecError, match=r"^c\.yaml:2: ordering cycle: a -\(support\)-> b -\(after\)-> a;"):
        compile_graph(parse_spec(text, source="c.yaml"))


def test_expand_step_rejects_other_things():
    with pytest.raises(TypeError):
        expand_step("a")  # type: ignore[arg-type]


def test_layers_follow_longest_paths():
    g = compile_graph(load_spec(shipped_path("rect_pyramid.yaml")))
    depth = {n.block_id: i for i, layer in enumerate(layers(g)) for n in layer}
    assert depth["p1_0"] == 0 and depth["p2_0"] == 1 and depth["p4_0"] == 3


def test_dot_export(tmp_path):
    g = compile_graph(load_spec(shipped_path("rect_wall.yaml")))
    text = to_dot(g, tmp_path / "g.dot").read_text()
    assert text.startswith('digraph "rect_wall" {') and text.rstrip().endswith("}")
    assert text.count(" -> ") == g.number_of_edges()
    assert '"c1_0" -> "c2_0"' in text
    assert '"c2_h0" [label="4: c2_h0\\nhalf"];' in text  # dot's own line break
    assert text.count("label=") == g.number_of_nodes() + g.number_of_edges()


def test_png_export(tmp_path):
    g = compile_graph(load_spec(shipped_path("mixed_plinth.yaml")))
    p = to_png(g, tmp_path / "g.png")
    data = p.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
