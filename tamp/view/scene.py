"""The viser scene of a structure and its build: tables, blocks, the arm, TCP paths and the side panels.

:class:`BuildScene` draws a :class:`tamp.view.data.ViewData` into a
``viser.ViserServer`` and keeps it in step with the step slider: at step *k*
the first *k* blocks of the construction order stand where they were seen
after their placement (at their targets where nothing was seen), the others
wait in their pickup pockets; the arm stands where step *k* left it and the
TCP paths of step *k*'s skills are drawn.  "Play step" moves the arm along
them.  Block colours: :data:`PLANNED_RGB` for a planned block, from green
(on target) to red (:data:`RED_AT_MM` off, or failed) for a measured one;
pending blocks are :data:`PENDING_RGB`.

Frames: world = robot base frame, z up.  Units: metres, radians.
"""

from __future__ import annotations

import base64
import contextlib
import io
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pybullet as p
import trimesh

from robots.assembly import load_robot
from robots.kinematics import fk
from robots.models import GRIPPERS
from tamp.errors import SpecError
from tamp.graph import compile_graph, to_png
from tamp.scene import Table
from tamp.structure import Structure
from tamp.view.data import Step, ViewData
from tamp.world import HOME_Q

PLANNED_RGB = (232, 136, 40)
"""Colour of a block whose placement is planned, not measured (an orange; every other block of the order a
shade darker, :data:`PLANNED_ALT_RGB`, so that neighbours stand apart)."""
PLANNED_ALT_RGB = (206, 104, 28)
PENDING_RGB = (196, 186, 170)
"""Colour of a block still waiting in its pickup pocket."""
TABLE_RGB = (150, 150, 150)
TARGET_RGB = (90, 100, 125)
"""Colour of the wireframe outline of a target not yet reached (a slate grey, apart from the blocks' colours)."""
RED_AT_MM = 5.0
"""A measured block this far (mm) from its target, or a failed one, is drawn red; on target green."""
EDGE_RGB = {"support": (40, 90, 220), "approach": (200, 60, 160), "after": (30, 160, 60)}
PATH_RGB = {"grasp": (150, 60, 210), "transport": (40, 90, 220)}
"""TCP path colours per skill (purple, blue: apart from the blocks' greens, yellows, reds and oranges)."""
GRIPPER = "rh_p12_rn"


def error_rgb(pos_err_mm: float | None, success: bool | None) -> tuple[int, int, int]:
    """Colour of a measured block: green on target, yellow halfway to :data:`RED_AT_MM`, red at it or failed."""
    if pos_err_mm is None:
        return PLANNED_RGB
    if success is False:
        return (220, 40, 40)
    f = min(max(pos_err_mm / RED_AT_MM, 0.0), 1.0)
    return (int(40 + 180 * min(1.0, 2 * f)), int(180 - 140 * max(0.0, 2 * f - 1)), 40)


def _wxyz(T: np.ndarray) -> np.ndarray:
    q = trimesh.transformations.quaternion_from_matrix(T)  # w, x, y, z
    return np.asarray(q, dtype=float)


def block_mesh(structure: Structure, block_id: str) -> trimesh.Trimesh:
    """The block's shape (the union of its convex parts' hulls) in the block frame."""
    parts = [trimesh.convex.convex_hull(part.vertices) for part in structure.block(block_id).type.parts]
    mesh = trimesh.util.concatenate(parts)
    assert isinstance(mesh, trimesh.Trimesh)  # (concatenating meshes gives a mesh)
    return mesh


