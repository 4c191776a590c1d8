"""Probe: how much better the guarded controller could place by letting go at another time; JSON.

    python benchmarks/place_release_oracle.py --block sl --targets hooked --episodes 200 --seed 1001000

Every episode is run as ``guarded`` is (reading the estimator's positions by default) and then once
for each step ``k`` of ``--from``, ``--from`` + ``--every``, ... up to the time limit's own release
(:data:`skills.placing.scripted.LIMIT_RELEASE_STEPS` before the end), let go at ``k``: "not now" said
before it (the wrist's contact ignored) and "let go now" from it on, as a residual policy's release say
can (:meth:`skills.placing.guarded.GuardedPlacer.act`; "now" is heard once the guarded descent begins,
so where that begins after ``k`` the block is let go as it does).  Reported: the controller's success,
each ``k``'s, and the oracle's, which lets go at the best of these times in each episode with
hindsight, a bound on what choosing the release time alone could add (on this grid of times); the
episodes no release time places, by the episode's friction factor.  The env is rebuilt at every
reset (``exact_reset``), so the rollouts of one seed are the same up to the step they differ.  Default
seeds: the validation range, apart from the 1,000 reported held-out ones.  Not a shipped controller.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from skills.placing import PlaceBlockEnv, PlaceEnvConfig  # noqa: E402
from skills.placing.config import ESTIMATORS  # noqa: E402
from skills.placing.guarded import NO_SAY, RELEASE_NOW, VETO_RELEASE, GuardedPlacer  # noqa: E402
from skills.placing.scripted import LIMIT_RELEASE_STEPS  # noqa: E402
from skills.placing.targets import TARGET_FAMILIES  # noqa: E402
from skills.placing.task import MAX_STEPS  # noqa: E402
from skills.placing.uncertainty import PRESETS  # noqa: E402


def rollout(env: PlaceBlockEnv, base: GuardedPlacer, seed: int, at: int | None) -> tuple[bool, int | None]:
    """One episode of ``seed``, let go at step ``at`` (None: as the controller decides): whether it placed
    the block, and the step the decision to let go was taken."""
    obs, _ = env.reset(seed=seed)
    policy = base.for_task(env.task_options)
    latched, done, t, info = None, False, 0, {}
    while not done:
        say = NO_SAY if at is None else (RELEASE_NOW if t >= at else VETO_RELEASE)
        action = policy.act(obs, release=say)
        if latched is None and policy.latched:
            latched = t
        obs, _, terminated, truncated, info = env.step(action)
        t, done = t + 1, terminated or truncated
    return bool(info["is_success"]), latched


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--block", choices=["rect", "sl"], default="sl")
    ap.add_argument("--targets", choices=TARGET_FAMILIES, default="hooked")
    ap.add_argument("--uncertainty", choices=PRESETS, default="cell")
    ap.add_argument("--estimator", choices=ESTIMATORS, default="kalman")
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--seed", type=int, default=1001000)
    ap.add_argument("--from", dest="first", type=int, default=20, help="the earliest release step tried")
    ap.add_argument("--every", type=int, default=2, help="steps between the release times tried")
    ap.add_argument("--json", type=Path, help="also write the result here")
    a = ap.parse_args(argv)
    kw = {"block": a.block, "wrench_obs": True, "uncertainty": a.uncertainty, "estimator": a.estimator,
          "targets": a.targets, "exact_reset": True}  # fmt: skip
    try:
        cfg = PlaceEnvConfig.from_dict(kw)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if not (0 <= a.first < MAX_STEPS and a.every >= 1 and a.episodes >= 1):
        print(f"error: need 0 <= --from < {MAX_STEPS}, --every >= 1 and --episodes >= 1", file=sys.stderr)
        return 2
    times = list(range(a.first, MAX_STEPS - LIMIT_RELEASE_STEPS, a.every))
    env = PlaceBlockEnv(**kw)
    base = GuardedPlacer.for_config(cfg)
    t0 = time.perf_counter()
    rows: list[dict[str, Any]] = []
    try:
        for seed in range(a.seed, a.seed + a.episodes):
            ok, latched = rollout(env, base, seed, None)
            draw = env.uncertainty_draw
            placed_at = {k: rollout(env, base, seed, k)[0] for k in times}
            rows.append({"seed": seed, "placed": ok, "latched": latched,
                         "friction": None if draw is None else float(draw.friction),
                         "placed_at": [k for k, v in placed_at.items() if v]})  # fmt: skip
    finally:
        env.close()
    base_ok = np.array([r["placed"] for r in rows])
    oracle = np.array([r["placed"] or bool(r["placed_at"]) for r in rows])
    fixed = {k: float(np.mean([k in r["placed_at"] for r in rows])) for k in times}
    lost = [r["friction"] for r in rows if not r["placed"] and not r["placed_at"]]
    out = {
        "benchmark": "place_release_oracle", "block": a.block, "targets": a.targets, "uncertainty": a.uncertainty,
        "estimator": a.estimator, "episodes": a.episodes, "seeds": [a.seed, a.seed + a.episodes - 1],
        "release_times": times, "success_rate": float(base_ok.mean()), "oracle_success_rate": float(oracle.mean()),
        "fixed_time_success_rate": fixed, "failed": int((~base_ok).sum()),
        "placed_by_another_time": int((oracle & ~base_ok).sum()),
        "lost_by_every_time": len(lost),
        "lost_friction_factors": sorted(round(f, 3) for f in lost if f is not None),
        "wall_s": round(time.perf_counter() - t0, 1), "per_episode": rows,
    }  # fmt: skip
    text = json.dumps(out)
    print(text)
    if a.json is not None:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
