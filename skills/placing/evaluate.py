"""Evaluate a placing policy on the held-out test episodes (paper, section III-E).

    python -m skills.evaluate_place --policy scripted --block rect --episodes 1000 --json out.json
    python -m skills.evaluate_place --policy td3 --block sl          # skills/policies/place_sl.pt
    python -m skills.evaluate_place --policy runs/x/best.zip --residual
    python -m skills.evaluate_place --policy guarded --block sl --uncertainty cell --episodes 1000 --json out.json
    python -m skills.evaluate_place --policy guarded --block sl --episodes 1000 --workers 2   # on a local Ray

``--policy``: ``scripted`` (:class:`skills.placing.scripted.ScriptedPlacer`),
``guarded`` (:class:`skills.placing.guarded.GuardedPlacer`; its env gets
``wrench_obs=True``), ``td3`` (the shipped policy) or the path of a policy
file: an SB3 zip, read without unpickling (one that only unpickling could load
is refused unless ``--trust-policy``), or the safe format's ``.pt`` /
``.policy.json`` (:mod:`skills.placing.policy_file`).
``--uncertainty``: a preset of :mod:`skills.placing.uncertainty` (``none``,
``cell``, ``cell_camera``), for any policy; scoring uses the true poses.
``--workers N [--address auto|HOST:PORT]``: the episodes spread over Ray
workers (:func:`tamp.parallel.map_ordered`), with the serial run's numbers:
every episode runs on a simulation rebuilt at its reset (``exact_reset``,
the default here for serial runs too; ``--no-exact-reset`` keeps one
simulation, serial only).

The episodes are ``seed, seed + 1, ...`` (default from
:data:`skills.placing.TEST_SEED_START`: configurations never drawn in
training).  Errors are measured at the end of each episode, after the policy
released the block: the placed block's centre position and rotation error
against its target, and how far the base block moved.  A trained policy's zip
comes with the env kwargs it was trained with, ``<zip stem>.env.json`` next
to it (:func:`skills.placing.env_kwargs_path`); evaluation builds the same
env from them.

:func:`evaluate` is the loop, for training scripts' periodic evaluation.
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import sys
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from skills.placing import (
    SUCCESS_BASE_TOL,
    SUCCESS_POS_TOL,
    SUCCESS_ROT_TOL,
    TEST_SEED_START,
    PlaceBlockEnv,
    PlaceEnvConfig,
    load_env_kwargs,
)
from skills.placing.config import ESTIMATORS
from skills.placing.guarded import GuardedPlacer
from skills.placing.policies import POLICY_DIR, SHIPPED, load_learned, shipped_files, shipped_policy
from skills.placing.policy_file import SUMS_NAME, verify_sha256sums
from skills.placing.scripted import ScriptedPlacer
from skills.placing.targets import TARGET_FAMILIES
from skills.placing.uncertainty import PRESETS, Uncertainty
from tamp.errors import TampError
from tamp.parallel import map_ordered


class Policy(Protocol):
    """Anything with SB3's ``predict``: ``(action, state)`` for an observation."""

    def predict(self, observation: np.ndarray, deterministic: bool = True) -> tuple[np.ndarray, Any]: ...


def _actor(policy: Policy | Callable[[np.ndarray], np.ndarray]) -> Callable[[np.ndarray], np.ndarray]:
    if hasattr(policy, "predict"):
        return lambda obs: policy.predict(obs, deterministic=True)[0]
    if callable(policy):
        return policy
    raise TypeError("policy must have predict(obs, deterministic=True) or be callable(obs) -> action")


