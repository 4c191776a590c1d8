"""Trajectory timing benchmark: rest-to-rest ruckig vs toppra through the via points, per shipped build.

    python benchmarks/timing.py --json PATH [--specs NAME ...] [--seed S] [--build] [--max-attempts N]

Each spec (default: every shipped one) is planned (:func:`tamp.plan.plan_structure`)
and, block by block in the construction order, its grasp and transport are
planned with ``timing="toppra"`` (plan only: each block is then put at its
target in the planning world and the next grasp starts where the transport
ended, above it; the pickup batches are refilled as in a build; placing is
not planned).  With ``--build`` the spec is built in simulation instead
(:class:`tamp.backends.sim.SimBackend`, :func:`tamp.pipeline.build`,
``BuildOptions(timing="toppra")``; much slower).  Every free-space motion of
grasp and transport with several segments is timed by toppra
(:mod:`skills.timing`) and re-checked, rest to rest where that fails.
Every trajectory is recorded: the ones timed with
``time_path`` carry the duration of *both* timings of the same checked path
(``timing_stats``), so the two sums are over identical paths; the others
(lifts, approaches, placing motions: one straight segment each, the same
either way) count the same in both.

Per spec: ``rest_to_rest_s`` and ``toppra_s`` (s, the sum of every
trajectory's duration under each timing; placing's closed-loop control
time is not in it), ``saved_s`` and ``saved_pct``; ``multi_segment`` (how
many motions had several segments), ``toppra_used`` and ``fallbacks`` (with
their reasons); ``rest_to_rest_ms`` and ``toppra_ms`` (mean wall-clock
per multi-segment motion to time it, toppra's including its re-check and
any retry); ``limit_violations``: trajectories that fail
:func:`tamp.backends.validation.validate_trajectory` or whose samples
break the velocity or acceleration limits (must be 0); the build's
``success`` and ``blocks`` (planned, or built), ``exec_time_s`` (``--build``:
the simulated build's robot time).  Prints a table and the JSON
and writes the JSON to ``--json``.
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

import numpy as np  # noqa: E402

from robots.models import UR10  # noqa: E402
from skills.grasp import GraspSkill  # noqa: E402
from skills.sequence import add_block_skills  # noqa: E402
from tamp.backends.sim import SimBackend  # noqa: E402
from tamp.backends.validation import validate_limits, validate_trajectory  # noqa: E402
from tamp.build import resolve_spec, shipped_specs  # noqa: E402
from tamp.errors import TrajectoryRejected  # noqa: E402
from tamp.pipeline import BuildEvent, BuildOptions, build  # noqa: E402
from tamp.plan import plan_structure, with_batch  # noqa: E402
from tamp.sim_scene import build_sim_scene  # noqa: E402
from tamp.world import BuildState, PlanningWorld  # noqa: E402


def _violation(traj: Any) -> str | None:
    try:
        validate_trajectory(traj, traj.q[0], model=UR10)
        validate_limits(traj.t, traj.qd, traj.qdd, vel_max=np.asarray(UR10.vel_max), acc_max=np.asarray(UR10.acc_max))
    except TrajectoryRejected as exc:
        return str(exc)
    return None


def plan_only(
    structure: Any, order: list[str], *, seed: int, max_attempts: int
) -> tuple[list[tuple[str, str, Any]], list[str]]:
    """Grasp and transport of every block in ``order``, planned with toppra timing; (trajectories, failures)."""
    trajs: list[tuple[str, str, Any]] = []
    failed: list[str] = []
    scene = structure.scene
    loaded = scene.loaded_batch if len(scene.batches()) > 1 else None
    world = PlanningWorld(structure)
    state = BuildState()
    try:
        for bid in order:
            if loaded is not None and scene.batch_of(bid) != loaded:
                loaded = scene.batch_of(bid)
                world.close()
                world = PlanningWorld(with_batch(structure, loaded))
            q_end, why = state.q, ""
            for attempt in range(max_attempts):  # the build's seeds per attempt (tamp.pipeline)
                world.sync(state)
                skills = add_block_skills(seed=seed + 101 * attempt, place=None, timing="toppra")  # type: ignore[arg-type]
                g = skills.grasp.plan(world, state, bid)
                if not g:
                    why = f"{bid} grasp: {g.reason}"
                    continue
                held = GraspSkill.next_state(g)
                held_state = BuildState(dict(state.placed), held.held, held.q, held.T_tcp_held)
                world.sync(held_state)
                tr = skills.transport.plan(world, held_state, bid, grasp=g)
                if not tr:
                    why = f"{bid} transport: {tr.reason}"
                    continue
                trajs += [(bid, "grasp", t) for t in g.trajectories]
                trajs += [(bid, "transport", t) for t in tr.trajectories]
                q_end, why = tuple(float(x) for x in tr.trajectories[-1].q[-1]), ""
                break
            if why:
                failed.append(why)
            placed = {**state.placed, bid: np.asarray(structure.world_pose(bid), dtype=float)}
            state = BuildState(placed, None, q_end, None)
    finally:
        world.close()
    return trajs, failed


def time_spec(name: str, *, seed: int, max_attempts: int, sim: bool) -> dict[str, Any]:
    """One spec with toppra timing (planned, or built in simulation); both timings' sums over its trajectories."""
    t0 = time.perf_counter()
    outcome = plan_structure(resolve_spec(name))
    structure = outcome.structure
    trajs: list[tuple[str, str, Any]] = []

    def on_event(ev: BuildEvent) -> None:
        if ev.kind == "trajectory":
            trajs.append((str(ev.block), str(ev.skill), ev.data["trajectory"]))

    if sim:
        opts = BuildOptions(max_attempts=max_attempts, seed=seed, progress=False, timing="toppra", on_event=on_event)
        with SimBackend(scene_builder=lambda client: build_sim_scene(client, structure)) as backend:
            report = build(structure, backend, order=outcome.order.order, options=opts)
        success, placed, message = bool(report.success), sum(b.success for b in report.blocks), report.message
        exec_s: float | None = round(report.exec_time_s, 2)
    else:
        ids = [s.block_id for s in outcome.order.order]
        trajs, failed = plan_only(structure, ids, seed=seed, max_attempts=max_attempts)
        success, placed, message, exec_s = not failed, len(ids) - len(failed), "; ".join(failed), None
    rr = tp = 0.0
    multi = used = 0
    rr_ms: list[float] = []
    tp_ms: list[float] = []
    fallbacks: list[str] = []
    violations: list[str] = []
    for bid, skill, tr in trajs:
        st = tr.timing_stats
        why = _violation(tr)
        if why:
            violations.append(f"{bid} {skill}: {why}")
        if "toppra_time_s" not in st:  # one segment, or not timed by time_path: the same either way
            rr += tr.duration
            tp += tr.duration
            continue
        multi += 1
        rr += st["rest_to_rest_s"]
        tp += tr.duration
        rr_ms.append(1000 * st["rest_to_rest_time_s"])
        tp_ms.append(1000 * st["toppra_time_s"])
        if tr.timing == "toppra":
            used += 1
        else:
            fallbacks.append(f"{bid} {skill}: {st.get('fallback', '')}")
    return {
        "spec": structure.name,
        "mode": "sim build" if sim else "plan only",
        "success": success,
        "blocks": f"{placed}/{len(outcome.order.order)}",
        "trajectories": len(trajs),
        "multi_segment": multi,
        "toppra_used": used,
        "rest_to_rest_s": round(rr, 3),
        "toppra_s": round(tp, 3),
        "saved_s": round(rr - tp, 3),
        "saved_pct": round(100 * (rr - tp) / rr, 1) if rr > 0 else 0.0,
        "rest_to_rest_ms": round(float(np.mean(rr_ms)), 2) if rr_ms else None,
        "toppra_ms": round(float(np.mean(tp_ms)), 2) if tp_ms else None,
        "limit_violations": len(violations),
        "violations": violations,
        "fallbacks": fallbacks,
        "exec_time_s": exec_s,
        "wall_s": round(time.perf_counter() - t0, 1),
        "message": message,
    }


