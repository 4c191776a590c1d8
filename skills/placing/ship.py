"""Ship a trained placing policy into the package with its record (maintainers).

    python -m skills.ship_policy runs/rect --which best --episodes 1000

Converts ``RUN/{best,place_<block>}.zip`` into the safe format
(:mod:`skills.placing.policy_file`: ``skills/policies/place_<block>.pt``, the
actor's weights, and ``place_<block>.policy.json``), reading the zip without
unpickling it; writes its ``.env.json`` and records the SHA-256 of the three
files in ``skills/policies/SHA256SUMS`` (checked whenever ``td3`` loads);
evaluates it on ``--episodes`` held-out episodes and writes
``place_<block>.train.json``: the training command, seed, steps, wall
time, the configuration, that evaluation (the numbers docs/results.md quotes
and the tests check against), and the policy's actions on the first
observations of a few held-out episodes with those observations
(:func:`reference_pairs`; the tests check that the shipped weights still map
the recorded observations to the recorded actions, which does not depend on
the machine, and that the env still gives about those actions, which
depends on PyBullet's floating-point results on the CPU at hand).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from skills.placing import PlaceBlockEnv, held_out_seeds
from skills.placing.evaluate import Policy, evaluate
from skills.placing.goal import convert_goal_zip
from skills.placing.policies import POLICY_DIR, SHIPPED, load_policy, shipped_files, shipped_stem
from skills.placing.policy_file import PolicyFileError, convert_sb3_zip, write_sha256sums
from skills.placing.spaces import ACTION_HIGH, ACTION_LOW

REFERENCE_EPISODES = 5
"""Held-out episodes whose first actions a shipped record keeps."""


def reference_pairs(
    predictor: Policy, env_kwargs: dict, episodes: int = REFERENCE_EPISODES
) -> tuple[list[list[float]], list[list[float]]]:
    """The first observation of the first held-out episodes and the policy's
    deterministic action on each (observations as float32, actions rounded to 1e-6)."""
    import numpy as np

    env = PlaceBlockEnv(**{**env_kwargs, "exact_reset": True})
    observations = []
    try:
        for seed in held_out_seeds(episodes):
            obs, _ = env.reset(seed=seed)
            observations.append([float(x) for x in np.asarray(obs, dtype=np.float32).ravel()])
    finally:
        env.close()
    return observations, actions_on(predictor, observations)


def reference_actions(predictor: Policy, env_kwargs: dict, episodes: int = REFERENCE_EPISODES) -> list[list[float]]:
    """The policy's deterministic actions on the first observation of the first held-out episodes."""
    return reference_pairs(predictor, env_kwargs, episodes)[1]


def actions_on(predictor: Policy, observations: list[list[float]]) -> list[list[float]]:
    """The policy's deterministic actions on given observations (rounded to 1e-6)."""
    import numpy as np

    out = []
    for obs in observations:
        action, _ = predictor.predict(np.asarray(obs, dtype=np.float32), deterministic=True)
        out.append([round(float(x), 6) for x in np.asarray(action).ravel()])
    return out


RECORD_KEYS = ("episodes", "seeds", "uncertainty", "mean_pos_err_mm", "median_pos_err_mm", "p95_pos_err_mm",
               "mean_rot_err_deg", "mean_base_disp_mm", "peak_force_n_p95", "success_rate", "mean_return")  # fmt: skip
"""The entries of an evaluation summary a shipped record keeps."""


def _in_cell(kw: dict, cell: str) -> dict:
    """The env options ``kw`` placing in the cell ``cell`` (a preset name; ``none`` leaves them as they are)."""
    return {**kw, "uncertainty": cell} if cell != "none" else kw


