"""benchmarks/place_uncertainty_table.py: the README's controller x preset x block table."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

_spec = importlib.util.spec_from_file_location(
    "place_uncertainty_table", Path(__file__).resolve().parents[2] / "benchmarks" / "place_uncertainty_table.py"
)
assert _spec is not None and _spec.loader is not None
table_mod = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(table_mod)


def _eval(policy: str, ok: list[bool], errs: list[float]) -> dict:
    n = len(ok)
    return {
        "policy": policy, "block": "sl", "uncertainty": "cell", "episodes": n, "seeds": [1_000_000, 1_000_000 + n - 1],
        "successes": ok, "pos_errs_mm": errs, "rot_errs_deg": [0.1] * n, "base_disps_mm": [0.1] * n,
        "success_rate": sum(ok) / n, "mean_pos_err_mm": sum(errs) / n, "p95_pos_err_mm": max(errs),
        "mean_base_disp_mm": 0.1, "peak_force_n_mean": 10.0, "peak_force_n_p95": 20.0,
        "success_criteria": {"pos_err_mm": 5.0, "rot_err_deg": 3.0, "base_disp_mm": 2.0},
    }  # fmt: skip


def test_rows_compare_each_controller_with_guarded_on_paired_seeds(tmp_path: Path) -> None:
    (tmp_path / "place_guarded_cell_sl.json").write_text(
        json.dumps(_eval("guarded", [True] * 90 + [False] * 10, [1.0] * 100))
    )
    (tmp_path / "place_td3_cell_sl.json").write_text(json.dumps(_eval("td3", [True] * 60 + [False] * 40, [2.0] * 100)))
    (tmp_path / "place_td3_none_sl.json").write_text(json.dumps(_eval("td3", [True] * 100, [0.2] * 100)))
    rows = table_mod.table(tmp_path).splitlines()
    assert len(rows) == 2 + 3  # header, rule, td3 none and cell, guarded cell
    td3_cell = next(r for r in rows if r.startswith("| td3 | cell | sl"))
    assert "-30.0 pts" in td3_cell and "error +100 %" in td3_cell and "(100 paired)" in td3_cell
    assert next(r for r in rows if r.startswith("| td3 | none")).rstrip().endswith("| – |")  # no guarded run to pair
    assert next(r for r in rows if r.startswith("| guarded")).rstrip().endswith("| – |")
    assert rows.index(td3_cell) < rows.index(next(r for r in rows if r.startswith("| guarded")))
