"""End to end: `python -m tamp.build SPEC --backend sim --place-policy scripted` builds every shipped spec.

Each build plans the structure, then grasps, transports and places every
block in the PyBullet simulation with the scripted placing controller; the
report must say every block sits within 5 mm and 3 deg of its target and no
placed block moved by more than 1 mm.  Every file in ``specs/`` is built, from
rect_stack_2 (the paper's two-block task, a few seconds) to running_bond_long
(45 bricks in two batches with a refill, 5-7 minutes on one core).  That one
runs where ``TAMP_LONG_BUILDS=1`` is set, as ``.ci/run`` does in a step after
the suite, so that the suite itself stays near 10 minutes on 2 cores.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from skills.placing.estimate import PoseFilter
from tamp.build import main
from tamp.report import REPORT_VERSION

POS_MM, ROT_DEG = 5.0, 3.0
SPECS = sorted(p.stem for p in (Path(__file__).resolve().parents[1] / "specs").glob("*.yaml"))
LONG = {"running_bond_long"}  # minutes of build: see the module docstring
SPEC_PARAMS = [
    pytest.param(
        s,
        marks=pytest.mark.skipif(
            s in LONG and os.environ.get("TAMP_LONG_BUILDS") != "1",
            reason="a build of minutes: set TAMP_LONG_BUILDS=1 (.ci/run does, after the suite)",
        ),
    )
    for s in SPECS
]


def _build(tmp_path: Path, spec: str, *extra: str, policy: str = "scripted") -> dict:
    report = tmp_path / f"{spec}.json"
    rc = main([spec, "--backend", "sim", "--place-policy", policy, "--no-progress", "-q",
               "--out", str(tmp_path / "plan"), "--report", str(report), *extra])  # fmt: skip
    assert rc == 0
    return json.loads(report.read_text())


def test_every_shipped_spec_is_built_here() -> None:
    assert len(SPECS) >= 9 and {"rect_stack_2", "sl_tower", "mixed_field", "running_bond_long"} <= set(SPECS)


@pytest.mark.parametrize("spec", SPEC_PARAMS)
def test_builds_within_tolerance(tmp_path: Path, spec: str) -> None:
    rep = _build(tmp_path, spec)
    assert rep["success"], rep["message"]
    assert rep["message"] == ""
    assert [b["id"] for b in rep["blocks"]] == rep["order"]
    for b in rep["blocks"]:
        assert b["success"], (b["id"], b["reason"])
        assert b["pos_err_mm"] is not None and b["pos_err_mm"] <= POS_MM, b
        assert b["rot_err_deg"] is not None and b["rot_err_deg"] <= ROT_DEG, b
        assert [s["name"] for s in b["skills"]][-3:] == ["grasp", "transport", "place"]
    assert rep["max_disturbance_mm"] is not None and rep["max_disturbance_mm"] <= 2.0
    # report format 2: nothing failed, nothing moved after its placement, nothing collapsed
    assert rep["report_version"] == REPORT_VERSION and rep["blocks_failed"] == 0 and rep["blocks_disturbed"] == 0
    assert not rep["collapsed"] and rep["stopped"] is None and rep["uncertainty"] == "none"
    assert all(b["moved_after_place_mm"] is not None and b["moved_after_place_mm"] <= 1.0 for b in rep["blocks"])
    assert rep["max_disturbance_mm"] == max(b["moved_after_place_mm"] for b in rep["blocks"])


def test_shipped_td3_policy_builds_a_structure_unlike_its_training_task(tmp_path: Path) -> None:
    # rect_cantilever needs a brick held across its length and placed beside a neighbour:
    # the residual policy runs on the structure-aware script there, as PlaceSkill sets it up.
    rep = _build(tmp_path, "rect_cantilever", policy="td3")
    assert rep["success"], rep["message"]
    for b in rep["blocks"]:
        assert b["success"] and b["pos_err_mm"] <= POS_MM and b["rot_err_deg"] <= ROT_DEG, b
        place = [s for s in b["skills"] if s["name"] == "place"][-1]
        assert place["controller"] == "place_rect.pt", place  # the shipped policy file (safe format)


def test_shipped_td3_over_guarded_seats_sl_on_sl_in_the_exact_cell(tmp_path: Path) -> None:
    # Under none the guarded base runs at the script's gains (no latency to tune for): at the
    # latency gains an SL block closing in on the L of the one below pushed it 1.0-1.4 mm here.
    rep = _build(tmp_path, "sl_tower", policy="td3")
    assert rep["success"], rep["message"]
    assert rep["max_disturbance_mm"] is not None and rep["max_disturbance_mm"] <= 1.0
    place = [s for s in rep["blocks"][-1]["skills"] if s["name"] == "place"][-1]
    assert place["controller"] == "place_sl.pt", place


def test_guarded_gains_follow_the_cells_latency() -> None:
    from skills.placing.config import PlaceEnvConfig
    from skills.placing.guarded import GuardedPlacer, guarded_gains

    assert guarded_gains(0) == {"gain": 8.0, "rot_gain": 6.0} and guarded_gains(1) == {"gain": 4.0, "rot_gain": 3.0}
    exact = GuardedPlacer.for_config(PlaceEnvConfig(block="sl", wrench_obs=True))
    cell = GuardedPlacer.for_config(PlaceEnvConfig(block="sl", wrench_obs=True, uncertainty="cell"))
    assert (exact.gain, exact.rot_gain) == (8.0, 6.0) and (cell.gain, cell.rot_gain) == (4.0, 3.0)
    given = GuardedPlacer.for_config(PlaceEnvConfig(block="sl", wrench_obs=True), gain=5.0)
    assert given.gain == 5.0


def test_render_writes_step_pngs_and_gif(tmp_path: Path) -> None:
    from PIL import Image

    render = tmp_path / "render"
    rep = _build(tmp_path, "rect_stack_2", "--render", str(render))
    assert rep["success"]
    pngs = sorted(p.name for p in render.glob("step_*.png"))
    assert pngs == ["step_01_base.png", "step_02_top.png"]
    with Image.open(render / pngs[-1]) as im:
        assert im.size == (640, 480)
    with Image.open(render / "build.gif") as gif:
        assert gif.n_frames > 10  # the whole build, placing included, every 0.25 s of simulated time


def test_grasps_for_target_keep_the_fingers_off_placed_neighbours() -> None:
    """The cantilever's tip has the weight 5 mm beside it: no finger fits there, so only grasps
    across the brick's length are left; an SL block interlocking with the one below is held by
    its upper layer only (fingertips above the block below)."""
    from skills.grasp import grasps_for_target, gripper_clearance, place_grasp_candidates
    from tamp.build import resolve_spec
    from tamp.plan import plan_structure

    s = plan_structure(resolve_spec("rect_cantilever")).structure
    placed = {b: s.world_pose(b) for b in ("pier", "arm", "weight")}
    keep, why = grasps_for_target(s, "tip", placed, place_grasp_candidates(s.block("tip").type))
    assert keep and not why
    assert {round(g.width, 3) for g in keep} == {0.1}
    assert all(gripper_clearance(s, "tip", g, placed)[0] >= 0.002 for g in keep)

    tower = plan_structure(resolve_spec("sl_tower")).structure
    placed = {"s0": tower.world_pose("s0")}
    keep, _ = grasps_for_target(tower, "s1", placed, place_grasp_candidates(tower.block("s1").type))
    assert keep
    down = [g for g in keep if g.approach == "-z"]  # from above: what the pocket allows
    assert down
    assert all(g.T_block_tcp[2, 3] >= 0.025 for g in down)  # TCP 25+ mm above the centre: tips above s0


def test_planner_flag_reaches_the_transport_skill_and_the_report(tmp_path: Path) -> None:
    rep = _build(tmp_path, "rect_stack_2", "--planner", "rrt_star")
    assert rep["success"], rep["message"]
    assert rep["planner"] == "rrt_star"
    transports = [s for b in rep["blocks"] for s in b["skills"] if s["name"] == "transport"]
    assert transports and all(s["planner"] == "rrt_star" for s in transports)
    assert all(s["solved_by"] in ("direct", "via", "rrt_star") for s in transports)


def test_unknown_planner_is_an_argparse_error(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["rect_stack_2", "--planner", "bit_star", "--plan-only"])
    assert exc.value.code == 2
    assert "invalid choice: 'bit_star'" in capsys.readouterr().err


def test_place_estimator_reaches_the_placing_env_and_the_report(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import skills.place

    seen: list[str] = []
    noise: list[float] = []
    real = skills.place.PlaceBlockEnv
    set_noise = PoseFilter.set_noise

    def recording(**kw: object) -> object:
        seen.append(str(kw.get("estimator", "none")))
        return real(**kw)  # type: ignore[arg-type]

    def noting(self: PoseFilter, position_std: float, velocity_std: float) -> None:
        noise.append(position_std)
        set_noise(self, position_std, velocity_std)

    monkeypatch.setattr(skills.place, "PlaceBlockEnv", recording)
    monkeypatch.setattr(PoseFilter, "set_noise", noting)
    rep = _build(tmp_path, "rect_stack_2", "--uncertainty", "cell", "--place-estimator", "kalman", policy="guarded")
    assert rep["success"], rep["message"]
    assert rep["place_estimator"] == "kalman" and rep["uncertainty"] == "cell"
    assert seen and set(seen) == {"kalman"}
    # the env's own options name no cell: attached, the filter takes the noise figures of the cell it works in
    assert 0.001 in noise


def test_place_estimator_a_learned_policy_was_not_trained_with_is_refused(capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["rect_stack_2", "--backend", "sim", "--place-policy", "td3", "--place-estimator", "kalman",
               "--no-progress", "-q"])  # fmt: skip
    assert rc == 2
    err = capsys.readouterr().err
    assert "--place-estimator kalman" in err and "drop --place-estimator" in err and "Traceback" not in err


def test_place_skill_names_an_unknown_estimator() -> None:
    from skills.place import PlaceSkill

    with pytest.raises(ValueError, match="unknown estimator 'kalmn'.*did you mean 'kalman'"):
        PlaceSkill(policy="guarded", estimator="kalmn")
