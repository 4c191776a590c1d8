"""Batch evaluation: ``map_ordered`` and ``evaluate_place --workers N`` give the serial run's numbers.

The Ray tests share one local Ray (started once for the module: about 7 s on
two cores).  They are skipped where Ray is not installed (``pip install
'.[scale]'``), unless ``TAMP_REQUIRE_RAY`` is set, as in CI, where they fail.
"""

from __future__ import annotations

import os
import sys
import time

import pytest

from skills.placing import PlaceEnvConfig
from skills.placing.evaluate import evaluate, main
from skills.placing.guarded import GuardedPlacer
from tamp.parallel import ParallelError, import_ray, init_ray, map_ordered

# One local Ray at a time: under pytest-xdist these run on one worker.
pytestmark = pytest.mark.xdist_group("ray")


def _needs_ray():
    if os.environ.get("TAMP_REQUIRE_RAY"):
        import ray  # noqa: F401  # CI: fail, not skip, when the extra is missing
    else:
        pytest.importorskip("ray", reason="Ray is optional: pip install '.[scale]'")


@pytest.fixture(scope="module")
def local_ray():
    _needs_ray()
    started = init_ray()
    yield
    if started:
        import_ray().shutdown()


def _square(x: int) -> int:
    return x * x


def _fail_on_three(x: int) -> int:
    if x == 3:
        raise ValueError(f"item {x} is bad")
    return x


def test_serial_map_is_a_plain_loop_in_order():
    assert map_ordered(_square, range(5)) == [0, 1, 4, 9, 16]
    with pytest.raises(ValueError, match="item 3 is bad"):
        map_ordered(_fail_on_three, range(5))
    with pytest.raises(ValueError, match="workers must be at least 1"):
        map_ordered(_square, [1], workers=0)


def test_workers_without_ray_name_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    with pytest.raises(ParallelError, match=r"pip install '\.\[scale\]'"):
        map_ordered(_square, [1, 2], workers=2)


def test_cli_rejects_bad_worker_options(capsys):
    assert main(["--workers", "0", "--episodes", "1", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "error: --workers must be at least 1, got 0"
    assert main(["--workers", "2", "--no-exact-reset", "--episodes", "1", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--no-exact-reset needs --workers 1" in err[0]


def test_ray_map_keeps_the_input_order_and_raises_the_workers_error(local_ray):
    # Lambdas travel by value (a worker need not import the tests); the first item ends last.
    assert map_ordered(lambda x: (time.sleep(0.5 if x == 0 else 0.0), x * x)[1], range(4), workers=2) == [0, 1, 4, 9]
    with pytest.raises(ValueError, match="item 3 is bad"):
        map_ordered(lambda x: int("item 3 is bad") if x == 3 else x, range(6), workers=2)  # int() raises


def test_two_workers_give_the_serial_numbers(local_ray):
    # SL blocks under the cell's errors, force-guarded: the case where a long-lived
    # simulation's solver state would otherwise make episodes depend on their order.
    kw = {"block": "sl", "uncertainty": "cell", "wrench_obs": True, "exact_reset": True}
    policy = GuardedPlacer.for_config(PlaceEnvConfig.from_dict(kw))
    common = dict(block="sl", episodes=5, env_kwargs=kw, progress=False, per_episode=True)
    serial = evaluate(policy, **common)
    parallel = evaluate(policy, workers=2, **common)
    assert parallel["workers"] == 2 and serial["workers"] == 1
    for key in ("wall_time_s", "workers"):
        serial.pop(key), parallel.pop(key)
    assert parallel == serial  # every number, every episode, the env options
    assert len(set(serial["pos_errs_mm"])) == 5  # five distinct episodes, not one repeated