class _Arm:
    """The arm's link visuals, posed by forward kinematics in a private PyBullet client (no window)."""

    def __init__(self, server: Any) -> None:
        self.client = p.connect(p.DIRECT)
        self.robot = load_robot(self.client, gripper=GRIPPER)
        self.T_flange_tcp = GRIPPERS[GRIPPER].T_flange_tcp
        self.frames: dict[int, Any] = {}
        for k, v in enumerate(p.getVisualShapeData(self.robot.body, physicsClientId=self.client)):
            link, geom, dims, pos, orn, rgba = v[1], v[2], v[3], v[5], v[6], v[7]
            if geom == p.GEOM_CYLINDER:
                mesh = trimesh.creation.cylinder(radius=dims[1], height=dims[0], sections=24)
            elif geom == p.GEOM_BOX:
                mesh = trimesh.creation.box(extents=dims[:3])
            elif geom == p.GEOM_SPHERE:
                mesh = trimesh.creation.icosphere(radius=dims[0])
            else:
                continue
            frame = self.frames.get(link)
            if frame is None:
                frame = self.frames[link] = server.scene.add_frame(f"/arm/link{link + 1}", show_axes=False)
            server.scene.add_mesh_simple(
                f"/arm/link{link + 1}/v{k}", mesh.vertices, mesh.faces,
                color=tuple(int(255 * c) for c in rgba[:3]), position=pos, wxyz=(orn[3], orn[0], orn[1], orn[2]),
            )  # fmt: skip

    def set(self, q: np.ndarray) -> None:
        self.robot.set_arm(np.asarray(q, dtype=float))
        for link, frame in self.frames.items():
            if link < 0:
                continue  # the base stays at the world origin
            # The URDF link frame (not the inertial one): the visuals' origins are given in it.
            st = p.getLinkState(self.robot.body, link, computeForwardKinematics=True, physicsClientId=self.client)
            pos, orn = st[4], st[5]
            frame.position = np.asarray(pos)
            frame.wxyz = np.asarray((orn[3], orn[0], orn[1], orn[2]))

    def tcp(self, q: np.ndarray) -> np.ndarray:
        """TCP positions (N, 3, world) of joint rows ``q`` (N, 6)."""
        return np.array([(fk(row) @ self.T_flange_tcp)[:3, 3] for row in np.atleast_2d(q)])

    def close(self) -> None:
        if p.isConnected(self.client):
            p.disconnect(self.client)


