"""The command line: python -m tamp.build SPEC --plan-only."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tamp.build import main, resolve_spec, shipped_specs
from tamp.errors import SpecError
from tests.tamp.conftest import SHIPPED, shipped_path

ROOT = Path(__file__).resolve().parents[2]


def _run(*args: str, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "tamp.build", *args],
        check=False,
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )


def test_plan_only_in_a_fresh_process(tmp_path):
    r = _run("specs/rect_stack_2.yaml", "--plan-only", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    assert "1. base" in r.stdout and "2. top" in r.stdout
    for name in ("plan.json", "graph.dot", "graph.png"):
        assert (tmp_path / name).stat().st_size > 0
    report = json.loads((tmp_path / "plan.json").read_text())
    assert report["order"] == ["base", "top"]
    assert report["steps"][1]["skills"] == ["grasp", "transport", "place"]
    assert all(step["prefix_stable"] for step in report["steps"])


def test_error_in_a_fresh_process_is_one_line_and_status_2(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("blocks:\n  - {id: a, type: rct, position: [0, 0, 0.025]}\n")
    r = _run(str(bad), "--plan-only", "--out", str(tmp_path))
    assert r.returncode == 2
    assert r.stderr.strip().splitlines()[-1].startswith(f"error: {bad}:2: ")
    assert [line for line in r.stderr.splitlines() if line.startswith("error:")] and "Traceback" not in r.stderr
    assert "did you mean 'rect'" in r.stderr


def test_help_documents_every_flag():
    r = _run("--help")
    assert r.returncode == 0
    for flag in ("SPEC", "--plan-only", "--backend", "{sim,ur10}", "--out", "--settle-s", "--quiet", "--debug"):
        assert flag in r.stdout, flag
    parser_flags = {"--plan-only", "--backend", "--out", "--settle-s", "--quiet", "--debug", "--help"}
    assert parser_flags <= set(r.stdout.replace(",", " ").split())


def test_default_spec_is_the_sl_tower(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["--plan-only"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("sl_tower (")
    assert (tmp_path / "out" / "sl_tower" / "plan.json").is_file()


@pytest.mark.parametrize("arg", ["rect_stack_2", "rect_stack_2.yaml"])
def test_bare_names_resolve_to_shipped_specs(arg, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert resolve_spec(arg) == shipped_path("rect_stack_2.yaml")


def test_a_local_file_wins_over_a_shipped_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "rect_stack_2.yaml").write_text("blocks:\n  - {id: solo, type: rect, position: [0, 0, 0.025]}\n")
    assert resolve_spec("rect_stack_2.yaml") == Path("rect_stack_2.yaml")


def test_shipped_specs_are_package_data():
    assert sorted(shipped_specs()) == SHIPPED


def test_unknown_spec_suggests_a_shipped_one(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["sl_towr", "--plan-only"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: sl_towr: no such spec file (did you mean 'sl_tower.yaml'?)")
    assert err.count("\n") == 1


def test_ur10_build_with_no_robot_fails_in_one_line_after_planning(capsys, tmp_path):
    import time

    t0 = time.perf_counter()
    code = main(["rect_stack_2", "--backend", "ur10", "--host", "127.0.0.251", "--out", str(tmp_path), "--yes"])
    assert code == 2
    assert time.perf_counter() - t0 < 10.0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:") and "127.0.0.251" in err[0]
    assert (tmp_path / "plan.json").is_file()  # the plan was made before connecting


def test_quiet_prints_only_the_order(capsys, tmp_path):
    assert main(["rect_cantilever", "--plan-only", "-q", "--out", str(tmp_path)]) == 0
    assert capsys.readouterr().out.split() == ["pier", "arm", "weight", "tip"]


def test_debug_shows_the_exception(tmp_path):
    with pytest.raises(SpecError):
        main([str(tmp_path / "missing.yaml"), "--plan-only", "--debug"])


def test_bad_settle_time_is_an_error(capsys, tmp_path):
    assert main(["rect_stack_2", "--plan-only", "--settle-s", "0", "--out", str(tmp_path)]) == 2
    assert "error: --settle-s must be positive" in capsys.readouterr().err


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_specs_plan_in_seconds(name, planned):
    assert planned[name].timings["total_s"] < 20.0
