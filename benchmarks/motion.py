"""Motion-planning benchmark: grasp and transport in the shipped specs, against OMPL.

    python benchmarks/motion.py --queries N --seed S --json PATH
    python benchmarks/motion.py --planners rrt_connect,rrt_star --queries N --json PATH

The second form compares transport planners (:func:`run_planners`): the same
queries and checker for each, path length (joint space and TCP), execution
time of the timed trajectory, plan time and success rate.

Each query picks a shipped spec, a construction order and a built prefix of
it (the blocks already placed), and a start configuration near the home
pose; then :class:`skills.grasp.GraspSkill` plans both grasp stages and
:class:`skills.transport.TransportSkill` the transport of the next block.
For the free-space motions (to pre-grasp, and the transport) OMPL's
RRTConnect (PyPI ``ompl``) is run on the same start and goal
configurations, with the same collision function (same margin, same
discretization of motions, same sampling box), once as it is and once
followed by its ``PathSimplifier``.

Times are wall-clock seconds on this machine; "pp" times include
everything the skill does for that motion: straight-line and via tries
over its goal options, RRT-connect, shortcut smoothing and the re-check.
Prints the JSON summary and writes it to ``--json``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from robots.kinematics import fk
from skills.grasp import GraspSkill
from skills.motion import (
    PLANNERS,
    PlannerSettings,
    first_collision,
    make_extend_fn,
    path_length,
    plan_motion,
    sampling_bounds,
    smooth_and_check,
    time_parameterize,
)
from skills.transport import TransportSkill
from tamp.errors import TampError
from tamp.order import construction_order
from tamp.spec import load_spec
from tamp.world import HOME_Q, Attachment, BuildState, PlanningWorld

# --------------------------------------------------------------------------- OMPL peer


def _ompl():
    try:
        from ompl import base as ob
        from ompl import geometric as og
        from ompl import util as ou
    except ImportError as exc:  # pragma: no cover - optional dependency
        raise TampError("the benchmark needs OMPL's Python bindings: pip install ompl") from exc
    return ob, og, ou


def ompl_plan(
    q_start: np.ndarray,
    q_goal: np.ndarray,
    collision_fn,
    *,
    weights: np.ndarray,
    step: float,
    lower: np.ndarray,
    upper: np.ndarray,
    pad: float,
    time_limit: float,
    simplify_time: float,
    planner_name: str = "RRTConnect",
) -> dict[str, Any]:
    """RRTConnect (or ``planner_name``) from OMPL on one query, then its path simplifier on a copy of the path.

    An asymptotically optimal planner (``RRTstar``, ``InformedRRTstar``,
    ``BITstar``, ...) minimises path length (rad) and runs the whole
    ``time_limit``; RRTConnect stops at its first path.

    The validity checker is ``collision_fn``; motions are checked at the
    same configurations as pybullet-planning's extend function (``step`` m
    of swept displacement apart).  Returns times (s), lengths (rad) and paths.
    """
    ob, og, _ = _ompl()
    extend = make_extend_fn(weights, step)
    dof = len(q_start)
    lo, hi = sampling_bounds(q_start, q_goal, lower, upper, pad)
    space = ob.RealVectorStateSpace(dof)
    bounds = ob.RealVectorBounds(dof)
    for i in range(dof):
        bounds.setLow(i, float(lo[i]))
        bounds.setHigh(i, float(hi[i]))
    space.setBounds(bounds)
    si = ob.SpaceInformation(space)

    def valid(s) -> bool:
        return not collision_fn(tuple(s[i] for i in range(dof)))

    class Motion(ob.MotionValidator):
        def checkMotion(self, s1, s2) -> bool:
            a = tuple(s1[i] for i in range(dof))
            b = tuple(s2[i] for i in range(dof))
            return not any(collision_fn(q) for q in extend(a, b))

    si.setStateValidityChecker(valid)
    mv = Motion(si)
    si.setMotionValidator(mv)
    si.setup()
    start, goal = space.allocState(), space.allocState()
    for i in range(dof):
        start[i] = float(q_start[i])
        goal[i] = float(q_goal[i])
    pdef = ob.ProblemDefinition(si)
    pdef.setStartAndGoalStates(start, goal)
    if planner_name != "RRTConnect":
        objective = ob.PathLengthOptimizationObjective(si)
        objective.setCostThreshold(ob.Cost(0.0))  # never satisfied: use the whole time
        pdef.setOptimizationObjective(objective)
    planner = getattr(og, planner_name)(si)
    planner.setProblemDefinition(pdef)
    planner.setup()
    t0 = time.perf_counter()
    status = planner.solve(time_limit)
    plan_s = time.perf_counter() - t0
    ok = "Exact" in str(status) and pdef.hasSolution()
    out: dict[str, Any] = {"success": bool(ok), "plan_s": plan_s}
    if not ok:
        return out
    path = pdef.getSolutionPath()
    raw = [[path.getState(k)[i] for i in range(dof)] for k in range(path.getStateCount())]
    ps = og.PathSimplifier(si)
    t1 = time.perf_counter()
    ps.simplify(path, simplify_time)
    simplify_s = time.perf_counter() - t1
    simp = [[path.getState(k)[i] for i in range(dof)] for k in range(path.getStateCount())]
    out.update(
        simplify_s=simplify_s,
        simplified_plan_s=plan_s + simplify_s,
        len_rad=path_length(raw),
        simplified_len_rad=path_length(simp),
        path=raw,
        simplified_path=simp,
    )
    return out


# --------------------------------------------------------------------------- queries


def _specs() -> list[Path]:
    return sorted((ROOT / "specs").glob("*.yaml"))


def make_queries(n: int, seed: int) -> list[dict[str, Any]]:
    """``n`` queries: spec, built prefix, next block, start configuration (rad)."""
    rng = np.random.default_rng(seed)
    specs = _specs()
    orders: dict[Path, list[str]] = {}
    out = []
    for i in range(n):
        path = specs[i % len(specs)]
        if path not in orders:
            orders[path] = [s.block_id for s in construction_order(load_spec(path))]
        order = orders[path]
        k = int(rng.integers(0, len(order)))
        q = np.asarray(HOME_Q) + rng.uniform(-0.3, 0.3, 6)
        out.append({"spec": path, "prefix": order[:k], "block": order[k], "q_start": q})
    return out


def _time_checks(world: PlanningWorld, path: np.ndarray, *, margin: float, held: Attachment | None, n: int) -> float:
    """Microseconds per ``in_collision`` call over ``n`` configurations along ``path``."""
    pts = np.asarray(path, dtype=float)
    seg = np.linspace(0.0, len(pts) - 1, n)
    qs = []
    for s in seg:
        i = min(int(s), len(pts) - 2)
        f = s - i
        qs.append(tuple(pts[i] + f * (pts[i + 1] - pts[i])))
    world.set_q(np.zeros(6))
    t0 = time.perf_counter()
    for q in qs:
        world.in_collision(q, margin=margin, held=held)
    return (time.perf_counter() - t0) / n * 1e6


def _pct(xs: list[float], q: float) -> float | None:
    return float(np.percentile(xs, q)) if xs else None


def _med(xs: list[float]) -> float | None:
    return float(statistics.median(xs)) if xs else None


def run(n: int, seed: int, *, time_limit: float = 2.0, ompl: bool = True, verbose: bool = False) -> dict[str, Any]:
    """Run the benchmark; returns the summary (and per-motion records under ``motions``)."""
    if ompl:
        _, _, ou = _ompl()
        ou.RNG.setSeed(seed + 1)
        ou.setLogLevel(ou.LOG_NONE)
    settings = PlannerSettings(time_limit=time_limit)
    grasp = GraspSkill(settings=settings, seed=seed, time_limit=1.5 * time_limit)
    transport = TransportSkill(settings=settings, seed=seed, time_limit=1.5 * time_limit)
    queries = make_queries(n, seed)
    motions: list[dict[str, Any]] = []
    query_ok: list[bool] = []
    check_us: list[float] = []
    failures: list[str] = []
    worlds: dict[Path, tuple[Any, PlanningWorld]] = {}
    t_all = time.perf_counter()
    try:
        for qi, qd in enumerate(queries):
            if qd["spec"] not in worlds:
                s = load_spec(qd["spec"])
                worlds[qd["spec"]] = (s, PlanningWorld(s))
            s, world = worlds[qd["spec"]]
            placed = {b: s.world_pose(b) for b in qd["prefix"]}
            state = BuildState(placed=placed, q=tuple(qd["q_start"]))
            world.sync(state)
            model = world.robot.robot
            lower, upper = np.asarray(model.q_lower), np.asarray(model.q_upper)
            tag = f"{s.name}:{qd['block']} (after {len(qd['prefix'])})"
            g = grasp.plan(world, state, qd["block"])
            if not g.success:
                query_ok.append(False)
                failures.append(f"{tag} grasp: {g.failure.value if g.failure else '?'}: {g.reason}")
                continue
            gr = g.data["grasp"]
            st1, st2 = g.stats["stage1"], g.stats["stage2"]
            rec1 = {
                "query": qi,
                "kind": "pregrasp",
                "pp_success": True,
                "pp_plan_s": g.stats["stage1_plan_s"],
                "pp_len_rad": st1["len_rad"],
                "pp_revalidation_failures": st1["revalidation_failures"],
                "pp_direct": st1["direct"],
                "pp_via": st1["via"],
                "pp_rrt": st1["attempts"] > 0,
            }
            rec2 = {
                "query": qi,
                "kind": "approach",
                "pp_success": True,
                "pp_plan_s": g.stats["stage2_plan_s"],
                "pp_len_rad": st2["len_rad"],
                "pp_revalidation_failures": st2["revalidation_failures"],
            }
            # OMPL on the same pre-grasp query, in the same world state.
            world.sync(state)
            world.set_opening(gr.opening)
            w1 = world.sweep_radii()
            if ompl:
                cf1 = world.collision_fn(margin=grasp.d_min + settings.step / 2)
                o = ompl_plan(
                    g.data["to_pregrasp"].waypoints[0],
                    g.data["to_pregrasp"].waypoints[-1],
                    cf1,
                    weights=w1,
                    step=settings.step,
                    lower=lower,
                    upper=upper,
                    pad=settings.span_pad,
                    time_limit=time_limit,
                    simplify_time=time_limit,
                )
                rec1.update(_ompl_record(o, world, grasp.d_min, None, w1, settings.fine_step))
            rec1.update(_rrt_only(g.data["to_pregrasp"].waypoints, world, grasp.d_min, None, w1, settings, seed + qi))
            check_us.append(_time_checks(world, g.data["to_pregrasp"].waypoints, margin=grasp.d_min, held=None, n=200))
            motions += [rec1, rec2]
            state2 = g.data["state_after"]
            tr = transport.plan(world, state2, qd["block"], grasp=g)
            if not tr.success:
                query_ok.append(False)
                failures.append(f"{tag} transport: {tr.failure.value if tr.failure else '?'}: {tr.reason}")
                motions.append(
                    {
                        "query": qi,
                        "kind": "transport",
                        "pp_success": False,
                        "pp_plan_s": tr.stats.get("total_s", float("nan")),
                    }
                )
                continue
            st3 = tr.stats["transport"]
            rec3 = {
                "query": qi,
                "kind": "transport",
                "pp_success": True,
                "pp_plan_s": tr.stats["plan_s"],
                "pp_len_rad": st3["len_rad"],
                "pp_revalidation_failures": st3["revalidation_failures"],
                "pp_direct": st3["direct"],
                "pp_via": st3["via"],
                "pp_rrt": st3["attempts"] > 0,
            }
            att = tr.data["attachment"]
            world.sync(state2)
            world.set_opening(att.width)
            w3 = world.sweep_radii(att)
            if ompl:
                cf3 = world.collision_fn(margin=transport.d_min + settings.step / 2, held=att)
                wp = tr.trajectories[1].waypoints
                o = ompl_plan(
                    wp[0],
                    wp[-1],
                    cf3,
                    weights=w3,
                    step=settings.step,
                    lower=lower,
                    upper=upper,
                    pad=settings.span_pad,
                    time_limit=time_limit,
                    simplify_time=time_limit,
                )
                rec3.update(_ompl_record(o, world, transport.d_min, att, w3, settings.fine_step))
            rec3.update(_rrt_only(tr.trajectories[1].waypoints, world, transport.d_min, att, w3, settings, seed + qi))
            check_us.append(_time_checks(world, tr.trajectories[1].waypoints, margin=transport.d_min, held=att, n=200))
            motions.append(rec3)
            query_ok.append(True)
            if verbose:
                print(
                    f"[{qi + 1}/{n}] {tag}: pregrasp {rec1['pp_plan_s'] * 1e3:.0f} ms, "
                    f"transport {rec3['pp_plan_s'] * 1e3:.0f} ms"
                    + (
                        f" | ompl {rec1.get('ompl_simplified_plan_s', float('nan')) * 1e3:.0f} / "
                        f"{rec3.get('ompl_simplified_plan_s', float('nan')) * 1e3:.0f} ms"
                        if ompl
                        else ""
                    ),
                    file=sys.stderr,
                )
    finally:
        for _, w in worlds.values():
            w.close()
    return _summary(n, seed, motions, query_ok, check_us, failures, time.perf_counter() - t_all, settings, ompl)


def _rrt_only(
    wps: np.ndarray,
    world: PlanningWorld,
    d_min: float,
    held: Attachment | None,
    weights: np.ndarray,
    settings: PlannerSettings,
    seed: int,
) -> dict[str, Any]:
    """pybullet-planning's RRT-connect itself on the same query: no straight line, no via points."""
    lower, upper = np.asarray(world.robot.robot.q_lower), np.asarray(world.robot.robot.q_upper)
    plan_cf = world.collision_fn(margin=d_min + settings.step / 2, held=held)
    check_cf = world.collision_fn(margin=d_min, held=held)
    s = replace(settings, direct=False)
    t0 = time.perf_counter()
    m = plan_motion(
        wps[0],
        wps[-1],
        plan_cf,
        check_cf,
        lower=lower,
        upper=upper,
        weights=weights,
        settings=s,
        seed=seed,
        clearance_fn=world.clearance_fn(cap=0.05, held=held),
        d_min=d_min,
    )
    rec: dict[str, Any] = {"rrt_success": m.success, "rrt_plan_s": time.perf_counter() - t0}
    if m.success:
        rec.update(
            rrt_len_rad=path_length(m.path),
            rrt_revalidation_failures=m.stats["revalidation_failures"],
            rrt_raw_len_rad=m.stats.get("raw_len_rad"),
        )
    return rec


