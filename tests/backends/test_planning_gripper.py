"""The configured gripper in the planning world (issue 19 item 8): TCP offset, stroke and collision
shapes follow the gripper the robot config (or ``--gripper-driver``) names, RH-P12-RN or Schunk EGH."""

from __future__ import annotations

import numpy as np
import pytest

from robots.kinematics import fk
from robots.models import GRIPPERS, RH_P12_RN, SCHUNK_EGH, UR10
from skills.grasp import GraspSkill
from tamp import build as build_cli
from tamp.backends.ur10_config import planning_gripper
from tamp.build import make_parser, resolve_spec
from tamp.report import BuildReport
from tamp.spec import load_spec
from tamp.world import HOME_Q, BuildState, PlanningWorld


@pytest.fixture
def clean_env(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "config"))
    for var in ("TAMP_UR_CONFIG", "TAMP_UR_HOST", "TAMP_UR_SPEED_SCALING", "TAMP_GRIPPER"):
        monkeypatch.delenv(var, raising=False)


def test_the_two_grippers_differ_where_planning_looks():
    assert not np.allclose(RH_P12_RN.T_flange_tcp, SCHUNK_EGH.T_flange_tcp)
    assert RH_P12_RN.stroke != SCHUNK_EGH.stroke


@pytest.mark.parametrize(
    ("argv", "config", "expected"),
    [
        (["--backend", "ur10"], "gripper: {driver: schunk_egh}\n", "schunk_egh"),
        (["--backend", "ur10"], "gripper: {driver: rh_p12_rn}\n", "rh_p12_rn"),
        (["--backend", "ur10", "--gripper-driver", "schunk_egh"], "gripper: {driver: rh_p12_rn}\n", "schunk_egh"),
        (["--backend", "ur10", "--gripper-driver", "fake"], "", "rh_p12_rn"),  # the fake gripper's model
        (["--backend", "sim", "--gripper-driver", "schunk_egh"], "", "schunk_egh"),
        (["--backend", "sim"], "gripper: {driver: schunk_egh}\n", "rh_p12_rn"),  # sim reads no robot config
    ],
)
def test_the_build_plans_with_the_gripper_the_config_names(clean_env, tmp_path, argv, config, expected):
    cfg = tmp_path / "ur10.yaml"
    cfg.write_text("host: 127.0.0.1\n" + config)
    args = make_parser().parse_args(["rect_stack_2", "--robot-config", str(cfg), *argv])
    assert planning_gripper(args, env={}) == expected


@pytest.fixture(scope="module")
def structure():
    return load_spec(resolve_spec("rect_stack_2"))


# rh_p12_rn, the default, is what every other planning test plans with
@pytest.mark.parametrize("gripper", ["schunk_egh"])
def test_grasps_are_planned_with_the_configured_grippers_tcp_and_stroke(structure, gripper):
    model = GRIPPERS[gripper]
    with PlanningWorld(structure, gripper=gripper) as world:
        assert world.robot.gripper is model
        g = GraspSkill().plan(world, BuildState(q=HOME_Q), "base")
        assert g, g.reason
        grasp = g.data["grasp"]
        assert grasp.opening <= model.stroke + 1e-9
        # the approach ends with this gripper's TCP on the grasp: its own flange->TCP offset
        T_tcp = fk(g.trajectories[-1].end, UR10) @ model.T_flange_tcp
        T_goal = structure.pocket_pose("base") @ grasp.T_block_tcp
        assert np.allclose(T_tcp[:3, 3], T_goal[:3, 3], atol=1e-3)


@pytest.mark.parametrize("gripper", ["schunk_egh"])
def test_python_m_tamp_build_opens_the_sim_and_plans_with_that_gripper(clean_env, tmp_path, monkeypatch, gripper):
    seen = {}

    def recording_build(structure, backend, *, gripper, **_):  # noqa: ANN001, ANN202
        seen.update(planning=gripper, sim=backend.robot.gripper.name)
        rep = BuildReport(spec="s", backend="sim", order=["base", "top"], errors_measured=True)
        rep.finish()
        return rep

    monkeypatch.setattr(build_cli, "build", recording_build)
    build_cli.main(["rect_stack_2", "--gripper-driver", gripper, "--no-progress", "--out", str(tmp_path / "o")])
    assert seen == {"planning": gripper, "sim": gripper}
