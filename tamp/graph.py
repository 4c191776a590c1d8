"""The dependency graph of a structure: which block must be placed before which.

Nodes are :class:`AddBlock` steps.  An edge ``a -> b`` means "add ``a``
before ``b``", with the attribute ``kind`` saying why:

- ``"support"``: ``b`` rests on ``a`` (a face contact between their target
  poses whose normal is within 60 degrees of vertical);
- ``"approach"``: ``a``'s approach path (down from above, then along its
  ``approach`` direction) sweeps through ``b``, so ``b`` must not be there yet;
- ``"after"``: the spec says so (``after:``).

An edge with several reasons keeps the first of support, approach, after in
``kind`` and all of them in ``kinds``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import networkx as nx

from skills.sequence import SKILL_NAMES, step_skill_names
from tamp import analysis
from tamp.errors import SpecError
from tamp.structure import Structure

EDGE_KINDS = ("support", "approach", "after")
SKILLS = SKILL_NAMES  # the expansion of a step lives in skills.sequence


@dataclass(frozen=True, order=True)
class AddBlock:
    """The step that adds one block: its id and its index in the spec."""

    block_id: str
    index: int

    def __str__(self) -> str:
        return self.block_id


def expand_step(step: AddBlock, graph: nx.DiGraph | None = None) -> tuple[str, ...]:
    """Names of the skills that carry out a step, in order (:data:`skills.sequence.SKILL_NAMES`, after a
    grasp, transport and put_down per regrasp where ``graph``'s node says ``regrasps``, see
    :func:`mark_regrasps`)."""
    if not isinstance(step, AddBlock):
        raise TypeError(f"expected an AddBlock, got {type(step).__name__}")
    n = int(graph.nodes[step].get("regrasps", 0)) if graph is not None and step in graph else 0
    return step_skill_names(n)


def mark_regrasps(graph: nx.DiGraph, put_downs: dict[str, int]) -> None:
    """Record on each step's node how many put-downs in the regrasp area it needs (node attribute ``regrasps``)."""
    for n in graph.nodes:
        graph.nodes[n]["regrasps"] = int(put_downs.get(n.block_id, 0))


def compile_graph(structure: Structure) -> nx.DiGraph:
    """Build the dependency graph of a structure.

    Node attributes: ``block_id``, ``type`` (type name), ``position`` (place
    frame, m), ``supported_by`` (ids, ``"<table>"`` for the table).  Graph
    attributes: ``name`` and ``source`` of the structure.  Raises
    ``SpecError`` naming the cycle when the constraints contradict each other.
    """
    layout = analysis.Layout(structure)
    g: nx.DiGraph = nx.DiGraph(name=structure.name, source=structure.source)
    steps = {b.id: AddBlock(b.id, b.index) for b in structure.blocks}
    sups = analysis.supports(layout)
    supported_by: dict[str, list[str]] = {b.id: [] for b in structure.blocks}
    for sup in sups:
        supported_by[sup.upper].append(sup.lower)
    for b in structure.blocks:
        g.add_node(
            steps[b.id],
            block_id=b.id,
            type=b.type.name,
            position=b.position,
            supported_by=tuple(supported_by[b.id]),
        )
    for sup in sups:
        if sup.lower != analysis.TABLE:
            _add_edge(g, steps[sup.lower], steps[sup.upper], "support")
    for bid, hits in analysis.approach_blockers(layout).items():
        for other in hits:
            _add_edge(g, steps[bid], steps[other], "approach")
    for b in structure.blocks:
        for a in b.after:
            _add_edge(g, steps[a], steps[b.id], "after")
    _check_acyclic(g, structure)
    return g


def _add_edge(g: nx.DiGraph, a: AddBlock, b: AddBlock, kind: str) -> None:
    if g.has_edge(a, b):
        kinds = set(g.edges[a, b]["kinds"]) | {kind}
        ordered = tuple(k for k in EDGE_KINDS if k in kinds)
        g.edges[a, b].update(kind=ordered[0], kinds=ordered)
    else:
        g.add_edge(a, b, kind=kind, kinds=(kind,))


def _check_acyclic(g: nx.DiGraph, structure: Structure) -> None:
    try:
        cycle = nx.find_cycle(g)
    except nx.NetworkXNoCycle:
        return
    first = cycle[0][0]
    text = first.block_id + "".join(f" -({g.edges[u, v]['kind']})-> {v.block_id}" for u, v in cycle)
    raise SpecError(
        f"{structure.where(first.block_id)}: ordering cycle: {text}; "
        "no order can satisfy it: remove an 'after' entry or change an 'approach' direction"
    )


def steps_by_id(graph: nx.DiGraph) -> dict[str, AddBlock]:
    """The graph's steps keyed by block id."""
    return {n.block_id: n for n in graph.nodes}


# --------------------------------------------------------------------------- export

_DOT_STYLE = {
    "support": 'color="#1f77b4", style=solid',
    "approach": 'color="#d62728", style=dashed',
    "after": 'color="#2ca02c", style=dotted',
}
_PNG_COLOUR = {"support": "#1f77b4", "approach": "#d62728", "after": "#2ca02c"}
_PNG_STYLE: dict[str, Literal["-", "--", ":"]] = {"support": "-", "approach": "--", "after": ":"}


