"""The browser viewer (tamp.view): reading plans, reports and replays; live and recorded builds; a real browser.

The build test runs ``python -m tamp.build`` on a one-brick spec with
``--view --record`` (the sim backend) and checks the replay file and the live
scene; the ``--html`` test decodes the recording the page embeds; the browser
test loads the viewer of the shipped tower's plan in a headless Chromium,
looks at the pixels and moves the step slider, then opens the tower's
``--html`` page from disk in the same browser and sees the tower there.
The live build on the UR10 backend (the emulator): tests/backends/test_ur10_view.py.
"""

from __future__ import annotations

import base64
import colorsys
import io
import json
import re
import socket
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from robots.kinematics import fk
from robots.models import GRIPPERS
from tamp.build import main as build_main
from tamp.errors import SpecError
from tamp.spec import load_spec
from tamp.view import scene as scene_mod
from tamp.view.__main__ import main as view_main
from tamp.view.browser import find_chromium
from tamp.view.data import REPLAY_VERSION, load
from tamp.view.html import HOLD_S, write_replay_html
from tamp.view.live import replay_path

HERE = Path(__file__).parent / "view"
PLAN = HERE / "sl_tower_plan.json"
ONE_BRICK = """\
name: one_brick
blocks:
  - id: brick
    type: rect
    position: [0.0, 0.0, 0.025]
"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """One brick built on the sim backend with --view --record; the live scene's redraws are counted."""
    d = tmp_path_factory.mktemp("built")
    spec = d / "one.yaml"
    spec.write_text(ONE_BRICK)
    redraws: list[tuple[str | None, int]] = []
    original = scene_mod.BuildScene.refresh

    def counting(self, latest=None):
        original(self, latest)
        redraws.append((latest, self.step))

    mp = pytest.MonkeyPatch()
    mp.setattr(scene_mod.BuildScene, "refresh", counting)
    try:
        rc = build_main([str(spec), "--backend", "sim", "--report", str(d / "r.json"), "--record", "--view",
                         "--view-port", str(free_port()), "--no-progress", "--out", str(d / "out"),
                         "--settle-s", "0.2"])  # fmt: skip
    finally:
        mp.undo()
    return rc, d / "r.json", redraws


def test_a_build_with_view_and_record_writes_a_replay_and_redraws_live(built):
    rc, report, redraws = built
    assert rc == 0
    replay = replay_path(report)
    assert replay == report.with_name("r.replay.json") and replay.is_file()
    raw = json.loads(replay.read_text())
    assert raw["replay_version"] == REPLAY_VERSION and raw["order"] == ["brick"]
    assert raw["report"]["success"] is True
    # Live: redrawn for the trajectories of the brick in progress, then with the brick placed (step 1).
    assert ("brick", 1) in redraws and redraws[-1][1] == 1

    data = load(replay)
    assert data.kind == "replay" and data.outcomes["brick"]["success"] is True
    st = data.steps["brick"]
    assert [s.skill for s in st.segments][:1] == ["grasp"] and "transport" in [s.skill for s in st.segments]
    target = data.structure.world_pose("brick")
    assert np.linalg.norm(st.pose[:3, 3] - target[:3, 3]) < 0.005  # seen where it was placed
    # The transport ends with the TCP above the brick's target (the replay keeps the real joint path).
    tcp = (fk(st.segments[-1].q[-1]) @ GRIPPERS["rh_p12_rn"].T_flange_tcp)[:3, 3]
    assert np.linalg.norm(tcp[:2] - target[:2, 3]) < 0.02 and tcp[2] > target[2, 3]
    # The report alone is read with the replay next to it.
    assert load(report).kind == "replay"


def _embedded(html: str) -> dict:
    found = re.search(r'__VISER_EMBED_DATA__="([^"]+)"', html)
    assert found, "the page embeds no recording"
    return scene_mod.decode_recording(base64.b64decode(found.group(1)))


