"""Sweeps of placing-policy training on Ray Tune: ``python -m skills.sweep CONFIG.yaml``.

    python -m skills.sweep skills/sweeps/smoke.yaml --json sweep.json            # a local Ray
    python -m skills.sweep my_sweep.yaml --address auto --out runs/sweeps/mine   # a Ray cluster

Every trial is a :func:`skills.placing.train.train` run (what ``python -m
skills.train_place`` does) followed by an evaluation of its final policy on
held-out episodes (:func:`skills.placing.evaluate.evaluate`, the numbers
``python -m skills.evaluate_place --policy DIR/place_<block>.zip`` prints).
Ray Tune runs the trials, one CPU each, as many at once as the cluster has
CPUs: a local Ray with this machine's cores by default, or the cluster at
``--address`` (``auto`` or ``HOST:PORT``; every node needs this package).

The config (YAML)::

    name: smoke                # the sweep's name (default: the file's stem)
    train:                     # fixed for every trial: TrainConfig fields and env options
      block: rect
      steps: 300
    grid:                      # every combination of these lists
      seed: [0, 1]
      uncertainty: [none, cell]
    search:                    # drawn `samples` times per grid point
      learning_rate: {loguniform: [1.0e-5, 1.0e-3]}
      action_noise: {uniform: [0.1, 0.5]}
      batch_size: {choice: [64, 128]}
    samples: 1
    evaluate: {episodes: 20, seed: 1000000}   # held-out episodes; `uncertainty:` to test under a preset
    metric: success_rate       # picks the best trial (ties: the lower mean position error)

A parameter is a field of :class:`skills.placing.train.TrainConfig` (``seed``,
``learning_rate``, ``steps`` ...) or an env option of
:class:`skills.placing.PlaceEnvConfig` (``uncertainty``, ``residual_scale``
...), which goes into the trial's ``env_kwargs``.

Output, in ``--out`` (default ``runs/sweeps/<name>``): ``trials/<trial id>/``
(each trial's training folder, its ``held_out.json``), ``results.csv`` (the
table, also printed), ``best/`` (the best trial's policy zip, env json and
training record) and Tune's state in ``tune/``.  Run the same command again to
resume: finished trials are kept, unfinished or failed ones go on from their
last checkpoint.  ``--json F``: ``trials`` (per trial its ``config``: the swept parameters,
``train_config``: all of them, its ``held_out`` result and ``status``) and
``best`` (one of them, ``dir`` its copy in ``best/``).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import itertools
import json
import shutil
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from skills.placing import TEST_SEED_START, PlaceEnvConfig
from skills.placing.evaluate import evaluate
from skills.placing.policies import load_learned
from skills.placing.train import TrainConfig, train
from tamp.errors import TampError, did_you_mean
from tamp.parallel import import_ray, init_ray

SWEEP_DIR = Path(__file__).resolve().parent.parent / "sweeps"
"""The shipped sweep configs (``skills/sweeps/*.yaml``), run by name."""

TOP_KEYS = ("name", "train", "grid", "search", "samples", "evaluate", "metric")
EVALUATE_KEYS = ("episodes", "seed", "uncertainty")
DOMAINS = ("uniform", "loguniform", "randint", "choice")
METRICS = {
    "success_rate": "max",
    "mean_pos_err_mm": "min",
    "p95_pos_err_mm": "min",
    "mean_rot_err_deg": "min",
    "mean_base_disp_mm": "min",
    "mean_return": "max",
}
"""What may pick the best trial, and whether higher (``max``) or lower is better."""

TRAIN_FIELDS = tuple(f.name for f in dataclasses.fields(TrainConfig) if f.name != "env_kwargs")
ENV_FIELDS = tuple(f.name for f in dataclasses.fields(PlaceEnvConfig) if f.name != "block")


class SweepError(TampError):
    """A sweep config or a sweep's folder is wrong; the message names the file and the field."""


@dataclass(frozen=True)
class SweepConfig:
    """A parsed sweep config (see the module docstring); plain values."""

    name: str
    train: Mapping[str, Any]
    grid: Mapping[str, Sequence[Any]]
    search: Mapping[str, Mapping[str, Any]]
    samples: int = 1
    eval_episodes: int = 20
    eval_seed: int = TEST_SEED_START
    eval_uncertainty: str | None = None
    metric: str = "success_rate"

    def train_config(self, params: Mapping[str, Any]) -> TrainConfig:
        """The trial's TrainConfig: the defaults, then ``train:``, then the trial's ``params``."""
        values = {**self.train, **params}
        env_kwargs = dict(TrainConfig().env_kwargs)
        fields: dict[str, Any] = {}
        for key, value in values.items():
            if key in TRAIN_FIELDS:
                fields[key] = tuple(value) if key == "net_arch" else value
            else:
                env_kwargs[key] = value
        if not env_kwargs.get("residual"):
            env_kwargs.pop("residual_gate", None)
            env_kwargs.pop("residual_scale", None)
        return TrainConfig(**fields, env_kwargs=env_kwargs)

    def grid_points(self) -> list[dict[str, Any]]:
        keys = list(self.grid)
        return [dict(zip(keys, combo, strict=True)) for combo in itertools.product(*self.grid.values())]

    @property
    def trials(self) -> int:
        """How many trials the sweep runs."""
        return len(self.grid_points()) * self.samples


def resolve_config(name: str) -> Path:
    """A config path, or the name of a shipped one (``smoke`` = ``skills/sweeps/smoke.yaml``)."""
    path = Path(name)
    if path.is_file():
        return path
    shipped = SWEEP_DIR / f"{name}.yaml"
    if shipped.is_file():
        return shipped
    known = sorted(p.stem for p in SWEEP_DIR.glob("*.yaml"))
    raise SweepError(f"sweep config {name} not found (a YAML file, or a shipped one: {', '.join(known)})")


def load_sweep(path: Path) -> SweepConfig:
    """Parse and check a sweep config; :class:`SweepError` names the file and the field."""
    try:
        raw = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f":{mark.line + 1}" if mark is not None else ""
        raise SweepError(f"{path}{where}: not valid YAML ({getattr(exc, 'problem', exc)})") from None
    if not isinstance(raw, dict):
        raise SweepError(f"{path}: a sweep config is a mapping with the keys {', '.join(TOP_KEYS)}")
    for key in raw:
        if key not in TOP_KEYS:
            raise SweepError(
                f"{path}: unknown key '{key}'{did_you_mean(str(key), TOP_KEYS)}; known: {', '.join(TOP_KEYS)}"
            )

    def mapping(key: str) -> dict[str, Any]:
        value = raw.get(key) or {}
        if not isinstance(value, dict):
            raise SweepError(f"{path}: {key} must be a mapping of parameter names to values")
        for name in value:
            _check_param(path, f"{key}.{name}", str(name))
        return value

    fixed, grid, search = mapping("train"), mapping("grid"), mapping("search")
    for name, values in grid.items():
        if not isinstance(values, list) or not values:
            raise SweepError(f"{path}: grid.{name} must be a non-empty list of values")
    for name, spec in search.items():
        _check_domain(path, f"search.{name}", spec)
    both = (set(fixed) & set(grid)) | (set(fixed) & set(search)) | (set(grid) & set(search))
    if both:
        raise SweepError(f"{path}: '{sorted(both)[0]}' is set in more than one of train, grid and search")
    ev = raw.get("evaluate") or {}
    if not isinstance(ev, dict):
        raise SweepError(f"{path}: evaluate must be a mapping with the keys {', '.join(EVALUATE_KEYS)}")
    for key in ev:
        if key not in EVALUATE_KEYS:
            raise SweepError(f"{path}: unknown key 'evaluate.{key}'{did_you_mean(str(key), EVALUATE_KEYS)}")
    samples, episodes = raw.get("samples", 1), ev.get("episodes", 20)
    for field, value in (("samples", samples), ("evaluate.episodes", episodes)):
        if not isinstance(value, int) or isinstance(value, bool) or value < 1:
            raise SweepError(f"{path}: {field} must be a positive integer, got {value!r}")
    metric = raw.get("metric", "success_rate")
    if metric not in METRICS:
        raise SweepError(
            f"{path}: unknown metric '{metric}'{did_you_mean(str(metric), METRICS)}; known: {', '.join(METRICS)}"
        )
    seed = ev.get("seed", TEST_SEED_START)
    if not isinstance(seed, int) or isinstance(seed, bool):
        raise SweepError(f"{path}: evaluate.seed must be an integer, got {seed!r}")
    cfg = SweepConfig(
        name=str(raw.get("name") or path.stem),
        train=fixed,
        grid=grid,
        search=search,
        samples=samples,
        eval_episodes=episodes,
        eval_seed=seed,
        eval_uncertainty=None if ev.get("uncertainty") is None else str(ev["uncertainty"]),
        metric=metric,
    )
    _check_trials(path, cfg)
    return cfg


def _check_param(path: Path, field: str, name: str) -> None:
    known = (*TRAIN_FIELDS, *ENV_FIELDS)
    if name not in known:
        raise SweepError(
            f"{path}: {field}: unknown parameter '{name}'{did_you_mean(name, known)}"
            " (a TrainConfig field or a placing env option)"
        )


def _check_domain(path: Path, field: str, spec: Any) -> None:
    if not isinstance(spec, dict) or len(spec) != 1 or next(iter(spec)) not in DOMAINS:
        raise SweepError(f"{path}: {field} must be one of {{{' | '.join(f'{d}: ...' for d in DOMAINS)}}}")
    kind, args = next(iter(spec.items()))
    if not isinstance(args, list) or not args:
        raise SweepError(f"{path}: {field}.{kind} must be a list ([low, high] or the choices)")
    if kind == "choice":
        return
    if len(args) != 2 or not all(isinstance(a, int | float) and not isinstance(a, bool) for a in args):
        raise SweepError(f"{path}: {field}.{kind} must be [low, high] (numbers), got {args!r}")
    low, high = args
    if not low < high or (kind == "loguniform" and low <= 0):
        raise SweepError(
            f"{path}: {field}.{kind}: need {'0 < ' if kind == 'loguniform' else ''}low < high, got {args!r}"
        )
    if kind == "randint" and not (isinstance(low, int) and isinstance(high, int)):
        raise SweepError(f"{path}: {field}.randint takes integers, got {args!r}")


def _domain_example(spec: Mapping[str, Any]) -> Any:
    return next(iter(spec.values()))[0]  # the low end or the first choice: enough to check type and range


def _check_trials(path: Path, cfg: SweepConfig) -> None:
    """Build every grid point's TrainConfig and env config once, so a bad value fails now, not on a worker."""
    example = {name: _domain_example(spec) for name, spec in cfg.search.items()}
    for point in cfg.grid_points():
        params = {**point, **example}
        try:
            tc = cfg.train_config(params)
            PlaceEnvConfig.from_dict({"block": tc.block, **tc.env_kwargs})
            if cfg.eval_uncertainty is not None:
                PlaceEnvConfig.from_dict({"block": tc.block, **tc.env_kwargs, "uncertainty": cfg.eval_uncertainty})
        except (TypeError, ValueError, KeyError) as exc:
            msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
            raise SweepError(f"{path}: trial {params}: {msg}") from None
        for name in ("steps", "eval_every", "eval_episodes", "checkpoint_every", "batch_size"):
            value = getattr(tc, name)
            if not isinstance(value, int) or value < 1:
                raise SweepError(f"{path}: {name} must be a positive integer, got {value!r} (trial {params})")


# --------------------------------------------------------------------------- one trial


def run_trial(params: Mapping[str, Any], sweep: SweepConfig, trial_dir: Path) -> dict[str, Any]:
    """Train one trial in ``trial_dir`` (resuming from its checkpoint) and evaluate it held-out.

    Returns the held-out result (also written to ``trial_dir/held_out.json``).
    """
    cfg = sweep.train_config(params)
    final = train(cfg, trial_dir, progress=False)
    kw: dict[str, Any] = {"block": cfg.block, **cfg.env_kwargs, "exact_reset": True}
    if sweep.eval_uncertainty is not None:
        kw["uncertainty"] = sweep.eval_uncertainty
    policy = load_learned(final, PlaceEnvConfig.from_dict(kw))
    res = evaluate(
        policy, block=cfg.block, episodes=sweep.eval_episodes, seed=sweep.eval_seed, env_kwargs=kw, progress=False
    )
    meta = json.loads((trial_dir / f"place_{cfg.block}.train.json").read_text())
    held = {
        **{m: res[m] for m in METRICS},
        "episodes": res["episodes"],
        "seeds": res["seeds"],
        "uncertainty": res["uncertainty"],
        "train_steps": meta["steps"],
        "train_wall_s": meta["wall_s"],
        "policy": str(final),
    }
    (trial_dir / "held_out.json").write_text(json.dumps(held, indent=2) + "\n")
    return held


def _tune_trial(params: dict[str, Any], *, sweep: SweepConfig, out: str) -> None:
    from ray import tune

    trial_dir = Path(out) / "trials" / tune.get_context().get_trial_id()
    held = run_trial(params, sweep, trial_dir)
    tune.report({m: held[m] for m in METRICS})  # the rest is in trial_dir/held_out.json


def _trial_dirname(trial: Any) -> str:
    return str(trial.trial_id)  # Tune's folder of a trial is named as ours in trials/


# --------------------------------------------------------------------------- the sweep


def _param_space(sweep: SweepConfig) -> dict[str, Any]:
    from ray import tune

    space: dict[str, Any] = {name: tune.grid_search(list(values)) for name, values in sweep.grid.items()}
    for name, spec in sweep.search.items():
        kind, args = next(iter(spec.items()))
        space[name] = tune.choice(list(args)) if kind == "choice" else getattr(tune, kind)(*args)
    return space


def run_sweep(sweep: SweepConfig, out: Path, *, address: str | None = None, source: str = "") -> dict[str, Any]:
    """Run (or resume) the sweep in ``out``; returns ``{"trials": [...], "best": {...} | None, ...}``.

    ``address``: a Ray cluster (``auto`` or ``HOST:PORT``); None starts a local
    Ray with this machine's cores.  Raises :class:`SweepError` when ``out``
    holds another sweep, :class:`tamp.parallel.ParallelError` for Ray.
    """
    import_ray()
    from ray import tune

    out = out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    record = out / "sweep.json"
    mine = _as_json(sweep)
    if record.exists() and json.loads(record.read_text()) != mine:
        raise SweepError(f"{out} holds a sweep of another config ({record}); pass another --out or delete it")
    record.write_text(json.dumps(mine, indent=2) + "\n")
    started = init_ray(address)
    try:
        trainable = tune.with_parameters(_tune_trial, sweep=sweep, out=str(out))
        state = out / "tune"
        if tune.Tuner.can_restore(str(state)):
            print(f"resuming the sweep in {out}", file=sys.stderr)
            tuner = tune.Tuner.restore(str(state), trainable, resume_unfinished=True, resume_errored=True)
        else:
            tuner = tune.Tuner(
                trainable,
                param_space=_param_space(sweep),
                tune_config=tune.TuneConfig(num_samples=sweep.samples, trial_dirname_creator=_trial_dirname),
                run_config=tune.RunConfig(name="tune", storage_path=str(out), verbose=0),
            )
        grid = tuner.fit()
        trials = sorted((_trial_row(grid[i], out) for i in range(len(grid))), key=lambda t: t["trial_id"])
    finally:
        if started:
            import_ray().shutdown()
    done = [t for t in trials if t["status"] == "done"]
    best = min(done, key=lambda t: _rank(t, sweep.metric)) if done else None
    if best is not None:
        _copy_best(Path(best["held_out"]["policy"]), out / "best")
        best = {**best, "dir": str(out / "best")}
    _write_csv(out / "results.csv", trials, sweep)
    return {
        "sweep": sweep.name,
        "config": source,
        "out": str(out),
        "metric": sweep.metric,
        "trials": trials,
        "best": best,
    }


def _as_json(sweep: SweepConfig) -> dict[str, Any]:
    record: dict[str, Any] = json.loads(json.dumps(dataclasses.asdict(sweep)))  # tuples as lists, as read back
    return record


def _trial_row(result: Any, out: Path) -> dict[str, Any]:
    trial_id = Path(result.path).name
    params = dict(result.config or {})
    trial_dir = out / "trials" / trial_id
    held_path = trial_dir / "held_out.json"
    if result.error is not None or not held_path.is_file():
        lines = str(result.error or "no held-out result").strip().splitlines()
        return {"trial_id": trial_id, "config": params, "status": "error", "error": lines[-1] if lines else "failed",
                "dir": str(trial_dir)}  # fmt: skip
    held = json.loads(held_path.read_text())
    train_config = json.loads((trial_dir / "config.json").read_text())  # the whole TrainConfig, as trained
    return {"trial_id": trial_id, "config": params, "train_config": train_config, "status": "done",
            "held_out": held, "dir": str(trial_dir)}  # fmt: skip


def _rank(trial: Mapping[str, Any], metric: str) -> tuple[float, float]:
    held = trial["held_out"]
    value = float(held[metric])
    return (-value if METRICS[metric] == "max" else value, float(held["mean_pos_err_mm"]))


def _copy_best(policy: Path, dest: Path) -> None:
    if dest.exists():
        shutil.rmtree(dest)
    dest.mkdir(parents=True)
    stem = policy.name.removesuffix(".zip")
    for name in (policy.name, f"{stem}.env.json", f"{stem}.train.json", "held_out.json", "eval.csv", "curve.png"):
        src = policy.parent / name
        if src.is_file():
            shutil.copy2(src, dest / name)


def _write_csv(path: Path, trials: Sequence[Mapping[str, Any]], sweep: SweepConfig) -> None:
    names = [*sweep.grid, *sweep.search]
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["trial_id", *names, "status", *METRICS, "train_steps", "train_wall_s"])
        for t in trials:
            held = t.get("held_out", {})
            w.writerow([t["trial_id"], *(t["config"].get(n) for n in names), t["status"],
                        *(held.get(m, "") for m in METRICS), held.get("train_steps", ""),
                        held.get("train_wall_s", "")])  # fmt: skip


_TABLE_METRICS = (
    ("success_rate", ".2f"),
    ("mean_pos_err_mm", ".2f"),
    ("p95_pos_err_mm", ".2f"),
    ("mean_return", ".3f"),
)


def results_table(result: Mapping[str, Any]) -> str:
    """The trials as an aligned text table, the best marked with ``*``."""
    trials = result["trials"]
    names = sorted({k for t in trials for k in t["config"]})
    head = ["", "trial", *names, "success", "pos err mm", "p95 mm", "return", "status"]
    rows = [head]
    best = (result.get("best") or {}).get("trial_id")
    for t in trials:
        h = t.get("held_out", {})
        cells = [format(h[k], spec) if k in h else "" for k, spec in _TABLE_METRICS]
        status = t["status"] if t["status"] == "done" else t.get("error", "error")
        mark = "*" if t["trial_id"] == best else ""
        rows.append([mark, t["trial_id"], *(_short(t["config"].get(n)) for n in names), *cells, status])
    widths = [max(len(r[i]) for r in rows) for i in range(len(head))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in rows)


def _short(value: Any) -> str:
    return format(value, ".4g") if isinstance(value, float) else str(value)


# --------------------------------------------------------------------------- CLI


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m skills.sweep", description=__doc__.split("\n\n")[0])
    ap.add_argument("config", help="the sweep's YAML file, or the name of a shipped one (smoke)")
    ap.add_argument(
        "--address",
        default=None,
        help="a running Ray cluster: auto (the one this node is in) or HOST:PORT (default: start a local Ray)",
    )
    ap.add_argument("--out", type=Path, default=None, help="the sweep's folder (default runs/sweeps/<name>); resumes")
    ap.add_argument("--json", type=Path, default=None, help="write the trials and the best one here")
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point; returns the exit status."""
    args = _parser().parse_args(argv)
    try:
        path = resolve_config(args.config)
        sweep = load_sweep(path)
        out = args.out if args.out is not None else Path("runs") / "sweeps" / sweep.name
        print(f"sweep {sweep.name}: {sweep.trials} trials, output in {out}", file=sys.stderr)
        result = run_sweep(sweep, out, address=args.address, source=str(path))
    except TampError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(results_table(result))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2) + "\n")
    failed = [t for t in result["trials"] if t["status"] != "done"]
    if failed:
        print(
            f"error: {len(failed)} of {len(result['trials'])} trials failed: {failed[0].get('error')}", file=sys.stderr
        )
        return 1
    print(f"best: {result['best']['trial_id']} ({result['best']['dir']})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
