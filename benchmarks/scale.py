"""Plan time (and optionally sim build wall time) per block against structure size.

    python benchmarks/scale.py [--sizes 10 25 50 100] [--build-sizes 10] [--json F]

The structures are fields of running-bond walls of rectangular bricks (each
wall 0.4 m long, up to ``--courses`` courses of four full bricks, or three
full bricks closed by two half bricks), filled wall by wall and course by
course until they hold the asked number of blocks.  Prints JSON (and writes
it to ``--json``): for each size the order search's time, its stability
checks and backtracks, plan time per block (wall clock and CPU time: load
and validation, graph, order), and, for the sizes in
``--build-sizes``, the sim build's wall time per block and whether it
succeeded.  Not part of the test suite.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

BRICK = (0.10, 0.05, 0.05)
HALF = 0.05


def wall_field_spec(n: int, *, courses: int = 4, spacing: float = 0.12, name: str | None = None) -> dict[str, Any]:
    """A spec (as data) of ``n`` blocks: running-bond walls along y, side by side along x."""
    blocks: list[dict[str, Any]] = []
    per_wall = sum(4 if c % 2 == 0 else 5 for c in range(courses))
    n_walls = -(-n // per_wall)
    x0 = -spacing * (n_walls - 1) / 2.0
    for w in range(n_walls):
        x = round(x0 + w * spacing, 4)
        for c in range(courses):
            z = round(0.025 + 0.05 * c, 4)
            if c % 2 == 0:
                row = [("rect", y) for y in (-0.15, -0.05, 0.05, 0.15)]
            else:
                row = [("half", -0.175), ("rect", -0.1), ("rect", 0.0), ("rect", 0.1), ("half", 0.175)]
            for k, (kind, y) in enumerate(row):
                if len(blocks) == n:
                    break
                blocks.append({"id": f"w{w}_c{c}_{k}", "type": kind, "position": [x, y, z], "rotation": [0, 0, 90]})
    return {
        "name": name or f"wall_field_{n}",
        "block_types": {"half": {"box": [HALF, HALF, HALF]}},
        "scene": {"pickup_table": {"center": [0.0, -0.75, 0.0], "size": [0.8, 0.5]}},
        "blocks": blocks,
    }


def plan_row(n: int, *, courses: int) -> tuple[dict[str, Any], Any]:
    """Plan one structure of ``n`` blocks (load and validate, compile, order); its row and the plan outcome.

    Each stage is timed by the wall clock and by this process's CPU time (on
    a shared machine the CPU time is the fairer figure).
    """
    from tamp.graph import compile_graph
    from tamp.order import find_order
    from tamp.plan import PlanOutcome, batched
    from tamp.spec import parse_spec

    spec = wall_field_spec(n, courses=courses)
    clocks: dict[str, tuple[float, float]] = {}

    def timed(name: str, fn: Any) -> Any:
        c0, t0 = time.process_time(), time.perf_counter()
        value = fn()
        clocks[name] = (time.perf_counter() - t0, time.process_time() - c0)
        return value

    structure = timed("load", lambda: parse_spec(spec, source=f"wall_field_{n}"))
    graph = timed("compile", lambda: compile_graph(structure))
    order = timed("order", lambda: find_order(structure, graph))
    wall = {k: v[0] for k, v in clocks.items()}
    cpu = {k: v[1] for k, v in clocks.items()}
    plan_wall, plan_cpu = sum(wall.values()), sum(cpu.values())
    row = {
        "blocks": n,
        "batches": len(structure.scene.batches()),
        **{f"{k}_s": round(v, 3) for k, v in wall.items()},
        **{f"{k}_cpu_s": round(v, 3) for k, v in cpu.items()},
        "plan_s": round(plan_wall, 3),
        "plan_cpu_s": round(plan_cpu, 3),
        "plan_s_per_block": round(plan_wall / n, 4),
        "plan_cpu_s_per_block": round(plan_cpu / n, 4),
        "stability_checks": order.n_checks,
        "settle_simulations": order.n_settles,
        "backtracks": order.backtracks,
    }
    planned = batched(structure, [st.block_id for st in order.order])
    return row, PlanOutcome(planned, graph, order, {"total_s": plan_wall})


def build_row(outcome: Any) -> dict[str, Any]:
    """Build a planned structure in simulation (scripted placing); wall time and outcome."""
    from tamp.backends.sim import SimBackend
    from tamp.pipeline import BuildOptions, build
    from tamp.sim_scene import build_sim_scene

    s = outcome.structure
    t0 = time.perf_counter()
    with SimBackend(scene_builder=lambda c: build_sim_scene(c, s)) as backend:
        report = build(s, backend, order=outcome.order.order, options=BuildOptions(progress=False))
    wall = time.perf_counter() - t0
    n = len(s.blocks)
    return {
        "build_wall_s": round(wall, 1),
        "build_wall_s_per_block": round(wall / n, 2),
        "build_success": report.success,
        "blocks_placed_ok": sum(1 for b in report.blocks if b.success),
        "max_pos_err_mm": report.max_pos_err_mm,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[10, 25, 50, 100], metavar="N")
    parser.add_argument(
        "--build-sizes",
        type=int,
        nargs="*",
        default=[],
        metavar="N",
        help="also build these sizes in simulation (long: some seconds per block); default none",
    )
    parser.add_argument("--courses", type=int, default=4, help="courses per wall (default 4)")
    parser.add_argument("--json", type=Path, metavar="F", help="write the JSON here too")
    args = parser.parse_args(argv)
    if any(n < 1 or n > 200 for n in args.sizes + args.build_sizes):
        print("error: --sizes and --build-sizes must be between 1 and 200", file=sys.stderr)
        return 2
    if not set(args.build_sizes) <= set(args.sizes):
        print("error: every --build-sizes entry must also be in --sizes", file=sys.stderr)
        return 2
    rows = []
    for n in args.sizes:
        row, outcome = plan_row(n, courses=args.courses)
        if n in args.build_sizes:
            row.update(build_row(outcome))
        rows.append(row)
        print(json.dumps(row), file=sys.stderr, flush=True)
    by_n = {r["blocks"]: r for r in rows}
    out: dict[str, Any] = {"structure": f"wall field, {args.courses} courses", "rows": rows}
    if 25 in by_n and 100 in by_n:
        for key in ("plan_s_per_block", "plan_cpu_s_per_block"):
            out[f"{key}_100_over_25"] = round(by_n[100][key] / by_n[25][key], 2)
    text = json.dumps(out, indent=2)
    print(text)
    if args.json is not None:
        args.json.write_text(text + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