def _ompl_record(
    o: dict[str, Any], world: PlanningWorld, d_min: float, held: Attachment | None, weights: np.ndarray, fine: float
) -> dict[str, Any]:
    rec = {"ompl_success": o["success"], "ompl_plan_s": o["plan_s"]}
    if o["success"]:
        cf = world.collision_fn(margin=d_min, held=held)
        rec.update(
            ompl_simplified_plan_s=o["simplified_plan_s"],
            ompl_len_rad=o["len_rad"],
            ompl_simplified_len_rad=o["simplified_len_rad"],
            ompl_simplified_revalidation_failed=first_collision(o["simplified_path"], cf, weights=weights, step=fine)
            is not None,
        )
    return rec


def _summary(n, seed, motions, query_ok, check_us, failures, wall, settings, ompl) -> dict[str, Any]:
    free = [m for m in motions if m["kind"] in ("pregrasp", "transport")]
    ok = [m for m in free if m["pp_success"]]
    both = [m for m in ok if m.get("ompl_success")]
    out: dict[str, Any] = {
        "queries": n,
        "seed": seed,
        "pp_success_rate": sum(query_ok) / max(n, 1),
        "motions": len(free),
        "pp_median_plan_s": _med([m["pp_plan_s"] for m in ok]),
        "pp_p90_plan_s": _pct([m["pp_plan_s"] for m in ok], 90),
        "pp_median_plan_s_by_kind": {
            k: _med([m["pp_plan_s"] for m in ok if m["kind"] == k]) for k in ("pregrasp", "transport")
        },
        "pp_approach_median_plan_s": _med([m["pp_plan_s"] for m in motions if m["kind"] == "approach"]),
        "pp_direct_fraction": (sum(bool(m.get("pp_direct")) for m in ok) / len(ok)) if ok else None,
        "pp_via_fraction": (sum(bool(m.get("pp_via")) for m in ok) / len(ok)) if ok else None,
        "pp_rrt_fraction": (sum(bool(m.get("pp_rrt")) for m in ok) / len(ok)) if ok else None,
        "pp_path_len_rad_median": _med([m["pp_len_rad"] for m in ok]),
        "smoothed_path_revalidation_failures": int(sum(m.get("pp_revalidation_failures", 0) for m in motions)),
        "collision_check_us_median": _med(check_us),
        "collision_check_us_p90": _pct(check_us, 90),
    }
    if ompl:
        out.update(
            ompl_success_rate=(sum(bool(m.get("ompl_success")) for m in ok) / len(ok)) if ok else None,
            ompl_median_plan_s=_med([m["ompl_plan_s"] for m in both]),
            ompl_simplified_median_plan_s=_med([m["ompl_simplified_plan_s"] for m in both]),
            ompl_p90_plan_s=_pct([m["ompl_plan_s"] for m in both], 90),
            ompl_simplified_p90_plan_s=_pct([m["ompl_simplified_plan_s"] for m in both], 90),
            pp_median_plan_s_same_queries=_med([m["pp_plan_s"] for m in both]),
            ompl_path_len_rad_median=_med([m["ompl_len_rad"] for m in both]),
            ompl_simplified_path_len_rad_median=_med([m["ompl_simplified_len_rad"] for m in both]),
            pp_path_len_rad_median_same_queries=_med([m["pp_len_rad"] for m in both]),
            pp_shorter_or_equal_fraction=(
                sum(m["pp_len_rad"] <= m["ompl_simplified_len_rad"] + 1e-9 for m in both) / len(both) if both else None
            ),
            pp_faster_fraction=(
                sum(m["pp_plan_s"] <= m["ompl_simplified_plan_s"] for m in both) / len(both) if both else None
            ),
            ompl_simplified_revalidation_failures=int(
                sum(bool(m.get("ompl_simplified_revalidation_failed")) for m in both)
            ),
        )
    rrt = [m for m in ok if m.get("rrt_success")]
    rrt_both = [m for m in rrt if m.get("ompl_success")]
    out.update(
        rrt_only_success_rate=(len(rrt) / len(ok)) if ok else None,
        rrt_only_median_plan_s=_med([m["rrt_plan_s"] for m in rrt]),
        rrt_only_p90_plan_s=_pct([m["rrt_plan_s"] for m in rrt], 90),
        rrt_only_path_len_rad_median=_med([m["rrt_len_rad"] for m in rrt]),
        rrt_only_revalidation_failures=int(sum(m.get("rrt_revalidation_failures", 0) for m in rrt)),
    )
    if ompl:
        out.update(
            rrt_only_shorter_or_equal_fraction=(
                sum(m["rrt_len_rad"] <= m["ompl_simplified_len_rad"] + 1e-9 for m in rrt_both) / len(rrt_both)
                if rrt_both
                else None
            ),
            rrt_only_faster_fraction=(
                sum(m["rrt_plan_s"] <= m["ompl_simplified_plan_s"] for m in rrt_both) / len(rrt_both)
                if rrt_both
                else None
            ),
        )
    out.update(
        failures=failures,
        wall_s=wall,
        machine={"cpus": os.cpu_count(), "python": platform.python_version(), "load_avg_1m": os.getloadavg()[0]},
        settings=asdict(settings),
        per_motion=motions,
    )
    return out