def test_html_page_replays_the_build_offline(built, tmp_path, capsys):
    _rc, report, _ = built
    page = tmp_path / "one.html"
    assert view_main([str(replay_path(report)), "--html", str(page)]) == 0
    assert f"wrote {page}" in capsys.readouterr().out
    html = page.read_text(encoding="utf-8")
    # Self-contained: the only http(s) text is the SVG namespace of the inlined icon (the client's own code is
    # compressed inside the page, so the browser test checks what the page asks for: nothing outside itself).
    urls = re.findall(r"https?://[^\s\"'<>)]+", html)
    assert all(u.startswith(("http://www.w3.org/", "http://127.0.0.1", "http://localhost")) for u in urls), urls
    rec = _embedded(html)
    msgs = rec["messages"]
    assert [t for t, _ in msgs] == sorted(t for t, _ in msgs) and rec["durationSeconds"] > 2 * HOLD_S + 1.0
    data = load(replay_path(report))
    brick = [(t, np.asarray(m["position"])) for t, m in msgs
             if m.get("name") == "/blocks/brick" and m["type"] == "SetPositionMessage"]  # fmt: skip
    pocket, seen = data.structure.pocket_pose("brick")[:3, 3], data.steps["brick"].pose[:3, 3]
    assert np.allclose(brick[0][1], pocket) and np.allclose(brick[-1][1], seen, atol=1e-5)
    # It rides in the gripper: many poses in time, lifted well above both ends on the way.
    assert len({round(t, 2) for t, _ in brick}) > 20
    assert max(p[2] for _, p in brick) > max(pocket[2], seen[2]) + 0.1
    # The arm moves along the recorded joint paths: the wrist's frame at many times and places.
    wrist = [np.asarray(m["position"]) for t, m in msgs if m.get("name") == "/arm/link6"
             and m["type"] == "SetPositionMessage"]  # fmt: skip
    assert len(wrist) > 20 and np.ptp(np.array(wrist), axis=0).max() > 0.3
    captions = [m.get("props", {}).get("text") or m.get("updates", {}).get("text") for _, m in msgs
                if m.get("name") == "/caption"]  # fmt: skip
    captions = [c for c in captions if c]
    assert captions[0] == "one_brick: step 0/1, nothing placed" and captions[1] == "step 1/1: brick (rect)"
    assert re.fullmatch(r"step 1/1: brick \(rect\), placed \d+\.\d\d mm off", captions[-1]), captions


def test_load_reads_a_plan_and_rejects_what_is_not_one(tmp_path):
    data = load(PLAN)
    assert data.kind == "plan" and data.order == ["s0", "s1", "s2", "s3", "s4", "s5", "s6"]
    assert data.structure.name == "sl_tower" and not data.steps and "7 blocks (plan)" in data.summary()
    cases = {
        "missing.json": (None, "no such file"),
        "bad.json": ("{not json", "not a JSON file"),
        "list.json": ("[1, 2]", "top level is not an object"),
        "other.json": ('{"a": 1}', "not a plan"),
        "nospec.json": ('{"steps": [], "order": [], "source": "nowhere/none.yaml"}', "its spec 'nowhere/none.yaml'"),
        "old.json": ('{"replay_version": 99, "spec": "x"}', "replay version 99"),
    }
    for name, (text, msg) in cases.items():
        p = tmp_path / name
        if text is not None:
            p.write_text(text)
        with pytest.raises(SpecError, match=msg):
            load(p)


