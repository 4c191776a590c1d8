"""Compare training curves (held-out position error vs. environment steps); prints JSON.

    python benchmarks/place_curves.py runs/gate_rect runs/paper_rect --png benchmarks/results/place_curves.png

Each argument is a training output folder of ``python -m skills.placing.train``
(its ``eval.csv`` and ``config.json``).
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--png", type=Path)
    a = ap.parse_args()
    out = {}
    for run in a.runs:
        rows = list(csv.DictReader((run / "eval.csv").open()))
        cfg = json.loads((run / "config.json").read_text())
        out[str(run)] = {
            "block": cfg["block"],
            "env_kwargs": cfg["env_kwargs"],
            "net_arch": cfg["net_arch"],
            "steps": [int(r["steps"]) for r in rows],
            "pos_err_mm_mean": [round(float(r["pos_err_mm_mean"]), 3) for r in rows],
            "pos_err_mm_p95": [round(float(r["pos_err_mm_p95"]), 3) for r in rows],
            "cost_mean": [round(float(r["cost_mean"]), 6) for r in rows],
            "residual_penalty": cfg.get("residual_penalty", 0.0),
            # the goal-conditioned paper formulation (issue 13 item 4); absent in older runs
            **{k: cfg[k] for k in ("gripper", "her", "her_strategy", "demos", "bc_steps", "normalize_obs") if k in cfg},
            "success_rate": [float(r["success_rate"]) for r in rows],
            "wall_s": [float(r["wall_s"]) for r in rows],
        }
    if a.png:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, (ax, ax_cost) = plt.subplots(1, 2, figsize=(12, 4.2))
        for name, d in out.items():
            kw = d["env_kwargs"]
            label = f"{Path(name).name}: {kw.get('action_space')} actions, residual={kw.get('residual', False)}"
            if kw.get("residual_gate"):
                label += ", gated"
            if d["residual_penalty"]:
                label += f", penalty {d['residual_penalty']:g}"
            ax.plot(d["steps"], d["pos_err_mm_mean"], marker="o", label=label)
            ax_cost.plot(d["steps"], d["cost_mean"], marker="o", label=label)
        ax.axhline(8.0, color="grey", ls="--", label="paper, 12M steps (≈ 8 mm)")
        for a_, ylabel in (
            (ax, "mean final position error [mm] (held-out)"),
            (ax_cost, "mean cost (paper's, held-out)"),
        ):
            a_.set_yscale("log")
            a_.set_xlabel("environment steps")
            a_.set_ylabel(ylabel)
            a_.grid(alpha=0.3)
        ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(a.png, dpi=110)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
