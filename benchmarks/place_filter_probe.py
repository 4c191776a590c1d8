"""Probe: the guarded controller with the held block's observed position low-pass filtered; prints JSON.

    python benchmarks/place_filter_probe.py --block sl --episodes 300 --alpha 1.0 0.3 0.5 --axes xyz xy xy

Each (alpha, axes) pair is one run of ``guarded`` under ``cell`` on the same held-out-range seeds
(default 1001000..: the validation seeds, apart from the 1,000 reported ones).  Once the held block is
within 2 cm of its target the observed position on ``axes`` is replaced by an exponential mean, weight
``alpha`` on each new reading (1.0: no filter, plain ``guarded``).  Not a shipped controller: it asks
whether plain filtering of the position noise (issue 13's error budget) helps.
"""

from __future__ import annotations

import argparse
import json
from typing import Any

import numpy as np

from skills.placing.config import PlaceEnvConfig
from skills.placing.evaluate import evaluate
from skills.placing.guarded import GuardedPlacer
from skills.placing.spaces import layout_for

ZONE = 0.02
"""Within this distance (m) of its target the filter acts."""


class FilteredGuarded(GuardedPlacer):
    """``guarded`` on a low-pass-filtered held-block position near the target (see the module docstring)."""

    def __init__(self, *, alpha: float = 1.0, axes: str = "xy", **options: Any) -> None:
        super().__init__(**options)
        self.alpha = alpha
        self.mask = np.array([c in axes for c in "xyz"])
        self._est: np.ndarray | None = None

    def reset(self) -> None:
        super().reset()
        self._est = None

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        o = np.array(obs, dtype=float)
        layout = layout_for(o.shape[0])
        held = o[layout["held_pos"]].copy()
        e = o[layout["held_target_pos"]] - held
        if o[layout["time"]][0] <= 0.0:
            self._est = None
        near = float(np.linalg.norm(e[:2])) < ZONE and float(e[2]) > -ZONE
        if self._est is None or not near:
            self._est = held
        else:
            mixed = self.alpha * held + (1.0 - self.alpha) * self._est
            self._est = np.where(self.mask, mixed, held)
        o[layout["held_pos"]] = self._est
        return super().__call__(o.astype(np.float32))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--block", choices=("rect", "sl"), default="sl")
    ap.add_argument("--episodes", type=int, default=300)
    ap.add_argument("--seed", type=int, default=1001000)
    ap.add_argument("--alpha", type=float, nargs="+", default=[1.0, 0.3, 0.5])
    ap.add_argument("--axes", nargs="+", default=["xyz", "xy", "xy"])
    a = ap.parse_args()
    if len(a.axes) != len(a.alpha):
        ap.error("give one --axes per --alpha")
    kw = {"block": a.block, "wrench_obs": True, "uncertainty": "cell"}
    cfg = PlaceEnvConfig.from_dict(kw)
    rows = []
    for alpha, axes in zip(a.alpha, a.axes, strict=True):
        policy = FilteredGuarded.for_config(cfg, alpha=alpha, axes=axes)
        r = evaluate(policy, block=a.block, episodes=a.episodes, seed=a.seed, env_kwargs=kw, progress=False)
        rows.append({"alpha": alpha, "axes": axes if alpha < 1.0 else "none",
                     **{k: r[k] for k in ("episodes", "seeds", "mean_pos_err_mm", "median_pos_err_mm",
                                          "success_rate", "mean_base_disp_mm")}})  # fmt: skip
    out = {"benchmark": "place_filter_probe", "block": a.block, "uncertainty": "cell", "runs": rows}
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