class BuildScene:
    """The scene and panels of ``data`` on ``server``; :meth:`show` moves to a step, :meth:`refresh` redraws."""

    def __init__(self, server: Any, data: ViewData) -> None:
        self.server = server
        self.data = data
        self.lock = threading.RLock()
        s = data.structure
        server.gui.configure_theme(control_width="large", dark_mode=False, show_share_button=False)
        server.scene.set_up_direction("+z")
        # No image-based lighting and no shadows: a software WebGL (a headless browser, a VM) renders in seconds.
        server.scene.configure_environment_map(hdri=None)
        server.scene.configure_default_lights(enabled=True, cast_shadow=False)
        server.scene.add_light_ambient("/ambient", intensity=0.6)
        self._tables()
        self.blocks: dict[str, Any] = {}
        self.ghosts: dict[str, Any] = {}
        for bid in s.ids:
            mesh = block_mesh(s, bid)
            self.blocks[bid] = server.scene.add_mesh_simple(f"/blocks/{bid}", mesh.vertices, mesh.faces,
                                                            color=PLANNED_RGB, flat_shading=True)  # fmt: skip
            T = s.world_pose(bid)
            self.ghosts[bid] = server.scene.add_mesh_simple(
                f"/targets/{bid}", mesh.vertices, mesh.faces, color=TARGET_RGB, wireframe=True,
                position=T[:3, 3], wxyz=_wxyz(T),
            )  # fmt: skip
        self.arm = _Arm(server)
        self.paths: list[Any] = []
        self.graph = compile_graph(s)
        self._edges = self._edge_segments()
        self._gui()
        self.step = len(data.order)
        self.show(self.step)

    # --- the static scene -------------------------------------------------------------------------
    def _tables(self) -> None:
        s = self.data.structure
        T_place = s.scene.T_world_place
        for name, table, T in (("place_table", s.scene.place_table, T_place),
                               ("pickup_table", s.scene.pickup_table, np.eye(4))):  # fmt: skip
            assert isinstance(table, Table)
            c = T[:3, :3] @ np.array(table.center) + T[:3, 3] - T[:3, 2] * table.thickness / 2
            self.server.scene.add_box(f"/{name}", color=TABLE_RGB, position=c, wxyz=_wxyz(T),
                                      dimensions=(table.size[0], table.size[1], table.thickness))  # fmt: skip
        self.server.scene.add_grid("/floor", width=4.0, height=4.0, cell_size=0.25, section_size=1.0,
                                   position=(0.3, -0.3, -0.3))  # fmt: skip

    def _edge_segments(self) -> Any:
        s = self.data.structure
        segs, cols = [], []
        for u, v, d in self.graph.edges(data=True):
            kinds = d.get("kinds") or d.get("kind") or ()
            kind = next((k for k in ("support", "after", "approach") if k in kinds), "approach")
            a, b = s.world_pose(u.block_id)[:3, 3], s.world_pose(v.block_id)[:3, 3]
            segs.append([a, b])
            cols.append([EDGE_RGB[kind], EDGE_RGB[kind]])
        if not segs:
            return None
        return self.server.scene.add_line_segments("/graph", np.array(segs), np.array(cols, dtype=np.uint8),
                                                   thickness=3.0, thickness_units="screen", visible=False)  # fmt: skip

    # --- the panels -------------------------------------------------------------------------------
    def _gui(self) -> None:
        g = self.server.gui
        n = len(self.data.order)
        self.title = g.add_markdown(f"**{self.data.summary()}**")
        self.slider = g.add_slider("step", min=0, max=max(n, 1), step=1, initial_value=n,
                                   hint="construction order: blocks placed so far", disabled=n == 0)  # fmt: skip
        self.play = g.add_button("play step", hint="move the arm along this step's skills", icon=None)
        self.show_edges = g.add_checkbox("dependency edges (3-D)", False)
        self.show_ghosts = g.add_checkbox("target outlines", True)
        self.step_md = g.add_markdown("")
        with g.add_folder("blocks", expand_by_default=True):
            self.table_md = g.add_markdown("")
        with g.add_folder("dependency graph", expand_by_default=False):
            with tempfile.TemporaryDirectory() as tmp:  # inline: a blob URL of a folded panel can be gone
                png = to_png(self.graph, Path(tmp) / "graph.png", dpi=60).read_bytes()
            g.add_html(f'<img style="width:100%" alt="dependency graph" '
                       f'src="data:image/png;base64,{base64.b64encode(png).decode()}">')  # fmt: skip
            g.add_markdown("support (blue), approach (magenta), after (green) edges; a → b: a first")

        self.slider.on_update(lambda _: self.show(int(self.slider.value)))
        self.play.on_click(lambda _: self._play_in_background())
        self.show_edges.on_update(lambda _: self._toggle_edges())
        self.show_ghosts.on_update(lambda _: self.show(self.step))

    def _play_in_background(self) -> None:
        threading.Thread(target=self.play_step, args=(int(self.slider.value),), daemon=True).start()

    def _toggle_edges(self) -> None:
        if self._edges is not None:
            self._edges.visible = bool(self.show_edges.value)

    def _outcome_table(self) -> str:
        o = self.data.outcomes
        rows = ["| # | block | ok | err mm | deg | tries | controller | reason |", "|---|---|---|---|---|---|---|---|"]
        for i, bid in enumerate(self.data.order):
            b = o.get(bid)
            if b is None:
                rows.append(f"| {i + 1} | {bid} | planned | | | | | |")
                continue
            ctrl = next((sk.get("controller") for sk in b.get("skills", []) if sk.get("name") == "place"), None)
            err, deg = b.get("pos_err_mm"), b.get("rot_err_deg")
            rows.append(
                f"| {i + 1} | {bid} | {'yes' if b.get('success') else 'no'} | {'-' if err is None else f'{err:.2f}'} "
                f"| {'-' if deg is None else f'{deg:.2f}'} | {b.get('attempts', '')} | {ctrl or ''} "
                f"| {b.get('reason', '')} |"
            )
        return "\n".join(rows)

    # --- moving through the steps -----------------------------------------------------------------
    def _pose(self, bid: str, k: int) -> np.ndarray:
        """Where block ``bid`` is after step ``k``: seen then, else at its target (placed) or in its pocket."""
        s, order = self.data.structure, self.data.order
        placed = order[:k]
        if bid not in placed:
            return s.pocket_pose(bid)
        for later in reversed(placed):
            st = self.data.steps.get(later)
            if st is not None and bid in st.observed:
                return st.observed[bid]
            if later == bid:
                break
        st = self.data.steps.get(bid)
        return np.asarray(st.pose if st is not None and st.pose is not None else s.world_pose(bid), dtype=float)

    def _q_after(self, k: int) -> np.ndarray:
        for bid in reversed(self.data.order[:k]):
            st = self.data.steps.get(bid)
            if st is not None and st.q is not None:
                return st.q
            if st is not None and st.segments:
                return np.asarray(st.segments[-1].q[-1], dtype=float)
        return np.asarray(HOME_Q, dtype=float)

    def show(self, k: int) -> None:
        """Show the scene after step ``k`` (0: nothing placed) of the construction order."""
        with self.lock, self.server.atomic():
            d = self.data
            k = max(0, min(int(k), len(d.order)))
            self.step = k
            placed = set(d.order[:k])
            shade = {b: PLANNED_ALT_RGB if i % 2 else PLANNED_RGB for i, b in enumerate(d.order)}
            for bid, h in self.blocks.items():
                T = self._pose(bid, k)
                h.position, h.wxyz = T[:3, 3], _wxyz(T)
                o = d.outcomes.get(bid)
                if bid not in placed:
                    h.color = PENDING_RGB
                elif o is None:
                    h.color = shade[bid]
                else:
                    h.color = error_rgb(o.get("pos_err_mm_at_place", o.get("pos_err_mm")), o.get("success"))
                self.ghosts[bid].visible = bool(self.show_ghosts.value) and bid not in placed
            self.arm.set(self._q_after(k))
            cur = d.order[k - 1] if k > 0 else None
            st = d.steps.get(cur) if cur is not None else None
            self.draw_paths(st)
            self.step_md.content = self._step_text(cur, st)
            self.table_md.content = self._outcome_table()
            self.title.content = f"**{d.summary()}**"
            if int(self.slider.value) != k:
                self.slider.value = k

    def draw_paths(self, st: Step | None) -> None:
        """Draw the TCP paths of step ``st``'s trajectories (none for None), in place of those shown."""
        with self.lock:
            for h in self.paths:
                h.remove()
            self.paths = []
            for i, seg in enumerate(st.segments if st is not None else []):
                pts = self.arm.tcp(seg.q)
                if len(pts) >= 2:
                    self.paths.append(self.server.scene.add_spline_catmull_rom(
                        f"/paths/{i}", pts, color=PATH_RGB.get(seg.skill, (20, 20, 20)), thickness=3.0,
                        thickness_units="screen",
                    ))  # fmt: skip

    def _step_text(self, bid: str | None, st: Step | None) -> str:
        if bid is None:
            return "step 0: nothing placed yet"
        d = self.data
        k = d.order.index(bid) + 1
        t = d.structure.block(bid).type.name
        preds = sorted(u.block_id for u, v in self.graph.edges if v.block_id == bid)
        text = f"step {k}/{len(d.order)}: **{bid}** ({t}); after: {', '.join(preds) or 'nothing'}"
        if st is not None and st.segments:
            dur = sum(float(s.t[-1]) for s in st.segments)
            text += f"  \narm: {len(st.segments)} trajectories, {dur:.1f} s (grasp purple, transport blue)"
        return text

    def refresh(self, latest: str | None = None) -> None:
        """Redraw after new data (live mode): the slider follows the latest placed block."""
        with self.lock:
            n = len(self.data.order)
            self.slider.max = max(n, 1)
            k = sum(1 for b in self.data.order if b in self.data.outcomes)
            if latest is not None and latest in self.data.order and latest not in self.data.outcomes:
                k = self.data.order.index(latest) + 1  # in progress: show its paths, the arm where it is going
            self.show(k)

    def play_step(self, k: int, *, speed: float = 2.0) -> None:
        """Move the arm along step ``k``'s joint paths at ``speed`` times real time."""
        if not 0 < k <= len(self.data.order):
            return
        st = self.data.steps.get(self.data.order[k - 1])
        if st is None:
            return
        for seg in st.segments:
            t0 = time.perf_counter()
            for i in range(len(seg.t)):
                wait = seg.t[i] / speed - (time.perf_counter() - t0)
                if wait > 0:
                    time.sleep(wait)
                with self.lock:
                    self.arm.set(seg.q[i])
        with self.lock:
            self.arm.set(self._q_after(k))

    def close(self) -> None:
        self.arm.close()