def _table(rows: list[dict[str, Any]]) -> str:
    head = (f"{'spec':<18}{'ok':<4}{'multi':>6}{'toppra':>7}{'r2r s':>8}{'toppra s':>9}{'saved':>8}"
            f"{'r2r ms':>8}{'topp ms':>8}{'viol':>5}")  # fmt: skip
    out = [head, "-" * len(head)]
    for r in rows:
        out.append(
            f"{r['spec']:<18}{'yes' if r['success'] else 'no':<4}{r['multi_segment']:>6}{r['toppra_used']:>7}"
            f"{r['rest_to_rest_s']:>8.2f}{r['toppra_s']:>9.2f}{r['saved_pct']:>7.1f}%"
            f"{r['rest_to_rest_ms'] or 0:>8.1f}{r['toppra_ms'] or 0:>8.1f}{r['limit_violations']:>5}"
        )
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", type=Path, required=True, metavar="PATH", help="write the JSON summary here")
    ap.add_argument("--specs", nargs="+", metavar="NAME", help="specs to build (default: every shipped spec)")
    ap.add_argument("--seed", type=int, default=0, help="planner seed (default: 0)")
    ap.add_argument("--build", action="store_true", help="build each spec in simulation (default: plan only)")
    ap.add_argument("--max-attempts", type=int, default=3, metavar="N", help="tries per block (default: 3)")
    args = ap.parse_args(argv)
    import toppra  # noqa: F401  (imported once here, so the per-motion times do not include the import)

    names = args.specs or sorted(Path(n).stem for n in shipped_specs())
    rows: list[dict[str, Any]] = []
    summary: dict[str, Any] = {}
    for name in names:
        rows.append(time_spec(name, seed=args.seed, max_attempts=args.max_attempts, sim=args.build))
        r = rows[-1]
        print(f"{r['spec']}: {r['rest_to_rest_s']:.2f} s -> {r['toppra_s']:.2f} s ({r['saved_pct']:.1f}% saved), "
              f"{r['toppra_used']}/{r['multi_segment']} by toppra, build {'ok' if r['success'] else 'FAILED'}",
              flush=True)  # fmt: skip
        summary = _summary(rows, args, argv)
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(summary, indent=2) + "\n")  # after each spec: a long run keeps its part
    print(_table(rows))
    print(json.dumps(summary, indent=2))
    return 0 if summary["limit_violations"] == 0 else 1