# --------------------------------------------------------------------------- planners compared


def tcp_length(path: np.ndarray, model: Any, T_flange_tcp: np.ndarray, *, step: float = 0.01) -> float:
    """Length (m) of the TCP's path along a piecewise-linear joint path, sampled every ``step`` rad."""
    pts = []
    for a, b in zip(path[:-1], path[1:], strict=True):
        m = max(1, math.ceil(float(np.max(np.abs(b - a))) / step))
        pts += [a + f * (b - a) for f in np.arange(m) / m]
    pts.append(path[-1])
    xyz = np.array([(fk(q, model) @ T_flange_tcp)[:3, 3] for q in pts])
    return float(np.sum(np.linalg.norm(np.diff(xyz, axis=0), axis=1)))


def _motion_record(path: np.ndarray | None, world: PlanningWorld, plan_s: float) -> dict[str, Any]:
    """Success, plan time (s), joint-space length (rad), TCP length (m), execution time (s) of the timed path."""
    rec: dict[str, Any] = {"success": path is not None, "plan_s": plan_s}
    if path is not None:
        model = world.robot.robot
        tr = time_parameterize(path, np.asarray(model.vel_max), np.asarray(model.acc_max))
        rec.update(
            len_rad=path_length(path),
            tcp_m=tcp_length(np.asarray(path), model, world.robot.gripper.T_flange_tcp),
            exec_s=tr.duration,
            waypoints=len(path),
        )
    return rec