def decode_recording(blob: bytes) -> dict[str, Any]:
    """A viser recording (``StateSerializer.serialize()``, what ``--html`` embeds) as a dict: ``durationSeconds``,
    ``messages`` (a list of [time s, message dict]), ``viserVersion``; binary buffers are left out."""
    import msgspec
    import zstandard

    inner = zstandard.ZstdDecompressor().decompress(blob[8:], max_output_size=int.from_bytes(blob[:8], "little"))
    n = int.from_bytes(inner[:8], "little")
    out: dict[str, Any] = msgspec.msgpack.decode(inner[8 : 8 + n])
    return out


def scene_state(server: Any) -> dict[str, dict[str, Any]]:
    """The scene as a browser connecting now would get it: per node name its latest ``position``, ``wxyz``,
    ``color`` (RGB) and ``visible``, where the server has said them.

    Read from viser's own scene snapshot (``get_scene_serializer``: what it
    sends a new client, the GUI left out), decoded from its file format (zstd,
    then msgpack), so no browser is needed.  For tests and debugging.
    """
    state: dict[str, dict[str, Any]] = {}
    for _t, m in decode_recording(server.get_scene_serializer().serialize())["messages"]:
        name = m.get("name")
        if not isinstance(name, str):
            continue
        node = state.setdefault(name, {})
        kind = m["type"]
        if kind == "SetPositionMessage":
            node["position"] = np.asarray(m["position"], dtype=float)
        elif kind == "SetOrientationMessage":
            node["wxyz"] = np.asarray(m["wxyz"], dtype=float)
        elif kind == "SetSceneNodeVisibilityMessage":
            node["visible"] = bool(m["visible"])
        elif kind == "SceneNodeUpdateMessage" and "color" in m["updates"]:
            node["color"] = tuple(int(c) for c in m["updates"]["color"])
        elif isinstance(m.get("props"), dict) and "color" in m["props"]:  # the node made (anew): its first colour
            node["color"] = tuple(int(c) for c in m["props"]["color"])
    return state


