"""More blocks than pickup pockets on the UR10: ``python -m tamp.build --backend ur10`` stops at the
second batch, asks the operator to refill (naming the block and its pocket), and goes on when
answered.  Against the controller emulator in its own process, with the real ur_rtde client."""

from __future__ import annotations

import gc
import io
import json

import pytest

from tamp.build import main

EMULATOR_HOST = "127.0.0.247"  # this module's own loopback address
# Its tests share that address: under pytest-xdist they run on one worker, one after another.
pytestmark = pytest.mark.xdist_group("test_ur10_refill")

SPEC = """\
name: stack_one_pocket
scene:
  pickup_table: {center: [0.0, -0.75, 0.0], size: [0.2, 0.2]}   # one pocket
blocks:
  - {id: base, type: rect, position: [0.0, 0.0, 0.025]}
  - {id: top, type: rect, position: [0.0, 0.0, 0.075], rotation: [0, 0, 90]}
"""


def test_the_operator_refills_the_pickup_table_between_batches(tmp_path, monkeypatch, capsys):
    pytest.importorskip("rtde_control")
    from robots.ursim.remote import EmulatorProcess

    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "config"))
    for var in ("TAMP_UR_CONFIG", "TAMP_UR_HOST", "TAMP_UR_SPEED_SCALING", "TAMP_GRIPPER"):
        monkeypatch.delenv(var, raising=False)
    spec = tmp_path / "stack_one_pocket.yaml"
    spec.write_text(SPEC)
    monkeypatch.setattr("sys.stdin", io.StringIO("\n"))  # the operator presses Enter once
    report_path = tmp_path / "report.json"
    with EmulatorProcess(EMULATOR_HOST):
        rc = main([
            str(spec), "--backend", "ur10", "--host", EMULATOR_HOST, "--gripper-driver", "fake",
            "--speed-scaling", "1", "--yes", "--no-progress", "--report", str(report_path), "--out", str(tmp_path),
        ])  # fmt: skip
    gc.collect()
    captured = capsys.readouterr()
    out = captured.out
    assert rc == 0, out + captured.err
    assert "2 batches of 1, 1 blocks" in out
    prompt = out.index("refill the pickup table for batch 2")
    assert "top" in out[prompt:] and "pocket 0" in out[prompt:] and "(0.000, -0.750)" in out[prompt:]
    assert out.index("base") < prompt < out.index("success: 2/2 blocks")
    rep = json.loads(report_path.read_text())
    assert rep["success"] and [b["id"] for b in rep["blocks"]] == ["base", "top"]
    assert all(b["success"] for b in rep["blocks"])