def run_planners(
    n: int,
    seed: int,
    planners: list[str],
    *,
    time_limit: float = 2.0,
    optimize_time: float = 1.0,
    ompl_peers: tuple[str, ...] = (),
    ompl_time: float = 2.0,
    verbose: bool = False,
) -> dict[str, Any]:
    """The transport of each query planned with each planner, on the same queries and checker.

    Per query: the grasp (default settings), then (1) ``skill``: the whole
    transport skill with ``algorithm=planner`` (straight line and via points
    first, the search only where both fail) and (2) ``search``: the search
    alone (no straight line, no via points) from the lifted configuration to
    the pre-place goal the first planner's skill used, with the same
    collision functions, margins, re-check and timing.  ``direct_blocked``
    says whether the straight line between them is in collision.  Each of
    ``ompl_peers`` (OMPL planner class names, e.g. ``BITstar``) plans the
    search-only query for ``ompl_time`` s with the same checker; its path
    then goes through the same shortcuts and fine re-check
    (:func:`skills.motion.smooth_and_check`), recorded as ``ompl_<name>``.
    """
    if ompl_peers:
        _, _, ou = _ompl()
        ou.RNG.setSeed(seed + 1)
        ou.setLogLevel(ou.LOG_NONE)
    records: list[dict[str, Any]] = []
    failures: list[str] = []
    worlds: dict[Path, tuple[Any, PlanningWorld]] = {}
    base = PlannerSettings(time_limit=time_limit, optimize_time=optimize_time)
    grasp = GraspSkill(settings=base, seed=seed, time_limit=1.5 * time_limit)
    t_all = time.perf_counter()
    try:
        for qi, qd in enumerate(make_queries(n, seed)):
            if qd["spec"] not in worlds:
                s = load_spec(qd["spec"])
                worlds[qd["spec"]] = (s, PlanningWorld(s))
            s, world = worlds[qd["spec"]]
            state = BuildState(placed={b: s.world_pose(b) for b in qd["prefix"]}, q=tuple(qd["q_start"]))
            world.sync(state)
            tag = f"{s.name}:{qd['block']} (after {len(qd['prefix'])})"
            g = grasp.plan(world, state, qd["block"])
            if not g.success:
                failures.append(f"{tag} grasp: {g.reason}")
                continue
            state2 = g.data["state_after"]
            rec: dict[str, Any] = {"query": qi, "tag": tag, "skill": {}, "search": {}}
            goal = None
            for p in planners:
                world.sync(state2)
                tr = TransportSkill(settings=replace(base, algorithm=p), seed=seed, time_limit=1.5 * time_limit)
                t0 = time.perf_counter()
                r = tr.plan(world, state2, qd["block"], grasp=g)
                dt = time.perf_counter() - t0
                path = r.trajectories[1].waypoints if r.success else None
                world.sync(state2)
                if r.success:
                    world.set_opening(r.data["attachment"].width)
                m = _motion_record(path, world, dt)
                m["solved_by"] = r.stats.get("solved_by") if r.success else None
                rec["skill"][p] = m
                if r.success and goal is None:
                    goal = (path[0], path[-1], r.data["attachment"])
                if not r.success:
                    failures.append(f"{tag} transport ({p}): {r.reason}")
            if goal is None:
                records.append(rec)
                continue
            q_up, q_goal, att = goal
            world.sync(state2)
            world.set_opening(att.width)
            w = world.sweep_radii(att)
            d_min = TransportSkill().d_min
            plan_cf = world.collision_fn(margin=d_min + base.step / 2, held=att)
            check_cf = world.collision_fn(margin=d_min, held=att)
            lower, upper = np.asarray(world.robot.robot.q_lower), np.asarray(world.robot.robot.q_upper)
            extend = make_extend_fn(w, base.step)
            rec["direct_blocked"] = any(plan_cf(q) for q in extend(q_up, q_goal))
            for p in planners:
                st = replace(base, algorithm=p, direct=False, fine_step=min(base.fine_step, d_min))
                t0 = time.perf_counter()
                clear = world.clearance_fn(cap=0.05, held=att)
                mm = plan_motion(q_up, q_goal, plan_cf, check_cf, lower=lower, upper=upper, weights=w, settings=st,
                                 seed=seed + qi, clearance_fn=clear, d_min=d_min)  # fmt: skip
                rec["search"][p] = _motion_record(mm.path, world, time.perf_counter() - t0)
                rec["search"][p]["revalidation_failures"] = mm.stats.get("revalidation_failures", 0)
                if p == "rrt_connect":
                    # Ablation: the same path through the shortcuts and re-check once more (rrt_star shortcuts
                    # twice: its seed and its result), to tell RRT*'s share from a second shortcut pass.
                    sr = None
                    if mm.success:
                        sr = smooth_and_check(mm.path, plan_cf, check_cf, weights=w, settings=st, seed=seed + qi + 1,
                                              clearance_fn=clear, d_min=d_min)  # fmt: skip
                    rec["search"]["rrt_connect_shortcut_twice"] = _motion_record(
                        None if sr is None else sr.path, world, time.perf_counter() - t0
                    )
                if p == "rrt_star" and mm.success:
                    # Where the length went: the first path shortcut (the seed), after RRT*, after the final shortcut.
                    rec["search"][p].update(star_iterations=mm.stats.get("star_iterations"),
                                            seed_shortcut_len_rad=mm.stats.get("star_seed_cost_rad"),
                                            after_star_len_rad=mm.stats.get("star_cost_rad"))  # fmt: skip
            for name in ompl_peers:
                t0 = time.perf_counter()
                o = ompl_plan(q_up, q_goal, plan_cf, weights=w, step=base.step, lower=lower, upper=upper,
                              pad=base.span_pad, time_limit=ompl_time, simplify_time=0.0,
                              planner_name=name)  # fmt: skip
                path = None
                if o["success"]:
                    sr = smooth_and_check(np.asarray(o["path"]), plan_cf, check_cf, weights=w, seed=seed + qi,
                                          settings=replace(base, fine_step=min(base.fine_step, d_min)),
                                          clearance_fn=world.clearance_fn(cap=0.05, held=att), d_min=d_min)  # fmt: skip
                    path = sr.path
                rec["search"][f"ompl_{name}"] = _motion_record(path, world, time.perf_counter() - t0)
            records.append(rec)
            if verbose:
                print(f"[{qi + 1}/{n}] {tag}: " + ", ".join(
                    f"{p} {rec['search'][p].get('len_rad', float('nan')):.2f} rad "
                    f"{rec['search'][p]['plan_s']:.2f} s" for p in planners), file=sys.stderr)  # fmt: skip
    finally:
        for _, wd in worlds.values():
            wd.close()
    peers = [f"ompl_{x}" for x in ompl_peers]
    return _planner_summary(n, seed, planners, peers, records, failures, time.perf_counter() - t_all, base)


