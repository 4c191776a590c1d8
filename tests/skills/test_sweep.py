"""Sweeps on Ray Tune: the config is checked before anything runs, and the smoke sweep runs and resumes.

The smoke sweep (``skills/sweeps/smoke.yaml``: 2 trials of 300 steps) runs on
a local Ray; it is skipped where Ray is not installed (``pip install
'.[scale]'``) unless ``TAMP_REQUIRE_RAY`` is set, as in CI, where it fails.
"""

from __future__ import annotations

import json
import os
import textwrap

import pytest

from skills.placing.sweep import SweepError, load_sweep, main, resolve_config, run_sweep

# One local Ray at a time: under pytest-xdist these run on one worker.
pytestmark = pytest.mark.xdist_group("ray")


def _write(tmp_path, text: str):
    path = tmp_path / "s.yaml"
    path.write_text(textwrap.dedent(text))
    return path


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("trian: {steps: 10}\n", "unknown key 'trian' (did you mean 'train'?)"),
        ("grid: {sead: [0, 1]}\n", "grid.sead: unknown parameter 'sead' (did you mean 'seed'?)"),
        ("grid: {seed: 3}\n", "grid.seed must be a non-empty list of values"),
        ("search: {learning_rate: {loguniform: [0, 1.0e-3]}}\n", "learning_rate.loguniform: need 0 < low < high"),
        ("search: {learning_rate: {normal: [0, 1]}}\n", "search.learning_rate must be one of"),
        ("grid: {uncertainty: [none, cel]}\n", "unknown uncertainty preset 'cel'"),
        ("train: {steps: 0}\n", "steps must be a positive integer, got 0"),
        ("train: {seed: 1}\ngrid: {seed: [0, 1]}\n", "'seed' is set in more than one of train, grid and search"),
        ("metric: speed\n", "unknown metric 'speed'"),
        ("evaluate: {episodes: 0}\n", "evaluate.episodes must be a positive integer, got 0"),
        ("grid: [1, 2\n", "s.yaml:2: not valid YAML"),
    ],
)
def test_a_bad_config_is_one_line_naming_the_file_and_field(tmp_path, capsys, text, message):
    path = _write(tmp_path, text)
    with pytest.raises(SweepError, match="s.yaml") as info:
        load_sweep(path)
    assert message in str(info.value)
    out = tmp_path / "out"
    assert main([str(path), "--out", str(out), "--json", str(tmp_path / "r.json")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("error: ") and message in err[-1] and len(err) == 1
    assert not out.exists() and not (tmp_path / "r.json").exists()  # nothing half-written


def test_parameters_go_to_the_train_config_or_the_env():
    sweep = load_sweep(resolve_config("smoke"))
    assert sweep.trials == 2 and sweep.grid_points() == [{"seed": 0}, {"seed": 1}]
    tc = sweep.train_config({"seed": 1, "uncertainty": "cell", "learning_rate": 1e-3})
    assert tc.seed == 1 and tc.learning_rate == 1e-3 and tc.steps == 300 and tc.net_arch == (32, 32)
    assert tc.env_kwargs["uncertainty"] == "cell" and tc.env_kwargs["residual"] is True  # the defaults stay
    assert "residual_gate" not in sweep.train_config({"residual": False}).env_kwargs


def test_an_unknown_config_name_lists_the_shipped_ones(capsys):
    assert main(["no_such_sweep"]) == 2
    assert "shipped one: smoke" in capsys.readouterr().err


def test_smoke_sweep_runs_on_a_local_ray_and_resumes(tmp_path, capsys):
    if os.environ.get("TAMP_REQUIRE_RAY"):
        import ray
    else:
        ray = pytest.importorskip("ray", reason="Ray is optional: pip install '.[scale]'")
    from tamp.parallel import init_ray

    out, js = tmp_path / "sweep", tmp_path / "sweep.json"
    started = init_ray()  # one local Ray for both runs (its start is most of this test's time)
    try:
        assert main(["smoke", "--out", str(out), "--json", str(js)]) == 0
        res = json.loads(js.read_text())
        assert [t["config"] for t in res["trials"]] == [{"seed": 0}, {"seed": 1}]
        for t in res["trials"]:
            held = t["held_out"]
            assert t["status"] == "done" and held["episodes"] == 3 and held["seeds"] == [1_000_000, 1_000_002]
            assert held["train_steps"] == 300 and t["train_config"]["seed"] == t["config"]["seed"]
            assert 0.0 <= held["success_rate"] <= 1.0 and held["mean_pos_err_mm"] > 0.0
        best = res["best"]
        assert best["trial_id"] in {t["trial_id"] for t in res["trials"]}
        assert (out / "best" / "place_rect.zip").is_file() and (out / "best" / "place_rect.env.json").is_file()
        table = capsys.readouterr().out
        assert f"*  {best['trial_id']}" in table
        assert (out / "results.csv").read_text().count("\n") == 3  # header + 2 trials
        # Run again: the finished trials are kept, not trained again.
        policy = out / "trials" / best["trial_id"] / "place_rect.zip"
        mtime = policy.stat().st_mtime_ns
        again = run_sweep(load_sweep(resolve_config("smoke")), out)
        assert policy.stat().st_mtime_ns == mtime
        assert [t["held_out"] for t in again["trials"]] == [t["held_out"] for t in res["trials"]]
        # Another config in the same folder is refused.
        other = _write(tmp_path, "name: smoke\ntrain: {steps: 200}\ngrid: {seed: [0]}\n")
        assert main([str(other), "--out", str(out)]) == 2
        assert "holds a sweep of another config" in capsys.readouterr().err
    finally:
        if started:
            ray.shutdown()
