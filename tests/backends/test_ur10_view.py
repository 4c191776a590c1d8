"""``python -m tamp.build --backend ur10 --view`` against the controller emulator: the viewer follows the build.

The emulator runs in its own process on this module's loopback address; the
viewer's viser server runs on 127.0.0.1 (a free port).  No browser: after
each event the test reads the scene the server would send a browser that
connects then (:func:`tamp.view.scene.scene_state`) and checks it against
the build: a place event per block, each placed block standing at its
target (the UR10 backend cannot see blocks) in its placed colour, the others
in their pockets, and the arm drawn where the emulator's arm stands.
"""

from __future__ import annotations

import gc
import json
import socket

import numpy as np
import pytest

from tamp.build import main, resolve_spec
from tamp.spec import load_spec

pytest.importorskip("rtde_control")
pytest.importorskip("viser")

from robots.kinematics import fk  # noqa: E402
from robots.ursim.remote import EmulatorProcess  # noqa: E402
from tamp.view import scene as scene_mod  # noqa: E402
from tamp.view.live import LiveSession, replay_path  # noqa: E402

EMULATOR_HOST = "127.0.0.235"  # this module's own loopback address
# Its tests share that address: under pytest-xdist they run on one worker, one after another.
pytestmark = pytest.mark.xdist_group("test_ur10_view")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_view_follows_a_build_on_the_ur10_backend(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "config"))
    for var in ("TAMP_UR_CONFIG", "TAMP_UR_HOST", "TAMP_UR_SPEED_SCALING", "TAMP_GRIPPER"):
        monkeypatch.delenv(var, raising=False)
    structure = load_spec(resolve_spec("rect_stack_2"))
    events: list[tuple[str, str | None]] = []
    seen: dict[str, dict] = {}  # after each placed block (and "done"): the scene a browser would get
    original = LiveSession.on_event

    def watching(self, ev):
        original(self, ev)
        events.append((ev.kind, ev.block))
        if ev.kind in ("placed", "done"):
            seen[ev.block or "done"] = scene_mod.scene_state(self.server)

    monkeypatch.setattr(LiveSession, "on_event", watching)
    report = tmp_path / "r.json"
    with EmulatorProcess(EMULATOR_HOST) as emu:
        rc = main([
            "rect_stack_2", "--backend", "ur10", "--host", EMULATOR_HOST, "--gripper-driver", "fake",
            "--speed-scaling", "1", "--yes", "--no-progress", "--report", str(report), "--out", str(tmp_path),
            "--view", "--view-port", str(free_port()), "--record",
        ])  # fmt: skip
        q_end = emu.actual_q
    gc.collect()
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "viewer at http://127.0.0.1:" in out and "success: 2/2 blocks" in out
    # The event stream: the plan, a place event per block in the construction order, the end.
    assert events[0] == ("plan", None) and events[-1] == ("done", None)
    assert [b for k, b in events if k == "placed"] == ["base", "top"]
    assert {b for k, b in events if k == "trajectory"} == {"base", "top"}
    assert list(seen) == ["base", "top", "done"]

    def at(node, T):
        return np.allclose(node["position"], T[:3, 3], atol=1e-6)

    pending = scene_mod.PENDING_RGB
    for k, bid in enumerate(["base", "top"]):
        scene = seen[bid]
        for j, other in enumerate(["base", "top"]):
            node = scene[f"/blocks/{other}"]
            if j <= k:  # placed: at its target (nothing observed on a real arm), no longer pending grey
                assert at(node, structure.world_pose(other)), (bid, other, node)
                assert node["color"] != pending
            else:  # still in its pocket on the pickup table
                assert at(node, structure.pocket_pose(other)) and node["color"] == pending
    # The arm is drawn where the emulator's arm ended: the wrist link frames match the flange.
    final = seen["done"]
    flange = fk(q_end)[:3, 3]
    wrist = [n["position"] for name, n in final.items() if name.startswith("/arm/link") and "/" not in name[5:]
             and "position" in n]  # fmt: skip
    assert min(np.linalg.norm(p - flange) for p in wrist) < 0.01, (flange, wrist)
    rep = json.loads(replay_path(report).read_text())
    assert [s["block"] for s in rep["steps"]] == ["base", "top"]
    assert np.allclose(rep["steps"][-1]["q"], q_end, atol=0.01)
