"""benchmarks/place_guarded_options.py: guarded-controller option sets on the same episodes."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

_spec = importlib.util.spec_from_file_location(
    "place_guarded_options", Path(__file__).resolve().parents[2] / "benchmarks" / "place_guarded_options.py"
)
assert _spec is not None and _spec.loader is not None
probe = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(probe)

CRITERIA = {"pos_err_mm": 5.0, "rot_err_deg": 3.0, "base_disp_mm": 2.0, "peak_force_n": 30.0}


def test_each_failure_is_counted_under_its_reasons_and_the_rest_as_not_released() -> None:
    r = {
        "successes": [True, True, False, False, False, False],
        "pos_errs_mm": [0.5, 1.5, 9.0, 0.4, 0.3, 0.6],
        "rot_errs_deg": [0.1, 0.1, 4.0, 0.1, 0.1, 0.1],
        "base_disps_mm": [0.2, 1.2, 0.1, 2.5, 0.1, 0.3],
        "peak_forces_n": [10.0, 12.0, 11.0, 9.0, 35.0, 8.0],
        "success_criteria": CRITERIA,
        "mean_episode_steps": 44.0,
    }
    s = probe.summary(r)
    assert s["success_rate"] == 2 / 6 and s["mean_pos_err_mm_placed"] == 1.0
    assert s["failures"] == {"pos": 1, "rot": 1, "base": 1, "force": 1, "not_released": 1}
    assert s["base_over_1mm"] == 2 and s["base_over_2mm"] == 1


def test_two_option_sets_run_the_same_episodes(capsys) -> None:
    assert probe.main(["--block", "rect", "--episodes", "2", "{}", '{"guard_speed": 0.008}']) == 0
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert [x["options"] for x in lines] == [{}, {"guard_speed": 0.008}]
    assert all(x["seeds"] == [1001000, 1001001] and x["uncertainty"] == "cell" for x in lines)


def test_a_bad_option_set_is_one_line_and_exit_2(capsys) -> None:
    for arg, words in (("x", "is not JSON"), ("[1]", "not a JSON object"), ('{"bogus": 1}', "bogus")):
        assert probe.main(["--episodes", "1", arg]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error: option set") and words in err[0], err
