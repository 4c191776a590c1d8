"""The README table of placing controller x uncertainty x block, from the evaluation JSONs.

    for each ctrl in td3 scripted guarded, preset in none cell cell_camera, block in rect sl:
        python -m skills.evaluate_place --policy CTRL --block BLOCK --uncertainty PRESET \\
            --episodes 1000 --seed 1000000 --json benchmarks/results/place_CTRL_PRESET_BLOCK.json
    and the guarded_kalman rows: --policy guarded --estimator kalman (place_guarded_kalman_PRESET_BLOCK.json)
    python benchmarks/place_uncertainty_table.py          # prints the markdown table

Columns: held-out episodes, success rate, the rate without the peak-force
limit (the pose criteria only: within 5 mm and 3 deg, base moved < 2 mm;
from the per-episode lists, so "released" is not checked), placing error
mean / p95 (mm), base block moved mean (mm), peak normal force on the base
block and table mean / p95 (N); and, for every controller but ``guarded``,
the paired comparison with ``guarded`` on the same held-out seeds
(``benchmarks/place_compare.py``): the difference of success rates with its
95 % bootstrap interval and McNemar's exact p, and the change of the mean
error.  Missing files are skipped.
"""

from __future__ import annotations

import functools
import importlib.util
import json
import sys
from pathlib import Path
from typing import Any

RESULTS = Path(__file__).resolve().parent / "results"
CONTROLLERS = ("td3", "td3_over_scripted", "scripted", "guarded", "guarded_kalman")
"""Rows, in this order: the shipped TD3 policy (the residual over ``guarded``, trained under ``cell``),
the one shipped before it (the residual over ``scripted``, gated, trained under ``none``; its files
``place_td3_over_scripted_*``, kept from 2026-12-24), then the two hand-written controllers, and
``guarded`` reading the filtered positions (``--estimator kalman``, :mod:`skills.placing.estimate`;
files ``place_guarded_kalman_*``)."""


@functools.cache
def _compare() -> Any:
    """``benchmarks/place_compare.py``'s ``compare`` (a script beside this one, not a package), loaded once."""
    spec = importlib.util.spec_from_file_location("place_compare", Path(__file__).resolve().parent / "place_compare.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.compare


def versus_guarded(d: dict[str, Any], guarded: dict[str, Any] | None, *, bootstrap: int = 10_000) -> str:
    """The table cell comparing evaluation ``d`` with ``guarded``'s on their common seeds ("–" without one)."""
    if guarded is None or d is guarded:
        return "–"
    r = _compare()(guarded, d, bootstrap=bootstrap)
    lo, hi = (100 * x for x in r["success_diff_ci95"])
    change = r["pos_err_change"]
    err = f", error {100 * change:+.0f} %" if change is not None else ""
    return (
        f"{100 * r['success_diff']:+.1f} pts [{lo:+.1f}, {hi:+.1f}], p = {r['p_mcnemar']:.2g}{err}"
        f" ({r['episodes']} paired)"
    )


def table(results: Path = RESULTS) -> str:
    """The markdown table of every ``place_<ctrl>_<preset>_<block>.json`` in ``results``."""
    lines = [
        (
            "| controller | uncertainty | block | episodes | success | pose only | error mean / p95 (mm) "
            "| base moved mean (mm) | peak force mean / p95 (N) | vs. `guarded`: success, 95 % interval, McNemar |"
        ),
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for ctrl in CONTROLLERS:
        for preset in ("none", "cell", "cell_camera"):
            for block in ("rect", "sl"):
                path = results / f"place_{ctrl}_{preset}_{block}.json"
                if not path.is_file():
                    continue
                d = json.loads(path.read_text())
                gpath = results / f"place_guarded_{preset}_{block}.json"
                g = d if ctrl == "guarded" else (json.loads(gpath.read_text()) if gpath.is_file() else None)
                c = d["success_criteria"]
                pose_ok = [
                    pe < c["pos_err_mm"] and re < c["rot_err_deg"] and bd < c["base_disp_mm"]
                    for pe, re, bd in zip(d["pos_errs_mm"], d["rot_errs_deg"], d["base_disps_mm"], strict=False)
                ]
                lines.append(
                    f"| {ctrl} | {preset} | {block} | {d['episodes']} | {100 * d['success_rate']:.1f} % "
                    f"| {100 * sum(pose_ok) / len(pose_ok):.1f} % "
                    f"| {d['mean_pos_err_mm']:.2f} / {d['p95_pos_err_mm']:.2f} | {d['mean_base_disp_mm']:.2f} "
                    f"| {d['peak_force_n_mean']:.1f} / {d['peak_force_n_p95']:.1f} | {versus_guarded(d, g)} |"
                )
    return "\n".join(lines)


if __name__ == "__main__":
    print(table(Path(sys.argv[1]) if len(sys.argv) > 1 else RESULTS))
