"""Random-structure benchmark: structures nobody tuned, planned and (with --build) built in simulation.

    python benchmarks/random_structures.py --n N --seed S [--build] [--uncertainty P]
                                           [--place-policy C] [--max-blocks K]
                                           [--workers W [--address auto|HOST:PORT]] --json PATH

Structure ``i`` is :func:`tamp.generate.random_spec` with seed ``S + i``
(columns, crossed bricks, SL towers, SL blocks on bricks and running-bond
walls with joints and half bricks, at random places and yaws, mixed in one
spec; each one valid and standing as a whole).  Each is planned
(:func:`tamp.plan.plan_structure`: a construction order whose every prefix
stands) and, with ``--build``, built on a fresh
:class:`tamp.backends.sim.SimBackend` by :func:`tamp.pipeline.build`.
One structure is one call of :func:`run_structure` (no state is shared
between calls, so they can run in parallel): ``--workers W`` spreads the
structures over W Ray workers (:func:`tamp.parallel.map_ordered`; a local
Ray with this machine's cores, or the cluster at ``--address``), in rounds
of W, and gives the serial run's records but for the timings.

Per structure: ``planned``, ``built`` (the build report's success: every
block within 5 mm / 3 deg and none moved more than 1 mm after its
placement, but into its seat), ``built_strict`` (the issue's target: every block within
2 mm / 1 deg at the end, none moved more than 1 mm), the per-block errors,
and the failure reasons.  The summary counts them and groups the failure
reasons by cause (the reason with block ids and numbers taken out).

Prints one line per structure and a table, writes the JSON to ``--json``.
Exit status 0 when every structure built (or planned, without --build), 1
otherwise, 2 for bad arguments.
"""

from __future__ import annotations

import argparse
import collections
import functools
import json
import os
import platform
import re
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from tamp.backends.sim import SimBackend  # noqa: E402
from tamp.errors import TampError  # noqa: E402
from tamp.generate import random_spec, spec_yaml  # noqa: E402
from tamp.parallel import ParallelError, import_ray, init_ray, map_ordered  # noqa: E402
from tamp.pipeline import BuildOptions, build  # noqa: E402
from tamp.plan import plan_structure  # noqa: E402
from tamp.sim_scene import build_sim_scene  # noqa: E402
from tamp.spec import parse_spec  # noqa: E402

STRICT_POS_MM = 2.0
STRICT_ROT_DEG = 1.0
STRICT_MOVED_MM = 1.0


def cause(reason: str) -> str:
    """A failure reason with its block ids, coordinates and numbers taken out, so equal causes group."""
    r = re.sub(r"'[^']*'", "<block>", reason)
    r = re.sub(r"\([^()]*\d[^()]*\)", "", r)  # parenthesised numbers: distances, coordinates
    r = re.sub(r"-?\d+(\.\d+)?", "N", r)
    return " ".join(r.split())