def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys):
    assert view_main([str(PLAN), "--step", "9"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--step 9" in err and "give 0 to 7" in err
    assert view_main([str(tmp_path / "none.json")]) == 2
    assert "no such file" in capsys.readouterr().err
    assert view_main([str(PLAN), "--screenshot", str(tmp_path / "x.jpg")]) == 2
    assert "ending in .png" in capsys.readouterr().err
    assert view_main([str(PLAN), "--html", str(tmp_path / "x.txt")]) == 2
    assert "--html" in (err := capsys.readouterr().err) and "ending in .html" in err and err.count("\n") == 1
    assert view_main([str(PLAN), "--html", str(tmp_path / "x.html"), "--speed", "0"]) == 2
    assert "--speed 0.0: give a factor between 0.1 and 20" in capsys.readouterr().err
    assert not (tmp_path / "x.html").exists()
    assert build_main(["rect_stack_2", "--record", "--out", str(tmp_path)]) == 2
    assert "give --report PATH too" in capsys.readouterr().err


def test_error_colours_go_from_green_to_red():
    assert scene_mod.error_rgb(None, None) == scene_mod.PLANNED_RGB
    g, y, r = (scene_mod.error_rgb(e, True) for e in (0.0, 2.5, 5.0))
    assert g[1] > g[0] and y[0] > 150 and y[1] > 150 and r[0] > r[1] + 100
    assert scene_mod.error_rgb(0.1, False)[0] > 200  # a failed block is red whatever its error


def test_block_meshes_have_the_blocks_volume():
    s = load_spec(Path(scene_mod.__file__).parents[2] / "specs" / "sl_tower.yaml")
    for bid in s.ids[:2]:
        m = scene_mod.block_mesh(s, bid)
        assert m.volume == pytest.approx(s.block(bid).type.volume, rel=0.02)


MIN_TOWER_SHARE = 0.004
"""The tower of seven bricks fills about 1 % of the picture at 1000 x 640 (0.8 % measured with the side panel)."""


def _orange_share(png: bytes) -> float:
    """Share of the 3-D view's pixels (left of the side panel) in the planned blocks' orange hues."""
    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=float) / 255.0
    view = img[:, : int(img.shape[1] * 0.68)].reshape(-1, 3)
    hsv = np.array([colorsys.rgb_to_hsv(*px) for px in view[::7]])
    hit = (hsv[:, 0] > 15 / 360) & (hsv[:, 0] < 45 / 360) & (hsv[:, 1] > 0.5) & (hsv[:, 2] > 0.25)
    return float(hit.mean())


def test_the_viewer_in_a_real_headless_chromium(tmp_path):
    if find_chromium() is None:
        pytest.skip("no Chromium to drive (apt-get install chromium; .ci/run installs it)")
    pytest.importorskip("playwright.sync_api", reason="playwright is not installed (pip install -e '.[view]')")
    from tamp.view.browser import Browser

    server, scene = scene_mod.open_viewer(load(PLAN), port=free_port())
    try:
        with Browser(f"http://127.0.0.1:{server.get_port()}", width=1000, height=640, timeout_s=60) as b:
            full = b.settled_png(ready=lambda png: _orange_share(png) > MIN_TOWER_SHARE, timeout_s=40)
            Image.open(io.BytesIO(full)).save(tmp_path / "full.png")
            share_full = _orange_share(full)
            # Move the step slider with the keyboard, as a person would: Home is step 0, nothing placed.
            b.page.locator("[role=slider]").first.focus()
            b.page.keyboard.press("Home")
            empty = b.settled_png(ready=lambda png: _orange_share(png) < share_full / 3, timeout_s=30)
            errors = list(b.errors)
            # The --html page, from disk in the same browser: pause late in its time line (six or seven of the
            # seven steps; its very end would start the loop again), the tower stands.
            page = write_replay_html(load(PLAN), tmp_path / "tower.html")
            b.requests.clear()
            b.page.set_viewport_size({"width": 640, "height": 400})  # a software renderer: fewer pixels, sooner
            b.goto(page.as_uri())
            bar = b.page.locator(".mantine-Slider-root").last.bounding_box()
            b.page.mouse.click(bar["x"] + bar["width"] * 0.8, bar["y"] + bar["height"] / 2)
            html_png = b.settled_png(ready=lambda png: _orange_share(png) > MIN_TOWER_SHARE, timeout_s=40)
            Image.open(io.BytesIO(html_png)).save(tmp_path / "html.png")
            html_errors, requests = list(b.errors), list(b.requests)
    finally:
        scene.close()
        server.stop()
    assert share_full > MIN_TOWER_SHARE, f"the tower covers {share_full:.2%} of the view (see {tmp_path / 'full.png'})"
    assert scene.step == 0  # the slider's move reached the server
    assert _orange_share(empty) < share_full / 3 and empty != full  # the blocks went back to their pockets (grey)
    assert errors == []
    assert _orange_share(html_png) > MIN_TOWER_SHARE, f"the --html page: see {tmp_path / 'html.png'}"
    assert html_errors == [] and requests and all(u.startswith(("file:", "data:", "blob:")) for u in requests), requests
