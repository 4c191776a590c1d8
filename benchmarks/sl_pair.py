"""Probe: the first interlocked placement of an SL column, built over many seeds; JSON.

    python benchmarks/sl_pair.py --uncertainty cell --seeds 0 47 --place-policy guarded --place-estimator kalman

Builds the first ``--blocks`` (default 2) blocks of ``specs/sl_tower.yaml`` with ``python -m tamp.build``
(the simulator, the same options a user would give) once per seed, and reports per seed whether the
build succeeded, whether it collapsed and the build's message, then the counts.  The second block of
that tower is turned 180 degrees and one cube higher than the first, interlocked with it; it is the
placement every SL column of ``sl_tower`` and ``mixed_field`` starts with: in the placing env, the
hooked target (``targets="hooked"``, :data:`skills.placing.targets.SL_COLUMN_HOOK`), which none of its
resting targets is (the upper block's centre of mass is not over the lower block alone).
``--set FIELD=VALUE`` (repeatable) changes one field of the preset for this run, as
:mod:`benchmarks.place_error_budget` does for the placing env (``--set mass_scale=[1,1]``: the blocks
keep their masses; ``--set mass_spread=0``: they are alike); the build reads the preset by name, so the
probe swaps it in this process only.  The reports go to a temporary folder.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
import tempfile
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from skills.placing import uncertainty as cell_models  # noqa: E402
from skills.placing.config import ESTIMATORS  # noqa: E402
from tamp.build import main as build_main  # noqa: E402


def _overrides(items: list[str]) -> dict[str, object]:
    """``FIELD=VALUE`` pairs (VALUE in JSON) as a dict; ValueError naming a malformed one."""
    out: dict[str, object] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ValueError(f"--set {item!r}: give FIELD=VALUE, e.g. mass_scale=[1,1]")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            raise ValueError(f"--set {item!r}: the value is not JSON, e.g. mass_scale=[1,1]") from None
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--uncertainty", choices=cell_models.PRESETS, default="cell")
    ap.add_argument("--seeds", type=int, nargs=2, default=(0, 23), metavar=("FIRST", "LAST"))
    ap.add_argument("--blocks", type=int, default=2, help="how many blocks of sl_tower, from the bottom")
    ap.add_argument("--place-policy", default="guarded")
    ap.add_argument("--place-estimator", choices=ESTIMATORS, default="kalman")
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="change one field of the preset for this run (VALUE in JSON), e.g. mass_scale=[1,1]",
    )
    ap.add_argument("--json", type=Path, help="also write the result here")
    a = ap.parse_args(argv)
    try:
        overrides = _overrides(a.set)
        model = cell_models.Uncertainty.parse({"preset": a.uncertainty, **overrides}) if overrides else None
    except (ValueError, TypeError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    tower = yaml.safe_load((ROOT / "specs" / "sl_tower.yaml").read_text())
    if not 1 <= a.blocks <= len(tower["blocks"]):
        print(f"error: --blocks must be 1 to {len(tower['blocks'])}, got {a.blocks}", file=sys.stderr)
        return 2
    rows = []
    kept = cell_models.PRESETS[a.uncertainty]
    if model is not None:
        cell_models.PRESETS[a.uncertainty] = model
    try:
        rows = _build_all(a, tower)
    finally:
        cell_models.PRESETS[a.uncertainty] = kept
    out = {
        "benchmark": "sl_pair", "blocks": a.blocks, "uncertainty": a.uncertainty, "overrides": overrides,
        "place_policy": a.place_policy, "place_estimator": a.place_estimator, "seeds": list(a.seeds),
        "builds": len(rows), "succeeded": sum(r["success"] for r in rows),
        "collapsed": sum(r["collapsed"] for r in rows), "runs": rows,
    }  # fmt: skip
    text = json.dumps(out, indent=2)
    print(text)
    if a.json is not None:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(text + "\n")
    return 0


def _build_all(a: argparse.Namespace, tower: dict) -> list[dict]:
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        spec = Path(tmp) / f"sl_tower_first_{a.blocks}.yaml"
        spec.write_text(yaml.safe_dump({"name": spec.stem, "blocks": tower["blocks"][: a.blocks]}))
        for seed in range(a.seeds[0], a.seeds[1] + 1):
            report = Path(tmp) / f"report_{seed}.json"
            args = [str(spec), "--backend", "sim", "--uncertainty", a.uncertainty, "--seed", str(seed),
                    "--place-policy", a.place_policy, "--place-estimator", a.place_estimator, "--no-progress",
                    "--report", str(report), "--force"]  # fmt: skip
            with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
                status = build_main(args)
            r = json.loads(report.read_text())
            rows.append({"seed": seed, "exit_status": status, "success": r["success"], "collapsed": r["collapsed"],
                         "message": r["message"]})  # fmt: skip
    return rows


if __name__ == "__main__":
    sys.exit(main())