def evaluate(
    policy: Policy | Callable[[np.ndarray], np.ndarray],
    *,
    block: str = "rect",
    episodes: int = 1000,
    seed: int = TEST_SEED_START,
    env_kwargs: Mapping[str, Any] | None = None,
    env: PlaceBlockEnv | None = None,
    progress: bool = True,
    policy_name: str | None = None,
    per_episode: bool = False,
    workers: int = 1,
    address: str | None = None,
) -> dict[str, Any]:
    """Run ``episodes`` test episodes (seeds ``seed`` ...) and summarize them.

    ``env_kwargs`` are :class:`PlaceBlockEnv` options (their ``block``, if
    any, must equal ``block``); alternatively pass a ready ``env`` to reuse.
    ``workers`` > 1 or an ``address`` spread the episodes over Ray workers
    (:func:`tamp.parallel.map_ordered`: a local Ray with this machine's cores,
    or the cluster at ``address``), in contiguous chunks, each on an env of
    its own; those envs rebuild their simulation at every reset
    (``exact_reset=True``, set here), so every episode's numbers depend on its
    seed alone and equal a serial run's with ``exact_reset=True`` (only
    ``wall_time_s`` and ``workers`` differ).  The policy is pickled to the
    workers; a stateful one must reset itself at an episode's first step.
    Returns a JSON-able dict: ``episodes``, ``block``, ``mean_pos_err_mm``,
    ``median_pos_err_mm``, ``p95_pos_err_mm``, ``mean_rot_err_deg``,
    ``mean_base_disp_mm``, ``success_rate`` (released, within 5 mm and 3 deg,
    base moved < 2 mm, peak contact force <= ``max_peak_force``), ``release_rate``, ``mean_return``,
    ``uncertainty`` (the env's), ``peak_force_n_mean`` and ``peak_force_n_p95`` (the peak normal
    force, N, on the base block and the table per episode: mean and 95th percentile),
    ``mean_episode_steps``, ``per_target``, per-episode lists (``returns``,
    ``pos_errs_mm``, ``rot_errs_deg``, ``base_disps_mm``, ``successes``), the
    ``env_kwargs`` used, ``policy`` (``policy_name``, default the policy's
    class name) and ``workers``.
    Raises ValueError for inconsistent options,
    :class:`tamp.parallel.ParallelError` when Ray is missing or unreachable.
    """
    if episodes < 1:
        raise ValueError(f"episodes must be at least 1, got {episodes}")
    if workers < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")
    parallel = workers > 1 or address is not None
    if env is not None and parallel:
        raise ValueError("a ready env cannot go to workers; pass env_kwargs instead of env")
    if env is not None and env.config.block != block:
        raise ValueError(f"env places '{env.config.block}' blocks but block is '{block}'")
    kw = dict(env_kwargs or {})
    if kw.setdefault("block", block) != block:
        raise ValueError(f"env_kwargs say block '{kw['block']}' but block is '{block}'")
    seeds = range(seed, seed + episodes)
    t0 = time.perf_counter()
    if parallel:
        kw["exact_reset"] = True
        config = PlaceEnvConfig.from_dict(kw)  # a bad option fails here, not on a worker
        # A few chunks per worker: short tasks even out the load, and each builds its env once.
        chunks = [c.tolist() for c in np.array_split(np.array(seeds), min(episodes, 4 * workers))]
        run = functools.partial(_rollouts, policy=policy, env_kwargs=kw)
        desc = f"evaluate {block} ({workers} workers)" if progress else None
        parts = map_ordered(run, chunks, workers=workers, address=address, desc=desc)
        rows = [r for part, _ in parts for r in part]
        steps = sum(n for _, n in parts)
    else:
        own_env = env is None
        run_env = PlaceBlockEnv(**kw) if env is None else env
        config = run_env.config
        it: Any = seeds
        if progress:
            from tqdm import tqdm

            it = tqdm(seeds, desc=f"evaluate {block}", unit="ep", file=sys.stderr)
        try:
            rows, steps = _rollouts(it, policy=policy, env=run_env)
        finally:
            if own_env:
                run_env.close()
    wall = time.perf_counter() - t0
    summary = _summary(rows, block=block, env_config=config, seed=seed, wall=wall, steps=steps)
    summary["policy"] = policy_name or type(policy).__name__
    summary["workers"] = workers
    if per_episode:  # for training curves (percentile bands)
        keys = ("episode_seed", "target", "pos_err", "rot_err", "base_disp", "peak_force_n", "is_success", "return")
        summary["per_episode"] = [{k: r[k] for k in keys} for r in rows]
    return summary


