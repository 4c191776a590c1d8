"""benchmarks/place_release_oracle.py: the guarded controller told to let go at other times, with hindsight."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

_spec = importlib.util.spec_from_file_location(
    "place_release_oracle", Path(__file__).resolve().parents[2] / "benchmarks" / "place_release_oracle.py"
)
assert _spec is not None and _spec.loader is not None
probe = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(probe)


def test_an_early_release_is_tried_and_the_oracle_keeps_the_better_outcome(capsys) -> None:
    # Hooked SL under cell, seed 1001002: the controller lets go late in its guarded descent and places the
    # block; told to let go from step 20 on, it lets go as that descent begins, and the block does not land.
    assert probe.main(["--episodes", "1", "--seed", "1001002", "--from", "20", "--every", "100"]) == 0
    out = json.loads(capsys.readouterr().out)
    (row,) = out["per_episode"]
    assert out["release_times"] == [20] and row["seed"] == 1001002
    assert row["placed"] and row["latched"] > 30 and row["placed_at"] == []
    assert out["success_rate"] == out["oracle_success_rate"] == 1.0
    assert out["fixed_time_success_rate"] == {"20": 0.0} and out["placed_by_another_time"] == 0
    assert 0.5 < row["friction"] < 1.5


def test_bad_arguments_are_one_line_and_exit_2(capsys) -> None:
    assert probe.main(["--block", "rect", "--targets", "hooked"]) == 2
    assert probe.main(["--from", "70"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(line.startswith("error: ") for line in err), err
