"""Steps per second of the placing environment on one CPU core; prints JSON.

    python benchmarks/place_env_speed.py [--episodes 30] [--repeats 3] [--blocks rect sl]
                                         [--env-kwargs '{"uncertainty": "cell", "wrench_obs": true}']

Three numbers per block type, each the best of ``--repeats`` runs (wall
clock; the machine may be shared) and counting resets:

- ``replay``: the env alone, replaying the scripted baseline's actions
  recorded beforehand (what a trained policy's episodes cost, minus the
  policy);
- ``scripted``: the scripted baseline in the loop (policy time included);
- ``random``: uniform random actions (episodes end early when the gripper
  opens: the first phase of training).

Also the mean reset time (ms) and the mean episode length.  The process is
pinned to one core where the OS allows it.  Each rate is given twice: per
wall-clock second (``*_steps_per_s``) and per second of the process's own CPU
time (``*_steps_per_cpu_s``, user + system): on a shared machine the wall
clock counts the time other processes held the core, the CPU time much less
so (what is left: cache and memory-bandwidth contention).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from skills.placing import TEST_SEED_START, PlaceBlockEnv
from skills.placing.scripted import ScriptedPlacer


def _pin() -> int | None:
    try:
        cpu = min(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cpu})
        return cpu
    except (AttributeError, OSError):
        return None


def _timed(fn: Callable[[], int], repeats: int) -> tuple[float, float, int]:
    """Best wall-clock and best CPU (this process's user + system) seconds of ``repeats`` runs."""
    best, best_cpu, steps = float("inf"), float("inf"), 0
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        steps = fn()
        best = min(best, time.perf_counter() - t)
        best_cpu = min(best_cpu, time.process_time() - c)
    return best, best_cpu, steps


def bench(block: str, episodes: int, repeats: int, env_kwargs: dict | None = None) -> dict[str, float]:
    """Measure one block type (see the module docstring); ``env_kwargs``: further env options."""
    env = PlaceBlockEnv(block=block, **(env_kwargs or {}))
    pol = ScriptedPlacer.for_env(env)
    seeds = range(TEST_SEED_START, TEST_SEED_START + episodes)
    recorded: list[list[np.ndarray]] = []
    for s in seeds:
        obs, _ = env.reset(seed=s)
        acts, done = [], False
        while not done:
            a = pol(obs)
            acts.append(a)
            obs, _, done, _, _ = env.step(a)
        recorded.append(acts)

    def replay() -> int:
        n = 0
        for s, acts in zip(seeds, recorded, strict=False):
            env.reset(seed=s)
            for a in acts:
                env.step(a)
            n += len(acts)
        return n

    def scripted() -> int:
        n = 0
        for s in seeds:
            obs, _ = env.reset(seed=s)
            done = False
            while not done:
                obs, _, done, _, _ = env.step(pol(obs))
                n += 1
        return n

    rng = np.random.default_rng(0)
    low, high = env.action_space.low, env.action_space.high

    def random() -> int:
        n = 0
        for s in seeds:
            env.reset(seed=s)
            done = False
            while not done:
                _, _, done, _, _ = env.step(rng.uniform(low, high))
                n += 1
        return n

    def resets() -> int:
        for s in seeds:
            env.reset(seed=s)
        return len(seeds)

    out: dict[str, float] = {}
    for name, fn in (("replay", replay), ("scripted", scripted), ("random", random)):
        dt, cpu, n = _timed(fn, repeats)
        out[f"{name}_steps_per_s"] = round(n / dt, 1)
        out[f"{name}_steps_per_cpu_s"] = round(n / cpu, 1)
        out[f"{name}_mean_episode_steps"] = round(n / len(seeds), 2)
    dt, cpu, n = _timed(resets, repeats)
    out["reset_ms"] = round(dt / n * 1000.0, 3)
    out["reset_cpu_ms"] = round(cpu / n * 1000.0, 3)
    env.close()
    return out


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=30)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--blocks", nargs="+", choices=("rect", "sl"), default=["rect", "sl"])
    ap.add_argument("--env-kwargs", type=json.loads, default={}, help="further env options, as JSON")
    args = ap.parse_args(argv)
    cpu = _pin()
    result = {
        "benchmark": "place_env_speed",
        "cpu": platform.processor() or platform.machine(),
        "pinned_core": cpu,
        "python": platform.python_version(),
        "episodes": args.episodes,
        "repeats": args.repeats,
        "physics": {"control_hz": 20, "physics_hz": 240, "substeps": 12},
        "env_kwargs": args.env_kwargs,
        "blocks": {b: bench(b, args.episodes, args.repeats, args.env_kwargs) for b in args.blocks},
    }
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