def run_structure(
    seed: int,
    *,
    build_it: bool = False,
    place_policy: str = "scripted",
    uncertainty: str = "none",
    max_attempts: int = 3,
    max_blocks: int = 10,
    spec_dir: Path | None = None,
) -> dict[str, Any]:
    """Generate, plan and optionally build the random structure of ``seed``; its benchmark record.

    ``spec_dir``: where to write the generated spec (``random_<seed>.yaml``), if anywhere.
    """
    t0 = time.perf_counter()
    spec = random_spec(seed, max_blocks=max_blocks)
    gen_s = time.perf_counter() - t0
    if spec_dir is not None:
        spec_dir.mkdir(parents=True, exist_ok=True)
        (spec_dir / f"random_{seed}.yaml").write_text(spec_yaml(spec))
    structure = parse_spec(spec, source=f"<random structure {seed}>")
    types = {b.id: b.type.name for b in structure.blocks}
    rec: dict[str, Any] = {"seed": seed, "description": spec["description"], "blocks_total": len(types),
                           "types": dict(collections.Counter(types.values())), "generate_s": round(gen_s, 2),
                           "planned": False, "built": None, "built_strict": None, "failures": []}  # fmt: skip
    t1 = time.perf_counter()
    try:
        outcome = plan_structure(structure)
    except TampError as exc:
        rec["order_s"] = round(time.perf_counter() - t1, 2)
        rec["failures"].append({"block": None, "stage": "plan", "reason": " ".join(str(exc).split())})
        return rec
    rec["planned"] = True
    rec["order_s"] = round(time.perf_counter() - t1, 2)
    if not build_it:
        return rec
    opts = BuildOptions(max_attempts=max_attempts, place_policy=place_policy, seed=seed, progress=False,
                        uncertainty=uncertainty)  # fmt: skip
    t2 = time.perf_counter()
    with SimBackend(scene_builder=lambda client: build_sim_scene(client, structure)) as backend:
        report = build(structure, backend, order=outcome.order.order, options=opts)
    rec["build_wall_s"] = round(time.perf_counter() - t2, 2)
    rec["built"] = bool(report.success)
    rec["blocks_placed"] = sum(b.success for b in report.blocks)
    rec["max_pos_err_mm"] = report.max_pos_err_mm
    rec["max_rot_err_deg"] = report.max_rot_err_deg
    rec["max_disturbance_mm"] = report.max_disturbance_mm
    rec["repairs"] = sum(b.repairs for b in report.blocks)
    rec["message"] = report.message
    rec["blocks"] = [{"id": b.id, "type": types[b.id], "success": b.success, "pos_err_mm": b.pos_err_mm,
                      "rot_err_deg": b.rot_err_deg, "moved_after_place_mm": b.moved_after_place_mm,
                      "attempts": b.attempts, "repairs": b.repairs, "reason": b.reason,
                      "repair_reasons": b.repair_reasons,
                      "skills": [] if b.success and not b.repairs else
                      [f"{s.name}: {'ok' if s.success else s.reason}" for s in b.skills]}
                     for b in report.blocks]  # fmt: skip
    strict = len(report.blocks) == len(types) and not report.message
    for b in report.blocks:
        ok = (b.pos_err_mm is not None and b.pos_err_mm <= STRICT_POS_MM and b.rot_err_deg is not None
              and b.rot_err_deg <= STRICT_ROT_DEG and (b.moved_after_place_mm or 0.0) <= STRICT_MOVED_MM)  # fmt: skip
        strict = strict and ok
        if not b.success:
            stage = b.reason.split(":", 1)[0] if ":" in b.reason else "accuracy"
            rec["failures"].append({"block": b.id, "type": types[b.id], "stage": stage, "reason": b.reason})
    rec["built_strict"] = strict
    not_reached = [bid for bid in report.order if bid not in {b.id for b in report.blocks}]
    if not_reached:
        rec["not_reached"] = not_reached
    return rec


