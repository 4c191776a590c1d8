"""Probe: the guarded controller with other options, episode by episode on the same seeds; JSON lines.

    python benchmarks/place_guarded_options.py --block sl --episodes 300 --seed 1001000 \\
        '{}' '{"release_lift": 0.0015, "lift_speed": 0.01}' '{"guard_speed": 0.006, "near_speed": 0.012}'

Each argument is a JSON object of :class:`skills.placing.guarded.GuardedPlacer` options (``{}``: as
shipped; on a target with structure-aware options, ``--targets hooked``, they win over the target's).
Every option set runs the same episodes (``--uncertainty``, default ``cell``; ``--estimator``,
default ``kalman``), and one line per set reports its success rate, mean / median / p95 error, the
mean error of the blocks that were placed, how many base blocks moved more than 1 mm (a build's limit)
and 2 mm (the env's), how many placements failed for each reason, and the mean episode length.  The
default seeds are the validation range, apart from the 1,000 held-out ones the README's tables use.
Not a shipped controller: a way to look for one.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from skills.placing import PlaceEnvConfig  # noqa: E402
from skills.placing.config import ESTIMATORS  # noqa: E402
from skills.placing.evaluate import evaluate  # noqa: E402
from skills.placing.guarded import GuardedPlacer  # noqa: E402
from skills.placing.targets import TARGET_FAMILIES  # noqa: E402
from skills.placing.uncertainty import PRESETS  # noqa: E402


def summary(result: dict[str, Any]) -> dict[str, Any]:
    """One option set's line: rates, errors and failure reasons from :func:`evaluate`'s per-episode lists."""
    ok = np.asarray(result["successes"], dtype=bool)
    pos = np.asarray(result["pos_errs_mm"])
    base = np.asarray(result["base_disps_mm"])
    crit = result["success_criteria"]
    reasons = {
        "pos": pos > crit["pos_err_mm"],
        "rot": np.asarray(result["rot_errs_deg"]) > crit["rot_err_deg"],
        "base": base > crit["base_disp_mm"],
        "force": np.asarray(result["peak_forces_n"]) > crit["peak_force_n"],
    }
    explained = np.zeros_like(ok)
    for hit in reasons.values():
        explained |= hit
    return {
        "success_rate": float(ok.mean()),
        "mean_pos_err_mm": float(pos.mean()),
        "median_pos_err_mm": float(np.median(pos)),
        "p95_pos_err_mm": float(np.percentile(pos, 95)),
        "mean_pos_err_mm_placed": float(pos[ok].mean()) if ok.any() else None,
        "base_over_1mm": int((base > 1.0).sum()),
        "base_over_2mm": int((base > 2.0).sum()),
        "failures": {
            **{k: int((v & ~ok).sum()) for k, v in reasons.items()},
            "not_released": int((~ok & ~explained).sum()),
        },
        "mean_episode_steps": result["mean_episode_steps"],
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("options", nargs="+", help="a JSON object of GuardedPlacer options per set ({}: as shipped)")
    ap.add_argument("--block", choices=["rect", "sl"], default="sl")
    ap.add_argument("--episodes", type=int, default=300)
    ap.add_argument("--seed", type=int, default=1001000)
    ap.add_argument("--uncertainty", choices=PRESETS, default="cell")
    ap.add_argument("--estimator", choices=ESTIMATORS, default="kalman")
    ap.add_argument(
        "--targets",
        choices=TARGET_FAMILIES,
        default="resting",
        help="the target family (hooked: the SL column hook, with the options a build gives it)",
    )
    a = ap.parse_args(argv)
    sets = []
    example = "give e.g. '{\"guard_speed\": 0.006}'"
    for text in a.options:
        try:
            opts = json.loads(text)
        except json.JSONDecodeError as exc:
            print(f"error: option set {text!r} is not JSON ({exc.msg}); {example}", file=sys.stderr)
            return 2
        if not isinstance(opts, dict):
            print(f"error: option set {text!r} is not a JSON object; {example}", file=sys.stderr)
            return 2
        sets.append(opts)
    kw = {
        "block": a.block,
        "wrench_obs": True,
        "uncertainty": a.uncertainty,
        "estimator": a.estimator,
        "targets": a.targets,
    }
    try:
        cfg = PlaceEnvConfig.from_dict(kw)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    policies = []
    for opts in sets:
        try:
            policies.append(GuardedPlacer.for_config(cfg, **opts))
        except (TypeError, ValueError) as exc:
            print(f"error: option set {json.dumps(opts)}: {exc}", file=sys.stderr)
            return 2
    for opts, policy in zip(sets, policies, strict=True):
        r = evaluate(policy, block=a.block, episodes=a.episodes, seed=a.seed, env_kwargs=kw, progress=False,
                     per_episode=True)  # fmt: skip
        line = {"options": opts, "block": a.block, "targets": a.targets, "uncertainty": a.uncertainty,
                "estimator": a.estimator,
                "episodes": a.episodes, "seeds": [a.seed, a.seed + a.episodes - 1], **summary(r)}  # fmt: skip
        print(json.dumps(line), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
