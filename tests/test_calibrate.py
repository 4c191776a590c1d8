"""Table calibration (section IV-C): corner -> centre geometry, the file, and the CLI
against the controller emulator in teach mode."""

from __future__ import annotations

import builtins
import gc
import math
import time
from types import SimpleNamespace

import numpy as np
import pytest

from robots.kinematics import fk
from robots.models import SCHUNK_EGH
from tamp.calibrate import (
    CORNERS,
    TableCalibration,
    apply_calibration,
    corner_position,
    load_calibration,
    main,
    nearest_corner,
    nominal_tables,
    save_calibration,
    table_center,
)
from tamp.errors import TampError
from tamp.scene import Scene


@pytest.fixture(autouse=True)
def no_user_config(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "config"))
    for var in ("TAMP_UR_CONFIG", "TAMP_UR_HOST", "TAMP_UR_SPEED_SCALING", "TAMP_GRIPPER"):
        monkeypatch.delenv(var, raising=False)


@pytest.mark.parametrize("corner", CORNERS)
@pytest.mark.parametrize("yaw", [0.0, 0.3, -math.pi / 2])
def test_the_centre_follows_from_one_corner(corner, yaw):
    center, size = (0.7, -0.2, 0.01), (0.8, 0.5)
    c = corner_position(center, corner, size, yaw=yaw)
    assert np.allclose(table_center(c + [0, 0, 0.02], corner, size, yaw=yaw, height_above=0.02), center)


def test_corner_signs_are_along_the_tables_axes():
    assert np.allclose(corner_position((0, 0, 0), "+x-y", (0.8, 0.5)), [0.4, -0.25, 0.0])
    assert np.allclose(corner_position((0, 0, 0), "+x-y", (0.8, 0.5), yaw=math.pi / 2), [0.25, 0.4, 0.0])
    with pytest.raises(
        TampError, match=r"unknown table corner 'x\+y' \(did you mean .*\); known: \+x\+y, \+x-y, -x\+y, -x-y"
    ):
        corner_position((0, 0, 0), "x+y", (1, 1))


def test_the_default_corner_is_the_one_nearest_the_robot():
    t = nominal_tables(Scene())
    assert nearest_corner(*t["place"]) in ("-x+y", "-x-y")  # place table in front (+x)
    assert nearest_corner(*t["pickup"]) in ("+x+y", "-x+y")  # pickup table to the side (-y)


def test_the_file_round_trips_and_moves_the_scene(tmp_path):
    path = tmp_path / "cal.yaml"
    pick = TableCalibration("pickup", "+x+y", (0.42, -0.48, 0.003), (0.8, 0.5))
    save_calibration(path, {"pickup": pick}, robot="10.0.0.1", tcp="schunk_egh")
    place = TableCalibration("place", "-x-y", (0.31, -0.41, 0.0), (0.8, 0.8))
    save_calibration(path, {"place": place}, robot="10.0.0.1", tcp="schunk_egh")  # keeps pickup
    cal = load_calibration(path)
    assert set(cal) == {"pickup", "place"}
    assert np.allclose(cal["pickup"].center, (0.02, -0.73, 0.003))
    assert np.allclose(cal["place"].center, (0.71, -0.01, 0.0))
    assert np.allclose(cal["place"].pose[:3, 3], cal["place"].center)
    scene = apply_calibration(Scene(), cal)
    assert np.allclose(scene.place_position, (0.71, -0.01, 0.0))
    assert np.allclose(scene.pickup_table.center, (0.02, -0.73, 0.003))
    assert scene.pickup_table.size == Scene().pickup_table.size
    text = path.read_text()
    assert text.startswith("# Table calibration") and "frame: ur_base" in text


@pytest.mark.parametrize(
    "text, message",
    [
        ("version: 2\ntables: {}\n", "not a version-1 calibration file"),
        ("version: 1\ntables:\n  pick: {}\n", r"tables.pick: unknown table \(did you mean 'pickup'\?\)"),
        ("version: 1\ntables:\n  place: {corner: +x+y}\n", r"tables.place: missing or invalid field"),
    ],
)
def test_invalid_calibration_files(tmp_path, text, message):
    path = tmp_path / "cal.yaml"
    path.write_text(text)
    with pytest.raises(TampError, match=message):
        load_calibration(path)


def test_unreachable_robot_is_one_line_and_exit_2(tmp_path, capsys):
    start = time.monotonic()
    assert main(["--backend", "ur10", "--host", "127.0.0.211", "--out", str(tmp_path / "c.yaml")]) == 2
    assert time.monotonic() - start < 10.0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: cannot reach UR controller at 127.0.0.211:30004")
    assert not (tmp_path / "c.yaml").exists()


