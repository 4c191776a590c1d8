"""Where a placing controller's error under ``cell`` comes from: one cell error removed at a time; prints JSON.

    python benchmarks/place_error_budget.py [--policy guarded] [--block sl] [--episodes 150]
                                            [--seed 1000000] [--json F]

Each variant is the ``cell`` preset (:mod:`skills.placing.uncertainty`) with
one knob turned off (``no_pos_noise``: no white noise on observed positions;
``no_noise``: no sensing noise at all; ``no_in_hand``, ``no_table``,
``no_latency``, ``no_friction_mass``), plus ``cell`` itself and ``none``,
each evaluated on the same held-out seeds.  What a variant gains over
``cell`` bounds what any controller could gain by coping with that error
perfectly (and no better than the variant: it still has the other errors).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from skills.placing import TEST_SEED_START, PlaceEnvConfig  # noqa: E402
from skills.placing.evaluate import evaluate  # noqa: E402
from skills.placing.guarded import GuardedPlacer  # noqa: E402
from skills.placing.scripted import ScriptedPlacer  # noqa: E402

VARIANTS: dict[str, Any] = {
    "none": "none",
    "cell": {"preset": "cell"},
    "no_pos_noise": {"preset": "cell", "obs_pos_noise": 0.0},
    "no_noise": {"preset": "cell", "obs_pos_noise": 0.0, "obs_noise": 0.0},
    "no_in_hand": {"preset": "cell", "in_hand": 0.0},
    "no_table": {"preset": "cell", "table_height": 0.0},
    "no_latency": {"preset": "cell", "latency_steps": 0},
    "no_friction_mass": {"preset": "cell", "friction_scale": [1.0, 1.0], "mass_scale": [1.0, 1.0]},
}
KEYS = ("success_rate", "mean_pos_err_mm", "median_pos_err_mm", "p95_pos_err_mm", "mean_base_disp_mm",
        "peak_force_n_p95")  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--policy", choices=("guarded", "scripted"), default="guarded")
    ap.add_argument("--block", choices=("rect", "sl"), default="sl")
    ap.add_argument("--episodes", type=int, default=150)
    ap.add_argument("--seed", type=int, default=TEST_SEED_START)
    ap.add_argument("--variants", nargs="+", choices=tuple(VARIANTS), default=list(VARIANTS))
    ap.add_argument("--json", type=Path, help="also write the JSON here")
    args = ap.parse_args(argv)
    if args.episodes < 1:
        ap.error("--episodes: give at least 1")
    out: dict[str, Any] = {"benchmark": "place_error_budget", "policy": args.policy, "block": args.block,
                           "episodes": args.episodes, "seeds": [args.seed, args.seed + args.episodes - 1],
                           "variants": {}}  # fmt: skip
    for name in args.variants:
        kw = {"block": args.block, "wrench_obs": True, "uncertainty": VARIANTS[name]}
        cls = GuardedPlacer if args.policy == "guarded" else ScriptedPlacer
        policy = cls.for_config(PlaceEnvConfig.from_dict(kw))
        t = time.perf_counter()
        r = evaluate(policy, block=args.block, episodes=args.episodes, seed=args.seed, env_kwargs=kw, progress=False)
        out["variants"][name] = {k: r[k] for k in KEYS} | {"uncertainty": VARIANTS[name],
                                                            "wall_s": round(time.perf_counter() - t, 1)}  # fmt: skip
        print(f"{name}: {json.dumps(out['variants'][name])}", file=sys.stderr, flush=True)
    text = json.dumps(out, indent=2)
    print(text)
    if args.json is not None:
        args.json.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