def _rollouts(
    seeds: Iterable[int],
    *,
    policy: Policy | Callable[[np.ndarray], np.ndarray],
    env: PlaceBlockEnv | None = None,
    env_kwargs: Mapping[str, Any] | None = None,
) -> tuple[list[dict[str, Any]], int]:
    """The final ``info`` (plus ``return``) of each seed's episode, and the env steps taken.

    On ``env``, or on an env made from ``env_kwargs`` and closed afterwards
    (what a worker runs: module level, so it pickles).
    """
    default = _actor(policy)
    run_env = PlaceBlockEnv(**dict(env_kwargs or {})) if env is None else env
    rows: list[dict[str, Any]] = []
    steps = 0
    try:
        for s in seeds:
            obs, info = run_env.reset(seed=s)
            # A hand-written controller gets the target's structure-aware options, as in a build.
            task = run_env.task_options
            for_task = getattr(policy, "for_task", None)
            act = _actor(for_task(task)) if task and for_task is not None else default
            ret = 0.0
            while True:
                obs, r, terminated, truncated, info = run_env.step(act(obs))
                ret += r
                steps += 1
                if terminated or truncated:
                    break
            rows.append({**info, "return": ret})
    finally:
        if env is None:
            run_env.close()
    return rows, steps


def _summary(
    rows: Sequence[Mapping[str, Any]], *, block: str, env_config: PlaceEnvConfig, seed: int, wall: float, steps: int
) -> dict[str, Any]:
    pos = np.array([r["pos_err"] for r in rows]) * 1000.0
    rot = np.degrees([r["rot_err"] for r in rows])
    base = np.array([r["base_disp"] for r in rows]) * 1000.0
    peak = np.array([r["peak_force_n"] for r in rows])
    per_target: dict[str, dict[str, float]] = {}
    for name in sorted({r["target"] for r in rows}):
        sel = [r for r in rows if r["target"] == name]
        per_target[name] = {
            "episodes": len(sel),
            "success_rate": float(np.mean([r["is_success"] for r in sel])),
            "mean_pos_err_mm": float(np.mean([r["pos_err"] for r in sel]) * 1000.0),
        }
    return {
        "episodes": len(rows),
        "block": block,
        "policy": "",
        "seeds": [seed, seed + len(rows) - 1],
        "mean_pos_err_mm": float(pos.mean()),
        "median_pos_err_mm": float(np.median(pos)),
        "p95_pos_err_mm": float(np.percentile(pos, 95)),
        "max_pos_err_mm": float(pos.max()),
        "mean_rot_err_deg": float(rot.mean()),
        "p95_rot_err_deg": float(np.percentile(rot, 95)),
        "mean_base_disp_mm": float(base.mean()),
        "p95_base_disp_mm": float(np.percentile(base, 95)),
        "uncertainty": env_config.uncertainty,
        "peak_force_n_mean": float(peak.mean()),
        "peak_force_n_p95": float(np.percentile(peak, 95)),
        "success_rate": float(np.mean([r["is_success"] for r in rows])),
        "release_rate": float(np.mean([r["released"] for r in rows])),
        "mean_return": float(np.mean([r["return"] for r in rows])),
        "mean_episode_steps": float(np.mean([r["step"] for r in rows])),
        "success_criteria": {
            "pos_err_mm": SUCCESS_POS_TOL * 1000.0,
            "rot_err_deg": math.degrees(SUCCESS_ROT_TOL),
            "base_disp_mm": SUCCESS_BASE_TOL * 1000.0,
            "peak_force_n": env_config.max_peak_force,
            "released": True,
        },
        "per_target": per_target,
        "returns": [float(r["return"]) for r in rows],
        "pos_errs_mm": [float(v) for v in pos],
        "rot_errs_deg": [float(v) for v in rot],
        "base_disps_mm": [float(v) for v in base],
        "peak_forces_n": [float(v) for v in peak],
        "successes": [bool(r["is_success"]) for r in rows],
        "env_kwargs": env_config.to_dict(),
        "wall_time_s": wall,
        "env_steps": steps,
    }


# --------------------------------------------------------------------------- CLI


class _UsageError(TampError):
    """A command-line mistake; printed as one line, exit status 2."""