def camera_for(structure: Structure) -> tuple[np.ndarray, np.ndarray]:
    """(look-at point, camera position), world, m: the structure's middle, seen from the front right above."""
    pts = np.vstack([(structure.world_pose(b)[:3, :3] @ structure.block(b).type.bbox_vertices().T).T
                     + structure.world_pose(b)[:3, 3] for b in structure.ids])  # fmt: skip
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    look = (lo + hi) / 2
    dist = max(1.1, 2.6 * float(np.max(hi - lo)))
    direction = np.array([0.75, 0.5, 0.45])
    return look, look + dist * direction / np.linalg.norm(direction)


def open_viewer(data: ViewData, *, port: int = 8080, host: str = "127.0.0.1") -> tuple[Any, BuildScene]:
    """Start a viser server on ``host``:``port`` (the next free port if taken) showing ``data``.

    Returns (server, scene); stop with ``server.stop()`` and ``scene.close()``.
    Raises ``SpecError`` with the install command when viser is missing.
    """
    try:
        import viser
    except ImportError:
        raise SpecError('the viewer needs viser: pip install -e ".[view]"') from None
    with contextlib.redirect_stdout(io.StringIO()):  # viser prints a banner; the CLI says the URL itself
        server = viser.ViserServer(host=host, port=port, verbose=False)
    look, eye = camera_for(data.structure)
    server.initial_camera.look_at = tuple(look)
    server.initial_camera.position = tuple(eye)
    server.initial_camera.up = (0.0, 0.0, 1.0)
    try:
        return server, BuildScene(server, data)
    except Exception:
        server.stop()
        raise
