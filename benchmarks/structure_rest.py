"""Does a finished structure stand still in the sim backend?  Per spec and solver-iteration cap.

Every block of the spec is set on its target (anchored, at rest) in the sim backend; after 0.5 s the
structure is left standing for ``--idle`` seconds and the arm then swings its base 0.6 rad out and
back.  Reported per cap: the contact-solver iterations the busiest island used per step (median and
most; the cap when it never converges; the arm's own island needs about 16), the CPU time per
physics step, and the largest movement of a block's centre of mass at rest and after the swing (mm).
See tamp.backends.sim.SOLVER_ITERATIONS.

    python benchmarks/structure_rest.py --specs sl_tower mixed_plinth --caps 50 100 --json F
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import pybullet as p

from skills.motion import time_parameterize
from tamp.backends.sim import SimBackend
from tamp.blocks import set_block_pose
from tamp.geometry import quat_xyzw_from_matrix
from tamp.sim_scene import build_sim_scene, set_anchored
from tamp.spec import load_spec

SPECS = Path(__file__).resolve().parents[1] / "specs"


def _moved_mm(A: dict[str, np.ndarray], B: dict[str, np.ndarray]) -> float:
    return float(max(np.linalg.norm(B[b][:3, 3] - A[b][:3, 3]) for b in A) * 1000.0)


def measure(spec: str, cap: int, idle: float) -> dict[str, float | int | str]:
    """One spec standing at one solver-iteration cap (see the module docstring)."""
    structure = load_spec(SPECS / f"{spec}.yaml")
    backend = SimBackend(scene_builder=lambda c: build_sim_scene(c, structure), solver_iterations=cap)
    with backend:
        c = backend.client
        for bid in structure.ids:
            T = structure.world_pose(bid)
            body = backend.block_body(bid)
            set_block_pose(c, body, [float(v) for v in T[:3, 3]], quat_xyzw_from_matrix(T[:3, :3]))
            p.resetBaseVelocity(body, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], physicsClientId=c)
            set_anchored(c, body, True)
        backend.settle(0.5)
        start = backend.block_poses()
        p.setPhysicsEngineParameter(reportSolverAnalytics=1, physicsClientId=c)
        used: list[int] = []
        t0 = time.process_time()
        for _ in range(round(idle / backend.dt)):
            islands = p.stepSimulation(physicsClientId=c)
            used.append(max((i["numIterationsUsed"] for i in islands), default=0))  # the arm's island needs ~16
        cpu_ms = (time.process_time() - t0) / max(1, len(used)) * 1000.0
        p.setPhysicsEngineParameter(reportSolverAnalytics=0, physicsClientId=c)
        at_rest = _moved_mm(start, backend.block_poses())
        q0 = backend.joint_positions()
        model = backend.robot.robot
        q1 = q0 + np.array([0.6, 0.2, -0.2, 0.0, 0.0, 0.0])
        backend.execute_trajectory(
            time_parameterize([q0, q1, q0], np.asarray(model.vel_max) * 0.25, np.asarray(model.acc_max) * 0.5)
        )
        backend.settle(0.5)
        return {
            "spec": spec, "blocks": len(structure.ids), "cap": cap,
            "iterations_median": float(np.median(used)), "iterations_max": int(max(used)),
            "cpu_ms_per_step": round(cpu_ms, 2), "moved_at_rest_mm": round(at_rest, 3),
            "moved_after_swing_mm": round(_moved_mm(start, backend.block_poses()), 3),
        }  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--specs", nargs="+", default=["sl_tower", "mixed_plinth", "rect_wall"])
    ap.add_argument("--caps", nargs="+", type=int, default=[50, 100])
    ap.add_argument("--idle", type=float, default=3.0, help="seconds left standing (default 3)")
    ap.add_argument("--json", type=Path, help="write the rows here")
    args = ap.parse_args()
    rows = []
    for spec in args.specs:
        for cap in args.caps:
            r = measure(spec, cap, args.idle)
            rows.append(r)
            print(f"{spec:18s} {r['blocks']:3d} blocks  cap {cap:4d}: iterations median {r['iterations_median']:5.0f} "
                  f"max {r['iterations_max']:4d}, {r['cpu_ms_per_step']:.2f} ms/step, moved "
                  f"{r['moved_at_rest_mm']:.3f} mm at rest, {r['moved_after_swing_mm']:.3f} mm after the swing",
                  flush=True)  # fmt: skip
    if args.json:
        args.json.write_text(json.dumps({"benchmark": "structure_rest", "idle_s": args.idle, "rows": rows}, indent=2))


if __name__ == "__main__":
    main()