def summarize(rows: list[dict[str, Any]], *, build_it: bool) -> dict[str, Any]:
    """Counts over the structures and the failure reasons grouped by cause (structures per cause)."""
    by_cause: collections.Counter[str] = collections.Counter()
    for r in rows:
        for c in {f"{f['stage']}: {cause(f['reason'])}" for f in r["failures"]}:
            by_cause[c] += 1
    out: dict[str, Any] = {
        "structures": len(rows),
        "blocks": sum(r["blocks_total"] for r in rows),
        "planned": sum(r["planned"] for r in rows),
    }
    if build_it:
        out["built"] = sum(bool(r["built"]) for r in rows)
        out["built_strict"] = sum(bool(r["built_strict"]) for r in rows)
        out["blocks_placed"] = sum(r.get("blocks_placed", 0) for r in rows)
        out["repairs"] = sum(r.get("repairs", 0) for r in rows)
        errs = [b["pos_err_mm"] for r in rows for b in r.get("blocks", []) if b["pos_err_mm"] is not None]
        if errs:
            errs.sort()
            out["block_pos_err_mm"] = {"median": errs[len(errs) // 2], "p95": errs[int(0.95 * (len(errs) - 1))],
                                       "max": errs[-1]}  # fmt: skip
    out["failure_causes"] = dict(by_cause.most_common())
    return out


def _table(rows: list[dict[str, Any]], summary: dict[str, Any], build_it: bool) -> str:
    lines = [f"{'seed':>5} {'blocks':>6} {'plan':>5} {'built':>6} {'strict':>6} {'pos mm':>7} {'dist mm':>8}"
             "  structure"]  # fmt: skip
    for r in rows:

        def f(k: str, r: dict[str, Any] = r) -> str:
            v = r.get(k)
            return "-" if v is None else (("yes" if v else "no") if isinstance(v, bool) else f"{v:.2f}")

        lines.append(f"{r['seed']:>5} {r['blocks_total']:>6} {f('planned'):>5} {f('built'):>6} "
                     f"{f('built_strict'):>6} {f('max_pos_err_mm'):>7} {f('max_disturbance_mm'):>8}  "
                     f"{r['description'].split(': ', 1)[-1].split(' (')[0]}")  # fmt: skip
    lines.append(f"planned {summary['planned']}/{summary['structures']}"
                 + (f", built {summary['built']}, strict {summary['built_strict']}" if build_it else ""))  # fmt: skip
    for c, k in summary["failure_causes"].items():
        lines.append(f"  {k:>3} x {c}")
    return "\n".join(lines)


def _summary_record(args: argparse.Namespace, argv: list[str] | None, rows: list[dict[str, Any]],
                    *, wall_s: float) -> dict[str, Any]:  # fmt: skip
    return {
        "benchmark": "random_structures",
        "command": "python benchmarks/random_structures.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "n": args.n,
        "seed": args.seed,
        "build": args.build,
        "place_policy": args.place_policy,
        "uncertainty": args.uncertainty,
        "max_blocks": args.max_blocks,
        "workers": args.workers,
        "address": args.address,
        "machine": {"python": platform.python_version(), "platform": platform.platform(), "cpus": os.cpu_count()},
        "wall_s": round(wall_s, 1),
        "summary": summarize(rows, build_it=args.build),
        "structures": rows,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=10, metavar="N", help="number of structures (default: 10)")
    ap.add_argument("--seed", type=int, default=0, metavar="S", help="seed of the first structure (default: 0)")
    ap.add_argument("--build", action="store_true", help="also build each planned structure in simulation")
    ap.add_argument("--uncertainty", default="none", choices=("none", "cell", "cell_camera"),
                    help="the simulated cell's errors (default: none)")  # fmt: skip
    ap.add_argument("--place-policy", default="scripted", metavar="C",
                    help="'scripted' (default), 'guarded', 'td3' or a path to an SB3 zip")  # fmt: skip
    ap.add_argument("--max-attempts", type=int, default=3, metavar="N", help="tries per block (default: 3)")
    ap.add_argument("--max-blocks", type=int, default=10, metavar="K", help="most blocks a structure (default: 10)")
    ap.add_argument("--specs-out", type=Path, metavar="DIR", help="also write each generated spec here")
    ap.add_argument("--workers", type=int, default=1, metavar="W",
                    help="structures at once, on Ray workers (default: 1, serial, no Ray)")  # fmt: skip
    ap.add_argument("--address", metavar="A",
                    help="Ray cluster to run on: 'auto' or HOST:PORT (default: a local Ray)")  # fmt: skip
    ap.add_argument("--json", type=Path, required=True, metavar="PATH", help="write the JSON here")
    args = ap.parse_args(argv)
    if args.n < 1:
        ap.error("--n: give at least 1 structure")
    if args.workers < 1:
        ap.error(f"--workers must be at least 1, got {args.workers}")
    if not 1 <= args.max_blocks <= 24:
        ap.error("--max-blocks: give 1 to 24 (the default scene has 24 pickup pockets)")
    one = functools.partial(run_structure, build_it=args.build, place_policy=args.place_policy,
                            uncertainty=args.uncertainty, max_attempts=args.max_attempts,
                            max_blocks=args.max_blocks, spec_dir=args.specs_out)  # fmt: skip
    parallel = args.workers > 1 or args.address is not None
    seeds = list(range(args.seed, args.seed + args.n))
    step = args.workers if parallel else 1
    rows: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    started = False
    try:
        if parallel:
            started = init_ray(args.address)  # once for the run, not once per round
        for i in range(0, len(seeds), step):
            batch = seeds[i : i + step]
            got = map_ordered(one, batch, workers=args.workers, address=args.address)  # serial: a plain loop
            for seed, r in zip(batch, got, strict=True):
                rows.append(r)
                state = "built" if r["built"] else ("planned" if r["planned"] and not args.build else "FAILED")
                print(f"seed {seed}: {r['blocks_total']} blocks, {state}"
                      + "".join(f"; {f['block']}: {f['reason']}" for f in r["failures"][:3]), flush=True)  # fmt: skip
            # Written after every round, so that a long run that is stopped still leaves its results.
            summary = _summary_record(args, argv, rows, wall_s=time.perf_counter() - t0)
            args.json.parent.mkdir(parents=True, exist_ok=True)
            tmp = args.json.with_suffix(args.json.suffix + ".tmp")
            tmp.write_text(json.dumps(summary, indent=2) + "\n")
            tmp.replace(args.json)
    except ParallelError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    finally:
        if started:
            import_ray().shutdown()
    print(_table(rows, summary["summary"], args.build))
    s = summary["summary"]
    return 0 if (s["built"] if args.build else s["planned"]) == s["structures"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