def test_calibrating_a_table_in_teach_mode_on_the_emulator(tmp_path, monkeypatch, capsys):
    pytest.importorskip("rtde_control")
    from robots.ursim.remote import EmulatorProcess

    host = "127.0.0.212"
    q_corner = np.array([-1.2, -1.3, 1.9, -2.17, -1.5708, 0.3])
    out = tmp_path / "calibration.yaml"
    with EmulatorProcess(host) as emu:
        seen = []

        def operator(prompt):  # the operator moves the arm by hand, then presses Enter
            seen.append(emu.teach_mode)
            emu.move_by_hand(list(q_corner))
            return ""

        monkeypatch.setattr(builtins, "input", operator)
        status = main(
            [
                "--backend",
                "ur10",
                "--host",
                host,
                "--out",
                str(out),
                "--table",
                "pickup",
                "--corner",
                "+x+y",
                "--gripper-driver",
                "schunk_egh",
            ]
        )
        assert status == 0, capsys.readouterr().err
        assert seen == [True] and not emu.teach_mode
        assert "TEACH_MODE" in emu.command_names() and "END_TEACH_MODE" in emu.command_names()
    gc.collect()
    tcp = (fk(q_corner) @ SCHUNK_EGH.T_flange_tcp)[:3, 3]
    cal = load_calibration(out)["pickup"]
    assert np.allclose(cal.measured, tcp, atol=1e-5)
    assert cal.corner == "+x+y" and cal.size == Scene().pickup_table.size
    assert np.allclose(cal.center, (tcp[0] - 0.4, tcp[1] - 0.25, tcp[2]), atol=1e-5)
    stdout = capsys.readouterr().out
    assert "pickup table: corner +x+y" in stdout and f"wrote {out}" in stdout


# -- builds use the calibration (issue 19 item 7) ------------------------------------


def _place_moved(tmp_path, shift, name="cal.yaml"):
    """A calibration file whose place table is the nominal one moved by ``shift`` (m, world)."""
    (center, size, yaw) = nominal_tables(Scene())["place"]
    corner = nearest_corner(center, size, yaw)
    measured = corner_position(np.add(center, shift), corner, size, yaw=yaw)
    tc = TableCalibration("place", corner, tuple(float(v) for v in measured), size, yaw)
    return save_calibration(tmp_path / name, {"place": tc}, robot="127.0.0.1", tcp="schunk_egh")


def test_a_calibration_that_moves_the_place_table_10_mm_moves_every_planned_target_10_mm(tmp_path):
    from skills.grasp import grasp_candidates
    from skills.transport import TransportSkill
    from tamp import build as build_cli
    from tamp.plan import plan_structure

    shift = np.array([0.010, 0.0, 0.0])
    path = _place_moved(tmp_path, shift)
    nominal = plan_structure(build_cli.resolve_spec("rect_stack_2"))
    moved = build_cli._calibrated(nominal, path, load_calibration(path), quiet=True)
    assert [s.block_id for s in moved.order.order] == [s.block_id for s in nominal.order.order]
    for b in nominal.structure.blocks:
        a, c = nominal.structure.world_pose(b.id), moved.structure.world_pose(b.id)
        assert np.allclose(c[:3, 3] - a[:3, 3], shift, atol=1e-6) and np.allclose(c[:3, :3], a[:3, :3])
        # the pickup pockets did not move (only the place table was calibrated)
        assert np.allclose(nominal.structure.pocket_pose(b.id), moved.structure.pocket_pose(b.id))
    # the transport's goal (the TCP above the target, for every grasp the planner may pick) moves too
    for b in nominal.structure.blocks:
        for grasp in grasp_candidates(b.type)[:3]:
            ends = [TransportSkill().preplace_tcp(SimpleNamespace(structure=o.structure), b.id, grasp)
                    for o in (nominal, moved)]  # fmt: skip
            assert np.allclose(ends[1][:3, 3] - ends[0][:3, 3], shift, atol=1e-9)


def test_the_build_says_which_calibration_it_uses(tmp_path, capsys):
    from tamp import build as build_cli

    path = _place_moved(tmp_path, [0.0, 0.01, 0.0])
    argv = ["rect_stack_2", "--plan-only", "--out", str(tmp_path / "o")]
    assert build_cli.main([*argv, "--calibration", str(path)]) == 0
    assert f"calibration: {path} (place table centre (" in capsys.readouterr().out
    # sim without --calibration: no file is read; ur10: the default file where it exists
    default = tmp_path / "config" / "tamp" / "calibration.yaml"
    _place_moved(default.parent, [0.0, 0.0, 0.0], name=default.name)
    args = build_cli.make_parser().parse_args(["rect_stack_2"])
    assert build_cli._load_calibration(args) == (None, {})
    args = build_cli.make_parser().parse_args(["rect_stack_2", "--backend", "ur10"])
    used, tables = build_cli._load_calibration(args)
    assert used == default and set(tables) == {"place"}


def test_a_bad_calibration_file_is_one_line_before_any_planning(tmp_path, capsys):
    from tamp import build as build_cli

    bad = tmp_path / "bad.yaml"
    bad.write_text("version: 7\n")
    rc = build_cli.main(["rect_stack_2", "--plan-only", "--out", str(tmp_path / "o"), "--calibration", str(bad)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and str(bad) in err[0] and "calibration file" in err[0]
    assert not (tmp_path / "o").exists()
