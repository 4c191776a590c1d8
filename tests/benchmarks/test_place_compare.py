"""benchmarks/place_compare.py: the paired comparison of two placing evaluations."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

_spec = importlib.util.spec_from_file_location(
    "place_compare", Path(__file__).resolve().parents[2] / "benchmarks" / "place_compare.py"
)
assert _spec is not None and _spec.loader is not None
place_compare = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(place_compare)


def _eval(policy: str, successes: list[bool], errs: list[float], first: int = 1_000_000) -> dict:
    return {"policy": policy, "block": "sl", "uncertainty": "cell", "seeds": [first, first + len(successes) - 1],
            "successes": successes, "pos_errs_mm": errs}  # fmt: skip


def test_a_clear_gain_is_significant_and_counted_on_paired_seeds() -> None:
    a = _eval("guarded", [True] * 150 + [False] * 50, [1.0] * 200)
    b = _eval("td3", [True] * 195 + [False] * 5, [0.5] * 200)
    r = place_compare.compare(a, b, bootstrap=2000)
    assert r["success_diff"] == pytest.approx(0.225)
    assert r["only_b_placed"] == 45 and r["only_a_placed"] == 0
    assert r["p_mcnemar"] < 1e-10 and r["success_diff_significant"]
    assert r["success_diff_ci95"][0] > 0.15
    assert r["pos_err_diff_mm"] == pytest.approx(-0.5) and r["pos_err_change"] == pytest.approx(-0.5)


def test_no_difference_is_not_significant_and_only_common_seeds_count() -> None:
    flips = [i % 10 != 0 for i in range(300)]
    a = _eval("guarded", flips, [1.0 + 0.01 * (i % 7) for i in range(300)])
    b = _eval("td3", flips[100:] + flips[:100], [1.0 + 0.01 * (i % 5) for i in range(300)], first=1_000_100)
    r = place_compare.compare(a, b, bootstrap=2000)
    assert r["episodes"] == 200 and r["seeds"] == [1_000_100, 1_000_299]
    assert not r["success_diff_significant"] and r["p_mcnemar"] > 0.05


def test_the_cli_refuses_evaluations_without_common_seeds(tmp_path, capsys) -> None:
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.write_text(json.dumps(_eval("guarded", [True] * 5, [1.0] * 5)))
    b.write_text(json.dumps(_eval("td3", [True] * 5, [1.0] * 5, first=2_000_000)))
    assert place_compare.main([str(a), str(b)]) == 2
    assert capsys.readouterr().err.strip() == "error: the two evaluations share no held-out seed"
