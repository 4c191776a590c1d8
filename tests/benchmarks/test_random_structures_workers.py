"""Batch builds: ``benchmarks/random_structures.py --workers 2`` gives the serial run's records.

Two one-block random structures, generated, planned and built in simulation,
once in this process and once on two local Ray workers; every field but the
timings must agree.  Skipped without Ray (``pip install '.[scale]'``) unless
``TAMP_REQUIRE_RAY`` is set, as in CI.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.xdist_group("ray")  # one local Ray at a time

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "random_structures.py"
TIMINGS = {"generate_s", "order_s", "build_wall_s"}


def _run(*args: str) -> subprocess.CompletedProcess:
    """The script as a user runs it (its functions travel to the workers by value, as from ``__main__``)."""
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True, timeout=240)


def _records(path: Path) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in TIMINGS} for r in json.loads(path.read_text())["structures"]]


def test_bad_worker_count_is_one_line_exit_2(tmp_path):
    out = _run("--n", "1", "--workers", "0", "--json", str(tmp_path / "x.json"))
    assert out.returncode == 2
    assert out.stderr.strip().splitlines()[-1].endswith("--workers must be at least 1, got 0")
    assert not (tmp_path / "x.json").exists()


def test_two_workers_build_what_the_serial_run_builds(tmp_path):
    if os.environ.get("TAMP_REQUIRE_RAY"):
        import ray  # noqa: F401  # CI: fail, not skip, when the extra is missing
    else:
        pytest.importorskip("ray", reason="Ray is optional: pip install '.[scale]'")
    args = ["--n", "2", "--seed", "1", "--max-blocks", "1", "--build"]
    for name, extra in (("serial", []), ("parallel", ["--workers", "2"])):
        out = _run(*args, *extra, "--json", str(tmp_path / f"{name}.json"))
        assert out.returncode == 0, out.stderr[-2000:]
    serial, parallel = _records(tmp_path / "serial.json"), _records(tmp_path / "parallel.json")
    assert [r["seed"] for r in parallel] == [1, 2]
    assert all(r["built"] for r in serial) and all(r["blocks"] for r in serial)
    assert parallel == serial
    assert json.loads((tmp_path / "parallel.json").read_text())["workers"] == 2
