"""What a learned residual's bias does to placing, with and without the residual gate; prints JSON.

    python benchmarks/residual_gate.py --episodes 10 --json benchmarks/results/residual_gate.json

For each block type, gate setting (none, and the training default 0.02-0.06 m)
and kind of residual, runs held-out episodes of the placing environment in
the residual mode (Cartesian actions, scale 0.1) and reports the mean final
position error, success rate and the paper's cost.  Residuals: ``zero`` (the
scripted controller alone), ``bias`` (a constant random action per episode,
uniform in [-1, 1]: what a saturated actor looks like) and ``noise`` (a new
uniform random action every step).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def run(block: str, gate, mode: str, episodes: int, seed: int) -> dict:
    from skills.placing import PlaceBlockEnv, held_out_seeds

    env = PlaceBlockEnv(block=block, action_space="cartesian", residual=True, residual_scale=0.1, residual_gate=gate)
    rng = np.random.default_rng(seed)
    errs, succ, costs = [], 0, []
    for s in held_out_seeds(episodes):
        env.reset(seed=s)
        bias = rng.uniform(-1.0, 1.0, 7).astype(np.float32)
        done, ret, info = False, 0.0, {}
        while not done:
            if mode == "zero":
                a = np.zeros(7, dtype=np.float32)
            elif mode == "bias":
                a = bias
            else:
                a = rng.uniform(-1.0, 1.0, 7).astype(np.float32)
            _, r, term, trunc, info = env.step(a)
            ret += r
            done = term or trunc
        errs.append(info["pos_err"] * 1000.0)
        succ += bool(info["is_success"])
        costs.append(-ret)
    env.close()
    return {
        "block": block, "gate": list(gate) if gate else None, "residual": mode, "episodes": episodes,
        "mean_pos_err_mm": round(float(np.mean(errs)), 3), "success_rate": succ / episodes,
        "mean_cost": round(float(np.mean(costs)), 6),
    }  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0, help="seed of the random residuals")
    ap.add_argument("--json", type=Path)
    a = ap.parse_args()
    rows = [
        run(block, gate, mode, a.episodes, a.seed)
        for block in ("rect", "sl")
        for gate in (None, (0.02, 0.06))
        for mode in ("zero", "bias", "noise")
    ]
    text = json.dumps({"command": "python benchmarks/residual_gate.py", "results": rows}, indent=2)
    if a.json:
        a.json.write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
