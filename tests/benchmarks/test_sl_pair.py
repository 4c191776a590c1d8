"""benchmarks/sl_pair.py: the first blocks of sl_tower built seed by seed through python -m tamp.build."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

_spec = importlib.util.spec_from_file_location(
    "sl_pair", Path(__file__).resolve().parents[2] / "benchmarks" / "sl_pair.py"
)
assert _spec is not None and _spec.loader is not None
sl_pair = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(sl_pair)


def test_one_block_in_the_exact_cell_builds_and_is_counted(tmp_path, capsys) -> None:
    out = tmp_path / "r.json"
    args = ["--uncertainty", "none", "--seeds", "3", "3", "--blocks", "1", "--place-policy", "scripted",
            "--place-estimator", "none", "--json", str(out)]  # fmt: skip
    assert sl_pair.main(args) == 0
    r = json.loads(out.read_text())
    assert r["builds"] == 1 and r["succeeded"] == 1 and r["collapsed"] == 0
    assert r["runs"] == [{"seed": 3, "exit_status": 0, "success": True, "collapsed": False, "message": ""}]


def test_a_block_count_beyond_the_tower_is_one_line_and_exit_2(capsys) -> None:
    assert sl_pair.main(["--blocks", "8"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["error: --blocks must be 1 to 7, got 8"]


def test_a_malformed_override_is_one_line_and_exit_2(capsys) -> None:
    for arg, words in (("mass_scale", "give FIELD=VALUE"), ("mass_scale=[1,", "not JSON"), ("bogus=1", "bogus")):
        assert sl_pair.main(["--set", arg]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error:") and words in err[0], err


def test_an_override_is_what_the_build_sees_and_only_for_the_run(tmp_path, monkeypatch) -> None:
    seen = []

    def fake_build(args):  # stands in for python -m tamp.build: records the preset it would read
        seen.append(sl_pair.cell_models.Uncertainty.parse("cell").mass_scale)
        report = args[args.index("--report") + 1]
        Path(report).write_text(json.dumps({"success": True, "collapsed": False, "message": ""}))
        return 0

    monkeypatch.setattr(sl_pair, "build_main", fake_build)
    kept = sl_pair.cell_models.PRESETS["cell"]
    out = tmp_path / "r.json"
    assert sl_pair.main(["--seeds", "0", "1", "--set", "mass_scale=[1,1]", "--json", str(out)]) == 0
    assert seen == [(1.0, 1.0), (1.0, 1.0)]
    assert json.loads(out.read_text())["overrides"] == {"mass_scale": [1, 1]}
    assert sl_pair.cell_models.PRESETS["cell"] is kept and kept.mass_scale == (0.5, 2.0)
