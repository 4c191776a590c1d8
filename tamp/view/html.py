"""A self-contained HTML page that plays a build back offline: ``python -m tamp.view FILE --html OUT.html``.

viser 1.1.1 records a scene as timed messages
(``ViserServer.get_scene_serializer``) and ``StateSerializer.as_html`` puts
such a recording, with viser's own browser client (one self-contained file of
about 0.8 MB), into one HTML page that needs no server and no network: open
it from disk.  :func:`replay_html` drives a :class:`tamp.view.scene.BuildScene`
through the construction order on a private server (loopback, no browser)
while recording: per step the arm moves along its skills' joint paths (the
block rides in the gripper during the transport); a placement without a
joint path (closed-loop placing in simulation) is drawn as a glide down to
where the block was seen and back up to the arm's joints after it
(:data:`PLACE_GLIDE_S`; the joints by IK, not recorded); then the block
stands where it was seen, in its error's colour, for :data:`HOLD_S`.
A plan or a report without a replay has no joint paths: the blocks appear
one by one.

viser records the 3-D scene only, not the side panel (its GUI is not part of
a recording): the page has viser's playback bar instead (play/pause, a time
slider, the speed) and a caption in the scene says the step, the block and
its outcome.
"""

from __future__ import annotations

import contextlib
import io
import socket
from pathlib import Path
from typing import Any

import numpy as np

from robots.kinematics import fk, ik_tcp
from tamp.view.data import ViewData
from tamp.view.scene import BuildScene, _wxyz, open_viewer

FPS = 20.0
"""Arm poses per second of playback in the page."""
HOLD_S = 1.0
"""Seconds the page holds the scene after each step (and before the first)."""
PLACE_GLIDE_S = 1.0
"""Seconds of the glide that stands in for a closed-loop placement (no joint path recorded): the arm down from
the transport's end to the block's seen pose (joints by IK) with the block, then up to its joints after it."""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _caption(data: ViewData, k: int, *, done: bool = True) -> str:
    """What the page's caption says at step ``k``: the block, and once ``done`` its outcome."""
    n = len(data.order)
    if k == 0:
        return f"{data.structure.name}: step 0/{n}, nothing placed"
    bid = data.order[k - 1]
    text = f"step {k}/{n}: {bid} ({data.structure.block(bid).type.name})"
    o = data.outcomes.get(bid) if done else None
    if o is not None:
        err = o.get("pos_err_mm")
        if o.get("success") is False:
            text += f", FAILED: {o.get('reason') or 'not placed'}"
        elif err is not None:
            text += f", placed {err:.2f} mm off"
        else:
            text += ", placed (not measured)"
    return text


def _animate_step(scene: BuildScene, rec: Any, k: int, speed: float, fps: float) -> None:
    """Record the arm along step ``k``'s joint paths; the block rides with the TCP during the transport."""
    d = scene.data
    bid = d.order[k - 1]
    st = d.steps.get(bid)
    if st is None or not st.segments:
        return
    scene.draw_paths(st)
    block = scene.blocks[bid]
    T_tcp_block: np.ndarray | None = None
    frame_dt = 1.0 / fps
    for seg in st.segments:
        if seg.skill == "transport" and T_tcp_block is None:  # held from here: where the grasp left it
            T_tcp_block = np.linalg.inv(fk(seg.q[0]) @ scene.arm.T_flange_tcp) @ scene._pose(bid, k - 1)
        carry = T_tcp_block if seg.skill == "transport" else None
        last_t = None
        for i in range(len(seg.t)):
            t = float(seg.t[i])
            if last_t is not None and t - last_t < frame_dt * speed and i < len(seg.t) - 1:
                continue
            if last_t is not None:
                rec.insert_sleep((t - last_t) / speed)
            last_t = t
            _pose_arm(scene, block, seg.q[i], carry)
    # Closed-loop placing (simulation) runs no planned trajectory: glide down to the pose the block was seen at
    # (joints by IK, the block held), then up to where the arm stood after the placement, the block left there.
    q_last = np.asarray(st.segments[-1].q[-1], dtype=float)
    placed = scene._pose(bid, k)
    if T_tcp_block is None or st.q is None or np.max(np.abs(st.q - q_last)) < 1e-3:
        return
    sols = ik_tcp(placed @ np.linalg.inv(T_tcp_block), scene.arm.T_flange_tcp, seed=q_last).solutions
    q_release = min(sols, key=lambda q: float(np.max(np.abs(q - q_last))), default=None)
    if q_release is None or np.max(np.abs(q_release - q_last)) > 1.0:  # no near solution: jump, as recorded
        return
    frames = max(2, int(round(PLACE_GLIDE_S / 2 * fps)))
    for a, b, carry in ((q_last, q_release, T_tcp_block), (q_release, st.q, None)):
        for f in range(1, frames + 1):
            rec.insert_sleep(PLACE_GLIDE_S / 2 / frames / speed)
            _pose_arm(scene, block, a + (b - a) * f / frames, carry)
        block.position, block.wxyz = placed[:3, 3], _wxyz(placed)


def _pose_arm(scene: BuildScene, block: Any, q: np.ndarray, carry: np.ndarray | None) -> None:
    with scene.server.atomic():
        scene.arm.set(q)
        if carry is not None:
            T = fk(q) @ scene.arm.T_flange_tcp @ carry
            block.position, block.wxyz = T[:3, 3], _wxyz(T)


def replay_html(data: ViewData, *, speed: float = 1.0, hold_s: float = HOLD_S, fps: float = FPS) -> str:
    """The self-contained HTML page playing ``data`` back (see the module's text); ``speed``: times real time."""
    server, scene = open_viewer(data, port=_free_port())
    try:
        top = max(float(data.structure.world_pose(b)[2, 3]) for b in data.structure.ids)
        look = np.mean([data.structure.world_pose(b)[:3, 3] for b in data.structure.ids], axis=0)
        caption = server.scene.add_label("/caption", _caption(data, 0), position=(look[0], look[1], top + 0.25),
                                         font_screen_scale=1.2)  # fmt: skip
        scene.show(0)
        rec = server.get_scene_serializer()
        rec.insert_sleep(hold_s)
        for k in range(1, len(data.order) + 1):
            caption.text = _caption(data, k, done=False)
            _animate_step(scene, rec, k, speed, fps)
            scene.show(k)
            caption.text = _caption(data, k)
            rec.insert_sleep(hold_s)
        html: str = rec.as_html(dark_mode=False)
        return html
    finally:
        scene.close()
        with contextlib.redirect_stdout(io.StringIO()):  # viser says "Server stopped"; the CLI says what it wrote
            server.stop()


def write_replay_html(data: ViewData, path: Path, **kw: Any) -> Path:
    """Write :func:`replay_html` to ``path`` atomically; returns the path."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(replay_html(data, **kw), encoding="utf-8")
    tmp.replace(path)
    return path