def _stats_of(recs: list[dict[str, Any]], planners: list[str]) -> dict[str, Any]:
    """Per planner over ``recs`` (records keyed by planner): success rate, and over the motions where both it
    and the reference (the first planner) succeeded, its medians and means and the reference's on the same ones."""
    a = planners[0]
    out: dict[str, Any] = {"motions": len(recs), "reference": a}
    for p in planners:
        ok = [r for r in recs if r.get(p, {}).get("success")]
        pair = [r for r in ok if r.get(a, {}).get("success")]
        row: dict[str, Any] = {"success_rate": len(ok) / len(recs) if recs else None, "paired": len(pair)}
        for key in ("len_rad", "tcp_m", "exec_s", "plan_s"):
            xs = [r[p][key] for r in pair]
            row[f"median_{key}"] = _med(xs)
            row[f"mean_{key}"] = float(np.mean(xs)) if xs else None
            if p != a:
                row[f"reference_mean_{key}"] = float(np.mean([r[a][key] for r in pair])) if pair else None
        if p != a and pair:
            row["shorter_fraction"] = sum(r[p]["len_rad"] < r[a]["len_rad"] - 1e-6 for r in pair) / len(pair)
            row["longer_fraction"] = sum(r[p]["len_rad"] > r[a]["len_rad"] + 1e-6 for r in pair) / len(pair)
            row["faster_execution_fraction"] = sum(r[p]["exec_s"] < r[a]["exec_s"] - 1e-6 for r in pair) / len(pair)
        if p == "rrt_star":
            for key in ("seed_shortcut_len_rad", "after_star_len_rad", "star_iterations"):
                xs = [r[p][key] for r in pair if r[p].get(key) is not None]
                row[f"mean_{key}"] = float(np.mean(xs)) if xs else None
        out[p] = row
    return out