def _summary(rows: list[dict[str, Any]], args: argparse.Namespace, argv: list[str] | None) -> dict[str, Any]:
    total_rr = sum(r["rest_to_rest_s"] for r in rows)
    total_tp = sum(r["toppra_s"] for r in rows)
    multi = [r for r in rows if r["multi_segment"]]
    return {
        "benchmark": "timing",
        "seed": args.seed,
        "mode": "sim build" if args.build else "plan only",
        "command": "python benchmarks/timing.py " + " ".join(sys.argv[1:] if argv is None else argv),
        "machine": {"python": platform.python_version(), "platform": platform.platform(), "cpus": os.cpu_count()},
        "total_rest_to_rest_s": round(total_rr, 2),
        "total_toppra_s": round(total_tp, 2),
        "total_saved_s": round(total_rr - total_tp, 2),
        "total_saved_pct": round(100 * (total_rr - total_tp) / total_rr, 1) if total_rr > 0 else 0.0,
        "multi_segment": sum(r["multi_segment"] for r in rows),
        "toppra_used": sum(r["toppra_used"] for r in rows),
        "mean_toppra_ms": round(
            sum(r["toppra_ms"] * r["multi_segment"] for r in multi) / max(1, sum(r["multi_segment"] for r in multi)), 1
        ),  # fmt: skip
        "limit_violations": sum(r["limit_violations"] for r in rows),
        "specs": rows,
    }


if __name__ == "__main__":
    raise SystemExit(main())
