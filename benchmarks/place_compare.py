"""Compare two placing evaluations on the same held-out episodes; prints JSON.

    python benchmarks/place_compare.py A.json B.json [--bootstrap 10000] [--seed 0]

``A.json`` and ``B.json`` are ``python -m skills.evaluate_place ... --json`` outputs over the same
seeds (the episodes are paired by seed; only the seeds both hold are compared).  Reported, for
B minus A:

- ``success_diff``: the difference of success rates, with a 95 % paired bootstrap interval
  (episodes resampled with replacement, ``--bootstrap`` times) and McNemar's exact test on the
  discordant pairs (``p_mcnemar``, two-sided; the episodes only one of the two placed);
- ``pos_err_diff_mm``: the difference of mean placing errors, with its paired bootstrap interval,
  and the relative change ``pos_err_change`` (B / A - 1).

A difference is called significant at the 5 % level when its interval excludes 0.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from scipy.stats import binomtest


def _paired(a: dict[str, Any], b: dict[str, Any]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, list[int]]:
    def by_seed(d: dict[str, Any]) -> dict[int, tuple[bool, float]]:
        lo, hi = d["seeds"]
        seeds = range(int(lo), int(hi) + 1)
        if len(d["successes"]) != len(seeds):
            raise ValueError("an evaluation's per-episode lists do not match its seed range")
        return {s: (bool(ok), float(e)) for s, ok, e in zip(seeds, d["successes"], d["pos_errs_mm"], strict=True)}

    sa, sb = by_seed(a), by_seed(b)
    common = sorted(set(sa) & set(sb))
    if not common:
        raise ValueError("the two evaluations share no held-out seed")
    return (
        np.array([sa[s][0] for s in common]),
        np.array([sb[s][0] for s in common]),
        np.array([sa[s][1] for s in common]),
        np.array([sb[s][1] for s in common]),
        common,
    )


def compare(a: dict[str, Any], b: dict[str, Any], *, bootstrap: int = 10_000, seed: int = 0) -> dict[str, Any]:
    """B minus A on their common seeds (see the module docstring)."""
    ok_a, ok_b, err_a, err_b, common = _paired(a, b)
    n = len(common)
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, n, size=(bootstrap, n))
    d_succ = ok_b[idx].mean(axis=1) - ok_a[idx].mean(axis=1)
    d_err = err_b[idx].mean(axis=1) - err_a[idx].mean(axis=1)
    only_b, only_a = int(np.sum(ok_b & ~ok_a)), int(np.sum(ok_a & ~ok_b))
    p = binomtest(only_b, only_b + only_a, 0.5).pvalue if only_a + only_b else 1.0
    succ_ci = [float(np.percentile(d_succ, 2.5)), float(np.percentile(d_succ, 97.5))]
    err_ci = [float(np.percentile(d_err, 2.5)), float(np.percentile(d_err, 97.5))]
    return {
        "a": a.get("policy"),
        "b": b.get("policy"),
        "block": b.get("block"),
        "uncertainty": b.get("uncertainty"),
        "episodes": n,
        "seeds": [common[0], common[-1]],
        "success_a": float(ok_a.mean()),
        "success_b": float(ok_b.mean()),
        "success_diff": float(ok_b.mean() - ok_a.mean()),
        "success_diff_ci95": succ_ci,
        "only_a_placed": only_a,
        "only_b_placed": only_b,
        "p_mcnemar": float(p),
        "success_diff_significant": bool(succ_ci[0] > 0 or succ_ci[1] < 0),
        "pos_err_mm_a": float(err_a.mean()),
        "pos_err_mm_b": float(err_b.mean()),
        "pos_err_diff_mm": float(err_b.mean() - err_a.mean()),
        "pos_err_diff_mm_ci95": err_ci,
        "pos_err_change": float(err_b.mean() / err_a.mean() - 1.0) if err_a.mean() > 0 else None,
        "pos_err_diff_significant": bool(err_ci[0] > 0 or err_ci[1] < 0),
        "bootstrap": bootstrap,
    }


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("a", type=Path, help="the reference evaluation (JSON)")
    ap.add_argument("b", type=Path, help="the evaluation compared with it (JSON)")
    ap.add_argument("--bootstrap", type=int, default=10_000, help="bootstrap resamples")
    ap.add_argument("--seed", type=int, default=0, help="bootstrap seed")
    args = ap.parse_args(argv)
    try:
        a, b = (json.loads(p.read_text()) for p in (args.a, args.b))
        out = compare(a, b, bootstrap=args.bootstrap, seed=args.seed)
    except (OSError, ValueError, KeyError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
