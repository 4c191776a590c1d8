"""Build benchmark: every shipped spec built in simulation, end to end.

    python benchmarks/build.py --json PATH [--specs NAME ...] [--place-policy scripted|td3|ZIP]
                               [--seed S] [--max-attempts N]

For each spec (default: every shipped one, ``specs/*.yaml``) the structure is
planned (:func:`tamp.plan.plan_structure`: graph and a construction order
whose every prefix is stable) and built on a fresh
:class:`tamp.backends.sim.SimBackend` with :func:`tamp.pipeline.build`
(grasp, transport, place per block, the placing controller closed-loop in
the simulation).  Per spec it reports, from the :class:`tamp.report.BuildReport`:
``success`` (every block placed within 5 mm and 3 deg of its target, none
moved more than 1 mm after its placement unless into its seat, the build not stopped), ``blocks``
(placed / total), ``max_pos_err_mm`` and ``max_rot_err_deg`` (worst block,
measured at the end of the build), ``max_disturbance_mm`` (the largest
movement of any placed block after its own placement), ``blocks_failed``,
``blocks_disturbed``, ``blocks_settled``, ``collapsed`` (report format ``report_version``),
``plan_time_s`` (wall-clock planning of the skills, the order search not
included), ``exec_time_s`` (simulated robot time of every trajectory and
of the placing), ``wall_s`` (wall-clock of the whole build, planning the
order included), plus ``order_s`` and the failed blocks' reasons.

Prints a table and the JSON summary, and writes the JSON to ``--json``.
Exit status 0 when every spec built, 1 otherwise.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from skills.placing.config import ESTIMATORS  # noqa: E402
from tamp.backends.sim import SimBackend  # noqa: E402
from tamp.build import resolve_spec, shipped_specs  # noqa: E402
from tamp.pipeline import BuildOptions, build  # noqa: E402
from tamp.plan import plan_structure  # noqa: E402
from tamp.sim_scene import build_sim_scene  # noqa: E402


def build_spec(
    name: str,
    *,
    place_policy: str,
    seed: int,
    max_attempts: int,
    uncertainty: str = "none",
    place_estimator: str | None = None,
) -> dict[str, Any]:
    """Plan and build one spec in simulation; its benchmark record."""
    t0 = time.perf_counter()
    outcome = plan_structure(resolve_spec(name))
    order_s = time.perf_counter() - t0
    structure = outcome.structure
    opts = BuildOptions(max_attempts=max_attempts, place_policy=place_policy, seed=seed, progress=False,
                        uncertainty=uncertainty, place_estimator=place_estimator)  # fmt: skip
    with SimBackend(scene_builder=lambda client: build_sim_scene(client, structure)) as backend:
        report = build(structure, backend, order=outcome.order.order, options=opts)
    wall = time.perf_counter() - t0
    placed = sum(b.success for b in report.blocks)
    return {
        "spec": structure.name,
        "success": bool(report.success),
        "blocks": f"{placed}/{len(report.order)}",
        "blocks_placed": placed,
        "blocks_total": len(report.order),
        "max_pos_err_mm": report.max_pos_err_mm,
        "max_rot_err_deg": report.max_rot_err_deg,
        "max_disturbance_mm": report.max_disturbance_mm,
        "blocks_failed": report.blocks_failed,
        "blocks_disturbed": report.blocks_disturbed,
        "blocks_settled": report.blocks_settled,
        "collapsed": report.collapsed,
        "report_version": report.report_version,
        "plan_time_s": round(report.plan_time_s, 2),
        "exec_time_s": round(report.exec_time_s, 2),
        "wall_s": round(wall, 2),
        "order_s": round(order_s, 2),
        "message": report.message,
        "failed": {b.id: b.reason for b in report.blocks if not b.success},
    }


def _table(rows: list[dict[str, Any]]) -> str:
    head = (f"{'spec':<16}{'ok':<4}{'blocks':>7}{'pos mm':>9}{'rot deg':>9}{'dist mm':>9}"
            f"{'plan s':>8}{'exec s':>8}{'wall s':>8}")  # fmt: skip
    out = [head, "-" * len(head)]
    for r in rows:

        def num(k: str, r: dict[str, Any] = r) -> str:
            return "-" if r[k] is None else f"{r[k]:.2f}"

        out.append(
            f"{r['spec']:<16}{'yes' if r['success'] else 'no':<4}{r['blocks']:>7}{num('max_pos_err_mm'):>9}"
            f"{num('max_rot_err_deg'):>9}{num('max_disturbance_mm'):>9}{r['plan_time_s']:>8.1f}"
            f"{r['exec_time_s']:>8.1f}{r['wall_s']:>8.1f}"
        )
        for bid, why in r["failed"].items():
            out.append(f"    {bid}: {why}")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", type=Path, required=True, metavar="PATH", help="write the JSON summary here")
    ap.add_argument("--specs", nargs="+", metavar="NAME", help="specs to build (default: every shipped spec)")
    ap.add_argument("--place-policy", default="scripted", metavar="POLICY",
                    help="'scripted' (default), 'guarded', 'td3' (the shipped policies)"
                         " or a path to an SB3 zip")  # fmt: skip
    ap.add_argument("--uncertainty", default="none", choices=("none", "cell", "cell_camera"),
                    help="the simulated cell's errors (default: none)")  # fmt: skip
    ap.add_argument("--place-estimator", default=None, choices=ESTIMATORS,
                    help="what a scripted or guarded placer reads (skills.placing.estimate; default: raw)")  # fmt: skip
    ap.add_argument(
        "--seeds",
        type=int,
        default=1,
        metavar="N",
        help="build each spec with seeds SEED..SEED+N-1 (under uncertainty each seed is another cell)",
    )
    ap.add_argument("--seed", type=int, default=0, help="planner seed (default: 0)")
    ap.add_argument("--max-attempts", type=int, default=3, metavar="N", help="tries per block (default: 3)")
    args = ap.parse_args(argv)
    names = args.specs or sorted(Path(n).stem for n in shipped_specs())
    rows = []
    for name in names:
        for seed in range(args.seed, args.seed + args.seeds):
            rows.append(build_spec(name, place_policy=args.place_policy, seed=seed, max_attempts=args.max_attempts,
                                   uncertainty=args.uncertainty, place_estimator=args.place_estimator))  # fmt: skip
            rows[-1]["seed"] = seed
            print(f"{rows[-1]['spec']} seed {seed}: {'ok' if rows[-1]['success'] else 'FAILED'} {rows[-1]['blocks']}",
                  flush=True)  # fmt: skip
    summary = {
        "benchmark": "build",
        "place_policy": args.place_policy,
        "uncertainty": args.uncertainty,
        "place_estimator": args.place_estimator or "none",
        "seed": args.seed,
        "seeds": args.seeds,
        "machine": {"python": platform.python_version(), "platform": platform.platform(), "cpus": os.cpu_count()},
        "all_success": all(r["success"] for r in rows),
        "specs": rows,
    }
    print(_table(rows))
    text = json.dumps(summary, indent=2)
    print(text)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(text + "\n")
    return 0 if summary["all_success"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