def _first_20(predictor: Policy, block: str, kw: dict, cell: str) -> dict:
    """The first 20 held-out episodes (what the tests re-run), under the cell it was trained in."""
    r = evaluate(predictor, block=block, episodes=20, env_kwargs=_in_cell(kw, cell), progress=False)
    return {k: r[k] for k in ("episodes", "uncertainty", "mean_pos_err_mm", "success_rate")}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m skills.ship_policy", description=__doc__.split("\n\n")[0])
    ap.add_argument("run", type=Path, help="training output folder")
    ap.add_argument("--which", choices=["best", "final"], default="best", help="best held-out checkpoint or final")
    ap.add_argument(
        "--checkpoint", type=Path, default=None, help="ship this zip of the run instead (e.g. a kept checkpoint)"
    )
    ap.add_argument(
        "--name",
        choices=sorted(SHIPPED),
        default=None,
        help="which shipped policy it becomes (default: paper for a goal-conditioned run, else td3)",
    )
    ap.add_argument("--episodes", type=int, default=1000, help="held-out episodes for the record")
    a = ap.parse_args(argv)
    try:
        cfg = json.loads((a.run / "config.json").read_text())
    except (OSError, ValueError) as exc:
        print(f"error: {a.run / 'config.json'}: {exc}", file=sys.stderr)
        return 2
    block = cfg["block"]
    goal = bool(cfg.get("her") or cfg.get("gripper"))
    name = a.name or ("paper" if goal else "td3")
    if goal != (name == "paper"):
        print(f"error: a {'goal-conditioned' if goal else 'flat'} run cannot ship as {name!r}", file=sys.stderr)
        return 2
    src = a.checkpoint or a.run / ("best.zip" if a.which == "best" else f"place_{block}.zip")
    if not src.is_file():
        print(f"error: {src} not found", file=sys.stderr)
        return 2
    ckpt = json.loads((a.run / "checkpoint.json").read_text())
    best = json.loads((a.run / "best.json").read_text()) if a.which == "best" and a.checkpoint is None else None
    POLICY_DIR.mkdir(exist_ok=True)
    stem = POLICY_DIR / shipped_stem(block, name)
    try:
        if goal:
            _, config = convert_goal_zip(src, stem)
        else:
            _, config = convert_sb3_zip(src, stem, ACTION_LOW, ACTION_HIGH)
    except PolicyFileError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    steps = json.loads(config.read_text())["source"].get("num_timesteps")
    env_kwargs = {"block": block, **cfg["env_kwargs"]}
    # The cell it was trained in is the record's, not the policy's options: where it places, the
    # backend's cell decides (an env option would add that cell's errors to an exact simulation).
    trained_in = env_kwargs.pop("uncertainty", None) or "none"
    stem.with_name(stem.name + ".env.json").write_text(json.dumps(env_kwargs, indent=2))
    write_sha256sums(POLICY_DIR, shipped_files(block, name))
    predictor, kw, _ = load_policy(name, block)
    evals = {}
    for cell in dict.fromkeys([trained_in, "none"]):
        evals[cell] = evaluate(
            predictor, block=block, episodes=a.episodes, env_kwargs=_in_cell(kw, cell), policy_name=name
        )
    res = evals[trained_in]
    train_meta = {}
    meta_path = a.run / f"place_{block}.train.json"
    if meta_path.exists():
        train_meta = json.loads(meta_path.read_text())
    record = {
        "command": train_meta.get("command", f"python -m skills.train_place --block {block} --out {a.run}"),
        "block": block,
        "seed": cfg["seed"],
        "steps": best["steps"] if best else (steps if a.checkpoint is not None and steps else ckpt["steps"]),
        "steps_trained": ckpt["steps"],
        "wall_s": ckpt["wall_s"],
        "which": str(a.checkpoint.name) if a.checkpoint is not None else a.which,
        "uncertainty": trained_in,
        "machine": "2 CPU cores, no GPU (development machine)",
        "config": cfg,
        "eval": {k: res[k] for k in RECORD_KEYS},
    }
    record["eval_by_uncertainty"] = {cell: {k: r[k] for k in RECORD_KEYS} for cell, r in evals.items()}
    record["eval_first_20"] = _first_20(predictor, block, kw, trained_in)
    record["demonstrations"] = train_meta.get("demonstrations")
    record["reference_observations"], record["reference_actions"] = reference_pairs(predictor, kw)
    stem.with_name(stem.name + ".train.json").write_text(json.dumps(record, indent=2))
    print(json.dumps(record["eval"], indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
