"""FK (PyBullet vs. DH) and IK round-trip errors and IK speed; prints JSON.

python benchmarks/kinematics.py --samples 1000 --seed 0
"""

from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np
import pybullet as p

from robots.assembly import load_robot
from robots.kinematics import fk, ik, pose_error, wrap


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    rng = np.random.default_rng(a.seed)
    c = p.connect(p.DIRECT)
    h = load_robot(c)
    fk_p = fk_r = 0.0
    for _ in range(a.samples):
        q = rng.uniform(-2 * math.pi, 2 * math.pi, 6)
        h.set_arm(q)
        dp, dr = pose_error(h.flange_pose(), fk(q))
        fk_p, fk_r = max(fk_p, dp), max(fk_r, dr)
    p.disconnect(c)
    ik_p = ik_r = 0.0
    n_sol = []
    found = 0
    t0 = time.perf_counter()
    for _ in range(a.samples):
        q = rng.uniform(-math.pi, math.pi, 6)
        T = fk(q)
        res = ik(T)
        n_sol.append(len(res.solutions))
        found += any(np.max(np.abs(wrap(s - q))) < 1e-6 for s in res.solutions)
        for s in res.solutions:
            dp, dr = pose_error(fk(s), T)
            ik_p, ik_r = max(ik_p, dp), max(ik_r, dr)
    dt = time.perf_counter() - t0
    print(
        json.dumps(
            {
                "samples": a.samples,
                "fk_max_pos_err_m": fk_p,
                "fk_max_rot_err_rad": fk_r,
                "ik_max_pos_err_m": ik_p,
                "ik_max_rot_err_rad": ik_r,
                "ik_start_branch_found_rate": found / a.samples,
                "ik_mean_solutions": float(np.mean(n_sol)),
                "ik_us_per_query": 1e6 * dt / a.samples,
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
