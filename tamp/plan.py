"""Plan a structure without a robot: load, compile the graph, order, and report.

This is what ``python -m tamp.build SPEC --plan-only`` runs.  The outputs are
a JSON report, the graph in Graphviz dot and as a PNG picture, all written to
one folder.

A structure with more blocks than pickup pockets is built in batches
(:mod:`tamp.scene`): once the order is known the blocks fill the pockets in
construction order, batch after batch, and the planned structure
(:attr:`PlanOutcome.structure`) shows the first batch on the pickup table;
``plan.json`` says which block waits in which pocket in each batch.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import networkx as nx
from tqdm import tqdm

from skills.regrasp import RegraspPlan, plan_all
from tamp.graph import compile_graph, describe_edges, expand_step, mark_regrasps, to_dot, to_png
from tamp.order import OrderResult, find_order
from tamp.spec import Structure, load_spec


@dataclass(frozen=True)
class PlanOutcome:
    """A planned structure: its graph, its order, and how long each stage took (s).

    ``structure`` picks its blocks in construction order, the first batch on
    the pickup table, when there is more than one batch (:func:`batched`).
    ``regrasps``: the blocks that must be re-oriented on the way, their
    put-downs in the regrasp area (:func:`skills.regrasp.plan_regrasps`).
    """

    structure: Structure
    graph: nx.DiGraph
    order: OrderResult
    timings: dict[str, float]
    regrasps: dict[str, RegraspPlan] = dataclasses.field(default_factory=dict)


def plan_structure(spec: str | Path | Structure, *, settle_s: float = 1.0, progress: bool = False) -> PlanOutcome:
    """Load (unless given a ``Structure``), compile and order a structure.

    ``progress`` shows the order search's progress on stderr (where it is a terminal).  Raises
    ``SpecError`` for an invalid spec, ``UnbuildableError`` (an
    ``OrderError``) when no stable order exists and ``RegraspError`` naming
    the block when one that must be re-oriented has no regrasp sequence.
    """
    t0 = time.perf_counter()
    structure = spec if isinstance(spec, Structure) else load_spec(spec)
    t1 = time.perf_counter()
    graph = compile_graph(structure)
    regrasps = plan_all(structure)
    mark_regrasps(graph, {k: len(v) for k, v in regrasps.items()})
    t2 = time.perf_counter()
    # disable=None: no bar where stderr is not a terminal (a log, a pipe), so an error stays one line there
    bar = (
        tqdm(total=len(structure.blocks), desc="order", unit="block", file=sys.stderr, disable=None)
        if progress
        else None
    )

    def show(placed: int, n: int, checks: int) -> None:
        if bar is not None:
            bar.n = placed
            bar.set_postfix_str(f"{checks} checks", refresh=False)
            bar.refresh()

    try:
        order = find_order(structure, graph, settle_s=settle_s, progress=show if bar is not None else None)
        show(len(order.order), len(order.order), order.n_checks)
    finally:
        if bar is not None:
            bar.close()
    t3 = time.perf_counter()
    timings = {"load_s": t1 - t0, "compile_s": t2 - t1, "order_s": t3 - t2, "total_s": t3 - t0}
    return PlanOutcome(batched(structure, [s.block_id for s in order.order]), graph, order, timings, regrasps)


def batched(structure: Structure, order: Sequence[str]) -> Structure:
    """``structure`` picking its blocks in ``order``, its first batch loaded, when it needs more than one batch.

    A structure whose blocks all have pockets of their own is returned as it
    is (its pockets in spec order, whatever the build order).
    """
    if len(structure.scene.batches()) <= 1:
        return structure
    scene = dataclasses.replace(structure.scene, pickup_order=tuple(order), loaded_batch=0)
    return dataclasses.replace(structure, scene=scene)


def with_batch(structure: Structure, batch: int) -> Structure:
    """``structure`` with batch ``batch`` on the pickup table (the other batches' blocks in the store)."""
    return dataclasses.replace(structure, scene=structure.scene.with_batch(batch))


def pickup_plan(structure: Structure) -> dict[str, Any]:
    """Which block waits in which pocket, batch by batch (JSON-ready): pocket numbers index the grid slots."""
    scene = structure.scene
    batches = []
    for i, ids in enumerate(scene.batches()):
        pockets = scene.pocket_assignment()
        batches.append(
            {
                "batch": i,
                "blocks": [
                    {"block": b, "pocket": scene.pocket_index(b), "xy": [round(v, 4) for v in pockets[b]]} for b in ids
                ],
            }
        )
    return {"pockets": scene.capacity + len(scene.pickup.pockets), "batches": batches}


def report_dict(outcome: PlanOutcome) -> dict[str, Any]:
    """The plan as JSON-ready data: blocks, edges, order with each prefix's stability, timings."""
    s, res = outcome.structure, outcome.order
    steps = []
    for i, (step, check) in enumerate(zip(res.order, res.checks, strict=True)):
        worst = check.worst
        steps.append(
            {
                "step": i + 1,
                "block": step.block_id,
                "type": s.block(step.block_id).type.name,
                "skills": list(expand_step(step, outcome.graph)),
                "regrasps": outcome.regrasps[step.block_id].describe() if step.block_id in outcome.regrasps else [],
                "prefix_stable": check.stable,
                "max_displacement_mm": round(worst.displacement * 1000, 3) if worst else 0.0,
                "max_rotation_deg": round(worst.rotation_deg, 3) if worst else 0.0,
            }
        )
    first = res.first_failure
    return {
        "structure": s.name,
        "source": s.source,
        "blocks": len(s.blocks),
        "edges": describe_edges(outcome.graph),
        "order": [st.block_id for st in res.order],
        "steps": steps,
        "search": {
            "stability_checks": res.n_checks,
            "backtracks": res.backtracks,
            "settle_simulations": res.n_settles,
            "spec_order_failed": (
                None
                if first is None
                else {"prefix": list(first.prefix), "step": first.step, "why": first.result.describe()}
            ),
        },
        "pickup": pickup_plan(s),
        "timings_s": {k: round(v, 4) for k, v in outcome.timings.items()},
    }


def write_outputs(outcome: PlanOutcome, out_dir: str | Path) -> dict[str, Path]:
    """Write ``plan.json``, ``graph.dot`` and ``graph.png`` into ``out_dir`` (created).  Returns the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"report": out / "plan.json", "dot": out / "graph.dot", "png": out / "graph.png"}
    to_dot(outcome.graph, paths["dot"])
    to_png(outcome.graph, paths["png"])
    paths["report"].write_text(json.dumps(report_dict(outcome), indent=2) + "\n", encoding="utf-8")
    return paths