def _esc(s: str) -> str:
    return s.replace("\\", "\\\\").replace('"', '\\"')


def _q(*lines: str) -> str:
    """A dot string literal; several arguments become lines of a label."""
    return '"' + "\\n".join(_esc(x) for x in lines) + '"'


def to_dot(graph: nx.DiGraph, path: str | Path) -> Path:
    """Write the graph in Graphviz dot format; edge colour and style show the kind.  Returns the path."""
    p = Path(path)
    name = str(graph.graph.get("name", "structure"))
    lines = [f"digraph {_q(name)} {{", "  rankdir=BT;", '  node [shape=box, style=rounded, fontname="Helvetica"];']
    for n in sorted(graph.nodes, key=lambda s: s.index):
        d = graph.nodes[n]
        extra = (f"regrasp x{d['regrasps']}",) if d.get("regrasps") else ()
        lines.append(f"  {_q(n.block_id)} [label={_q(f'{n.index}: {n.block_id}', str(d.get('type', '')), *extra)}];")
    for u, v, d in sorted(graph.edges(data=True), key=lambda e: (e[0].index, e[1].index)):
        label = "+".join(d.get("kinds", (d["kind"],)))
        lines.append(f"  {_q(u.block_id)} -> {_q(v.block_id)} [{_DOT_STYLE[d['kind']]}, label={_q(label)}];")
    lines.append("}")
    p.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return p


def layers(graph: nx.DiGraph) -> list[list[AddBlock]]:
    """Steps grouped by depth (longest path from a step with no predecessor), each by index."""
    depth: dict[AddBlock, int] = {}
    for n in nx.lexicographical_topological_sort(graph, key=lambda s: s.index):
        depth[n] = max((depth[p] + 1 for p in graph.predecessors(n)), default=0)
    out: list[list[AddBlock]] = [[] for _ in range(max(depth.values(), default=-1) + 1)]
    for n, d in depth.items():
        out[d].append(n)
    return [sorted(layer, key=lambda s: s.index) for layer in out]


def to_png(graph: nx.DiGraph, path: str | Path, *, dpi: int = 120) -> Path:
    """Draw the graph to a PNG with matplotlib: bottom-up layers, edges coloured by kind.

    Edges implied by others (not in the transitive reduction) are drawn faint.
    Returns the path.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    p = Path(path)
    rows = layers(graph)
    width = max((len(r) for r in rows), default=1)
    pos: dict[AddBlock, tuple[float, float]] = {}
    for y, row in enumerate(rows):
        for i, n in enumerate(row):
            pos[n] = (i - (len(row) - 1) / 2.0, float(y))
    direct = set(nx.transitive_reduction(graph).edges) if graph.number_of_nodes() else set()
    fig = Figure(figsize=(max(6.0, 1.4 * width + 2.5), max(3.5, 0.9 * len(rows) + 1.5)))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    for u, v, d in graph.edges(data=True):
        (x0, y0), (x1, y1) = pos[u], pos[v]
        span = abs(y1 - y0)
        # Bend edges that would run through the nodes between their ends.
        rad = 0.0 if span <= 1 else min(0.6, 0.12 * span) * (1 if (u.index + v.index) % 2 else -1)
        faint = (u, v) not in direct
        ax.annotate(
            "",
            xy=(x1, y1),
            xytext=(x0, y0),
            arrowprops={
                "arrowstyle": "-|>",
                "color": _PNG_COLOUR[d["kind"]],
                "linestyle": _PNG_STYLE[d["kind"]],
                "alpha": 0.25 if faint else 0.95,
                "shrinkA": 12,
                "shrinkB": 12,
                "connectionstyle": f"arc3,rad={rad}",
                "lw": 0.8 if faint else 1.6,
            },
        )
    for n, (tx, ty) in pos.items():
        turns = graph.nodes[n].get("regrasps")
        ax.text(
            tx,
            ty,
            f"{n.index}: {n.block_id}" + (f"\nregrasp x{turns}" if turns else ""),
            ha="center",
            va="center",
            fontsize=9,
            bbox={"boxstyle": "round,pad=0.35", "fc": "#fdf3e1", "ec": "#8a6d3b"},
        )
    handles = [Line2D([0], [0], color=_PNG_COLOUR[k], linestyle=_PNG_STYLE[k], label=k) for k in EDGE_KINDS]
    handles.append(Line2D([0], [0], color="grey", alpha=0.3, lw=0.8, label="implied by others"))
    ax.legend(handles=handles, loc="upper right", fontsize=8, frameon=False)
    ax.set_xlim(-width / 2.0 - 0.8, width / 2.0 + 0.8)
    ax.set_ylim(-0.6, len(rows) - 0.4)
    ax.set_axis_off()
    name = graph.graph.get("name", "structure")
    ax.set_title(f"{name}: arrows point from a block to blocks that must come after it", fontsize=9, loc="left")
    fig.tight_layout()
    fig.savefig(p, dpi=dpi)
    return p


def describe_edges(graph: nx.DiGraph) -> list[str]:
    """Edges as ``"a -> b (support)"`` lines, by the steps' indices."""
    return [
        f"{u.block_id} -> {v.block_id} ({'+'.join(d['kinds'])})"
        for u, v, d in sorted(graph.edges(data=True), key=lambda e: (e[0].index, e[1].index))
    ]