def _policy_file(choice: str, block: str) -> Path:
    if choice in SHIPPED:
        path = shipped_policy(block, POLICY_DIR, choice)
        if not path.is_file():
            raise _UsageError(
                f"no shipped policy {path} ({choice}) for {block} blocks; train one (python -m skills.train_place) "
                "or pass --policy PATH.zip"
            )
        verify_sha256sums(POLICY_DIR, shipped_files(block, choice), SUMS_NAME)
        return path
    path = Path(choice)
    if not path.is_file():
        raise _UsageError(f"policy file {path} not found (use scripted, guarded, td3 or the path of an SB3 zip)")
    return path


def _env_kwargs(args: argparse.Namespace, saved: Mapping[str, Any] | None, source: str) -> dict[str, Any]:
    cli = {
        "block": args.block,
        "action_space": args.action_space,
        "residual": True if args.residual else None,
        "obs_noise": args.obs_noise,
        "uncertainty": args.uncertainty,
        "wrench_force_noise": args.wrench_force_noise,
        "contact_stiffness": args.contact_stiffness,
        "estimator": args.estimator,
        "targets": args.targets,
    }
    # Evaluation conditions a policy may be tested under whatever it was trained with.
    free = ("obs_noise", "uncertainty", "wrench_force_noise", "contact_stiffness", "targets")
    kw: dict[str, Any] = dict(saved or {})
    for key, value in cli.items():
        if value is None:
            continue
        if saved is not None and key in saved and saved[key] != value and key not in free:
            raise _UsageError(
                f"the policy was trained with {key}={saved[key]!r} ({source}); drop the option or pass that value"
            )
        kw[key] = value
    kw.setdefault("block", "rect")
    PlaceEnvConfig.from_dict(kw)  # validate early, with a readable message
    return kw


def _preset(name: str) -> str:
    try:
        Uncertainty.from_name(name)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return name


