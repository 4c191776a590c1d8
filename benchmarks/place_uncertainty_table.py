"""The README table of placing controller x uncertainty x block, from the evaluation JSONs.

    for each ctrl in scripted guarded, preset in none cell cell_camera, block in rect sl:
        python -m skills.evaluate_place --policy CTRL --block BLOCK --uncertainty PRESET \\
            --episodes 1000 --seed 1000000 --json benchmarks/results/place_CTRL_PRESET_BLOCK.json
    python benchmarks/place_uncertainty_table.py          # prints the markdown table

Columns: held-out episodes, success rate, the rate without the peak-force
limit (the pose criteria only: within 5 mm and 3 deg, base moved < 2 mm;
from the per-episode lists, so "released" is not checked), placing error
mean / p95 (mm), base block moved mean (mm), peak normal force on the base
block and table mean / p95 (N).  Missing files are skipped.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"


def table(results: Path = RESULTS) -> str:
    """The markdown table of every ``place_<ctrl>_<preset>_<block>.json`` in ``results``."""
    lines = [
        (
            "| controller | uncertainty | block | episodes | success | pose only | error mean / p95 (mm) "
            "| base moved mean (mm) | peak force mean / p95 (N) |"
        ),
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for ctrl in ("scripted", "guarded"):
        for preset in ("none", "cell", "cell_camera"):
            for block in ("rect", "sl"):
                path = results / f"place_{ctrl}_{preset}_{block}.json"
                if not path.is_file():
                    continue
                d = json.loads(path.read_text())
                c = d["success_criteria"]
                pose_ok = [
                    pe < c["pos_err_mm"] and re < c["rot_err_deg"] and bd < c["base_disp_mm"]
                    for pe, re, bd in zip(d["pos_errs_mm"], d["rot_errs_deg"], d["base_disps_mm"], strict=False)
                ]
                lines.append(
                    f"| {ctrl} | {preset} | {block} | {d['episodes']} | {100 * d['success_rate']:.1f} % "
                    f"| {100 * sum(pose_ok) / len(pose_ok):.1f} % "
                    f"| {d['mean_pos_err_mm']:.2f} / {d['p95_pos_err_mm']:.2f} | {d['mean_base_disp_mm']:.2f} "
                    f"| {d['peak_force_n_mean']:.1f} / {d['peak_force_n_p95']:.1f} |"
                )
    return "\n".join(lines)


if __name__ == "__main__":
    print(table(Path(sys.argv[1]) if len(sys.argv) > 1 else RESULTS))