def _planner_summary(n, seed, planners, peers, records, failures, wall, settings) -> dict[str, Any]:
    skill = [r["skill"] for r in records]
    extra = ["rrt_connect_shortcut_twice"] if "rrt_connect" in planners else []
    search = [r["search"] for r in records if r["search"]]
    blocked = [r["search"] for r in records if r["search"] and r.get("direct_blocked")]
    return {
        "queries": n,
        "seed": seed,
        "planners": planners,
        "skill": _stats_of(skill, planners),
        "skill_solved_by": {
            p: {k: sum(1 for s in skill if s.get(p, {}).get("solved_by") == k) for k in ("direct", "via", p)}
            for p in planners
        },  # fmt: skip
        "search_only": _stats_of(search, planners + extra + peers),
        "search_only_direct_blocked": _stats_of(blocked, planners + extra + peers),
        "failures": failures,
        "wall_s": wall,
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version(), "load_avg_1m": os.getloadavg()[0]},
        "settings": asdict(settings),
        "per_query": records,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--queries", type=int, default=30, help="blocks to grasp and transport (default 30)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path, default=None, help="write the summary here")
    ap.add_argument(
        "--time-limit", type=float, default=2.0, help="per-motion planning limit in seconds (both planners)"
    )
    ap.add_argument("--no-ompl", action="store_true", help="skip the OMPL peer")
    ap.add_argument("--verbose", action="store_true", help="one line per query on stderr")
    ap.add_argument(
        "--planners",
        default=None,
        metavar="A,B",
        help=f"compare these transport planners instead ({', '.join(PLANNERS)}; the first is the reference)",
    )
    ap.add_argument("--optimize-time", type=float, default=1.0, help="rrt_star's anytime budget per search (s)")
    ap.add_argument(
        "--ompl-peers",
        default="",
        metavar="A,B",
        help="with --planners: OMPL planners on the search-only queries too (e.g. BITstar,RRTstar; "
        "--time-limit s each)",
    )
    args = ap.parse_args(argv)
    try:
        if args.planners is not None:
            names = [x.strip() for x in args.planners.split(",") if x.strip()]
            bad = [x for x in names if x not in PLANNERS]
            if bad or not names:
                ap.error(f"--planners: unknown {', '.join(bad) or '(none given)'}; choose from {', '.join(PLANNERS)}")
            peers = tuple(x.strip() for x in args.ompl_peers.split(",") if x.strip())
            res = run_planners(args.queries, args.seed, names, time_limit=args.time_limit,
                               optimize_time=args.optimize_time, ompl_peers=peers, ompl_time=args.time_limit,
                               verbose=args.verbose)  # fmt: skip
        else:
            res = run(args.queries, args.seed, time_limit=args.time_limit, ompl=not args.no_ompl, verbose=args.verbose)
    except TampError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    brief = {k: v for k, v in res.items() if k not in ("per_motion", "per_query")}
    print(json.dumps(brief, indent=2, default=_jsonable))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(res, indent=2, default=_jsonable))
    return 0


def _jsonable(x: Any) -> Any:
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, Path):
        return str(x)
    if isinstance(x, float) and math.isnan(x):
        return None
    return str(x)


if __name__ == "__main__":
    raise SystemExit(main())