def _build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m skills.evaluate_place", description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--policy",
        default="scripted",
        help="scripted, guarded, td3 (the shipped policy), paper (the shipped paper-formulation policy, rect) or "
        "the path of an SB3 zip",
    )
    ap.add_argument(
        "--block", choices=("rect", "sl"), default=None, help="block type (default: the policy's, else rect)"
    )
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument(
        "--seed", type=int, default=TEST_SEED_START, help="first episode seed (test seeds start at 1000000)"
    )
    ap.add_argument("--json", type=Path, default=None, help="write the summary here")
    ap.add_argument("--action-space", choices=("joint", "cartesian"), default=None)
    ap.add_argument("--residual", action="store_true", help="the policy's action adds to the scripted controller's")
    ap.add_argument("--obs-noise", type=float, default=None, help="std of observation noise (obs units)")
    ap.add_argument(
        "--no-residual-gate",
        action="store_true",
        help="diagnostic: run a gated residual policy with its residual acting up to the target",
    )
    ap.add_argument(
        "--uncertainty",
        type=_preset,
        default=None,
        help=f"the cell's errors, a preset: {', '.join(PRESETS)} (default none)",
    )
    ap.add_argument(
        "--release-lift",
        type=float,
        default=None,
        metavar="M",
        help="--policy guarded: back the block off this far (m) after the wrist felt contact, then let go"
        " (GuardedPlacer release_lift; default 0: let go at once)",
    )
    ap.add_argument(
        "--lift-speed",
        type=float,
        default=None,
        metavar="M/S",
        help="--policy guarded with --release-lift: the speed of the back-off (m/s; default 0.02)",
    )
    ap.add_argument(
        "--estimator",
        choices=ESTIMATORS,
        default=None,
        help="what the controller reads: the raw readings (default) or the filtered positions of"
        " skills.placing.estimate; a learned policy gets the one it was trained with",
    )
    ap.add_argument(
        "--targets",
        choices=TARGET_FAMILIES,
        default=None,
        help="the target configurations drawn: resting (default: the figures before 2026-12-25), hooked (sl:"
        " the column hook of every SL build, with the options a build gives it) or all",
    )
    ap.add_argument(
        "--wrench-force-noise",
        type=float,
        default=None,
        help="std (N) of the wrist force noise (default 1; a CB3-like sensor: 3.6)",
    )
    ap.add_argument(
        "--contact-stiffness",
        type=float,
        default=None,
        help="contact stiffness (N/m) of the blocks and the table (default: PyBullet's)",
    )
    ap.add_argument(
        "--trust-policy",
        action="store_true",
        help="load an SB3 zip that cannot be read safely with TD3.load (this runs any code in the file)",
    )
    ap.add_argument(
        "--workers",
        type=int,
        default=1,
        help="spread the episodes over N Ray workers (a local Ray with this machine's cores, or --address);"
        " the numbers are the serial run's (needs pip install '.[scale]')",
    )
    ap.add_argument(
        "--address",
        default=None,
        help="a running Ray cluster: auto (the one this node is in) or HOST:PORT of its head (default: a local Ray)",
    )
    ap.add_argument(
        "--no-exact-reset",
        action="store_true",
        help="serial only: keep one simulation for all episodes instead of rebuilding it per episode (~10 ms"
        " faster each; an episode's numbers then depend, at solver precision, on the episodes before it)",
    )
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point; returns the exit status."""
    args = _build_parser().parse_args(argv)
    try:
        if args.workers < 1:
            raise _UsageError(f"--workers must be at least 1, got {args.workers}")
        if args.no_exact_reset and (args.workers > 1 or args.address is not None):
            raise _UsageError(
                "--no-exact-reset needs --workers 1 and no --address: on workers each episode gets a rebuilt simulation"
            )
        if args.seed < TEST_SEED_START:
            print(
                f"warning: seed {args.seed} < {TEST_SEED_START}: these episodes may have been seen in training",
                file=sys.stderr,
            )
        if args.release_lift is not None and args.policy != "guarded":
            raise _UsageError("--release-lift is an option of --policy guarded")
        if args.lift_speed is not None and args.release_lift is None:
            raise _UsageError("--lift-speed sets the speed of --release-lift: give --release-lift M too")
        if args.lift_speed is not None and not args.lift_speed > 0:
            raise _UsageError(f"--lift-speed must be positive (m/s), got {args.lift_speed:g}")
        if args.policy in ("scripted", "guarded"):
            if args.residual:
                raise _UsageError(
                    f"--residual needs a learned policy; the {args.policy} controller alone is --policy {args.policy}"
                )
            kw = _env_kwargs(args, None, "")
            if args.policy == "guarded":
                kw["wrench_obs"] = True
                lift = {} if args.release_lift is None else {"release_lift": args.release_lift}
                if args.lift_speed is not None:
                    lift["lift_speed"] = args.lift_speed
                policy: Any = GuardedPlacer.for_config(PlaceEnvConfig.from_dict(kw), **lift)
            else:
                policy = ScriptedPlacer.for_config(PlaceEnvConfig.from_dict(kw))
        else:
            block_hint = args.block or "rect"
            zip_path = _policy_file(args.policy, block_hint)
            saved = load_env_kwargs(zip_path)
            if saved is None:
                print(
                    f"note: no {zip_path.stem}.env.json next to {zip_path}; using the command-line env options",
                    file=sys.stderr,
                )
            kw = _env_kwargs(args, saved, f"{zip_path.stem}.env.json")
            if args.no_residual_gate:
                kw.pop("residual_gate", None)
            if args.block is None and args.policy in SHIPPED:
                kw["block"] = block_hint
            # read without unpickling; checked against the env's observation and action sizes
            policy = load_learned(zip_path, PlaceEnvConfig.from_dict(kw), trust=args.trust_policy)
        # Rebuilt per episode, an episode's numbers depend on its seed alone: any
        # split over workers gives the serial run's numbers.
        kw["exact_reset"] = not args.no_exact_reset
        summary = evaluate(
            policy,
            block=kw["block"],
            episodes=args.episodes,
            seed=args.seed,
            env_kwargs=kw,
            progress=not args.no_progress,
            policy_name=args.policy,
            workers=args.workers,
            address=args.address,
        )
    except (TampError, ValueError, KeyError) as exc:
        msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f"error: {msg}", file=sys.stderr)
        return 2
    if args.release_lift is not None:
        summary["release_lift_m"] = args.release_lift
        summary["lift_speed_m_s"] = policy.lift_speed
    text = json.dumps(summary, indent=2)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
