"""Calibrate the table positions with the robot (the paper's section IV-C).

    python -m tamp.calibrate --backend ur10 [--host H] [--robot-config PATH]
        [--out PATH] [--table place|pickup ...] [--corner nearest|+x+y|+x-y|-x+y|-x-y]
        [--spec SPEC] [--height-above M]

The tables are not fixed to the floor, but the robot's base constrains their
orientation (figure 9), so one corner fixes each table.  For every table the
arm is put in teach mode (``teachMode``); the operator moves the TCP by hand
directly above the named corner of the table top and presses Enter; the TCP
position is read (the measured joints through this library's kinematics and
the gripper's TCP offset, so the pendant's TCP setting does not matter), and
the table's centre follows from the corner, the table size and the assumed
yaw.  The result goes into a calibration file that scenes read
(:func:`load_calibration`, :func:`apply_calibration`).

Calibration file (YAML; metres and radians, world frame = UR base frame)::

    version: 1
    frame: ur_base
    robot: 192.168.1.10        # controller the measurement came from
    tcp: schunk_egh            # gripper whose TCP was held over the corners
    tables:
      place:                   # or pickup
        corner: +x-y           # measured corner: signs along the table's own x, y axes
        measured: [x, y, z]    # TCP position when Enter was pressed
        height_above: 0.0      # how far the TCP was above the table top
        size: [0.8, 0.8]       # table top extents along its x, y axes
        yaw: 0.0               # table x axis about world z (assumed, not measured)
        center: [x, y, z]      # centre of the table top (derived)
        pose: [[4x4]]          # table-top frame in the world (origin at center, z up)
        measured_at: 2024-01-01T12:00:00+00:00

``center`` of the place table is the place frame's origin
(:attr:`tamp.scene.Scene.place_position`); that of the pickup table is
:attr:`tamp.scene.Table.center` of ``Scene.pickup_table``.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime as _dt
import math
import os
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import cast

import numpy as np

from tamp.backends.ur10 import UR10Backend
from tamp.backends.ur10_config import GRIPPER_DRIVERS, default_config_path, load_ur10_config
from tamp.build import resolve_spec
from tamp.errors import TampError, did_you_mean
from tamp.scene import Scene
from tamp.spec import load_spec

TABLES = ("pickup", "place")
CORNERS = ("+x+y", "+x-y", "-x+y", "-x-y")
CALIBRATION_VERSION = 1


def default_calibration_path(env: Mapping[str, str] = os.environ) -> Path:
    """``$XDG_CONFIG_HOME/tamp/calibration.yaml`` (default ``~/.config/tamp/calibration.yaml``)."""
    base = env.get("XDG_CONFIG_HOME") or str(Path.home() / ".config")
    return Path(base) / "tamp" / "calibration.yaml"


@dataclass(frozen=True)
class TableCalibration:
    """One calibrated table (see the module doc for the fields; metres, radians, world frame)."""

    name: str
    corner: str
    measured: tuple[float, float, float]
    size: tuple[float, float]
    yaw: float = 0.0
    height_above: float = 0.0
    measured_at: str = ""

    @property
    def center(self) -> tuple[float, float, float]:
        """Centre of the table top (m, world)."""
        return table_center(self.measured, self.corner, self.size, yaw=self.yaw, height_above=self.height_above)

    @property
    def pose(self) -> np.ndarray:
        """Table-top frame (4x4) in the world: origin at the centre, x along the table's x axis, z up."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        T = np.eye(4)
        T[:2, :2] = [[c, -s], [s, c]]
        T[:3, 3] = self.center
        return T


def corner_signs(corner: str) -> tuple[int, int]:
    """(+1|-1, +1|-1) of a corner name such as ``+x-y``; ``TampError`` for an unknown name."""
    if corner not in CORNERS:
        raise TampError(f"unknown table corner {corner!r}{did_you_mean(corner, CORNERS)}; known: {', '.join(CORNERS)}")
    return (1 if corner[0] == "+" else -1), (1 if corner[2] == "+" else -1)


def table_center(
    corner_position: Sequence[float],
    corner: str,
    size: Sequence[float],
    *,
    yaw: float = 0.0,
    height_above: float = 0.0,
) -> tuple[float, float, float]:
    """Centre of a table top (m, world) from the position of one of its corners.

    ``corner`` names the corner by its signs along the table's own x and y
    axes (``+x-y``: the corner at +x/2, -y/2 of the centre); ``size`` is the
    top's (x, y) extent, ``yaw`` the table x axis about world z (rad) and
    ``height_above`` how far above the top the corner point was (m).
    """
    sx, sy = corner_signs(corner)
    c, s = math.cos(yaw), math.sin(yaw)
    dx, dy = -sx * size[0] / 2.0, -sy * size[1] / 2.0
    x = corner_position[0] + c * dx - s * dy
    y = corner_position[1] + s * dx + c * dy
    return (float(x), float(y), float(corner_position[2] - height_above))


def corner_position(center: Sequence[float], corner: str, size: Sequence[float], *, yaw: float = 0.0) -> np.ndarray:
    """Position (m, world) of a table top's corner: the inverse of :func:`table_center` (height 0)."""
    sx, sy = corner_signs(corner)
    c, s = math.cos(yaw), math.sin(yaw)
    dx, dy = sx * size[0] / 2.0, sy * size[1] / 2.0
    return np.array([center[0] + c * dx - s * dy, center[1] + s * dx + c * dy, center[2]])


def nominal_tables(scene: Scene) -> dict[str, tuple[tuple[float, float, float], tuple[float, float], float]]:
    """(centre, size, yaw) of each table of a :class:`tamp.scene.Scene`, in the world frame."""
    yaw = math.radians(scene.place_rotation_deg[2])
    # cast: the scene's positions have 3 entries and its table sizes 2.
    return {
        "place": cast(
            "tuple[tuple[float, float, float], tuple[float, float], float]",
            (tuple(float(v) for v in scene.place_position), tuple(scene.place_table_size), yaw),
        ),
        "pickup": cast(
            "tuple[tuple[float, float, float], tuple[float, float], float]",
            (tuple(float(v) for v in scene.pickup_table.center), tuple(scene.pickup_table.size), 0.0),
        ),
    }


def nearest_corner(center: Sequence[float], size: Sequence[float], yaw: float = 0.0) -> str:
    """The corner of a table top closest to the robot base (the world origin), in the xy plane."""
    return min(CORNERS, key=lambda k: float(np.hypot(*corner_position(center, k, size, yaw=yaw)[:2])))


# -- the file ----------------------------------------------------------------------


def calibration_to_dict(tables: Mapping[str, TableCalibration], *, robot: str, tcp: str) -> dict:
    """The YAML document of a calibration (see the module doc)."""
    out = {}
    for name, tc in tables.items():
        out[name] = {
            "corner": tc.corner,
            "measured": [round(v, 6) for v in tc.measured],
            "height_above": tc.height_above,
            "size": [float(v) for v in tc.size],
            "yaw": tc.yaw,
            "center": [round(v, 6) for v in tc.center],
            "pose": [[round(float(v), 6) for v in row] for row in tc.pose],
            "measured_at": tc.measured_at,
        }
    return {"version": CALIBRATION_VERSION, "frame": "ur_base", "robot": robot, "tcp": tcp, "tables": out}


def save_calibration(path: str | os.PathLike, tables: Mapping[str, TableCalibration], *, robot: str, tcp: str) -> Path:
    """Write (or update: other tables already in the file are kept) a calibration file; returns its path."""
    import yaml

    p = Path(path).expanduser()
    merged: dict[str, TableCalibration] = {}
    if p.is_file():
        merged.update(load_calibration(p))
    merged.update(tables)
    doc = calibration_to_dict(merged, robot=robot, tcp=tcp)
    p.parent.mkdir(parents=True, exist_ok=True)
    head = "# Table calibration written by `python -m tamp.calibrate` (metres, radians, UR base frame).\n"
    tmp = p.with_suffix(p.suffix + ".tmp")
    tmp.write_text(head + yaml.safe_dump(doc, sort_keys=False, default_flow_style=None))
    tmp.replace(p)
    return p


def load_calibration(path: str | os.PathLike) -> dict[str, TableCalibration]:
    """The tables of a calibration file, by name; ``TampError`` naming the file and field when invalid."""
    import yaml

    p = Path(path).expanduser()
    try:
        doc = yaml.safe_load(p.read_text())
    except OSError as exc:
        raise TampError(f"{p}: cannot read the calibration file ({exc.strerror})") from None
    except yaml.YAMLError as exc:
        raise TampError(f"{p}: not valid YAML ({exc})") from None
    if (
        not isinstance(doc, dict)
        or doc.get("version") != CALIBRATION_VERSION
        or not isinstance(doc.get("tables"), dict)
    ):
        raise TampError(f"{p}: not a version-{CALIBRATION_VERSION} calibration file (needs 'version: 1' and 'tables:')")
    out: dict[str, TableCalibration] = {}
    for name, t in doc["tables"].items():
        if name not in TABLES:
            raise TampError(
                f"{p}: tables.{name}: unknown table{did_you_mean(str(name), TABLES)}; known: {', '.join(TABLES)}"
            )
        try:
            out[name] = TableCalibration(
                name=name,
                corner=str(t["corner"]),
                measured=tuple(float(v) for v in t["measured"]),  # type: ignore[arg-type]
                size=tuple(float(v) for v in t["size"]),  # type: ignore[arg-type]
                yaw=float(t.get("yaw", 0.0)),
                height_above=float(t.get("height_above", 0.0)),
                measured_at=str(t.get("measured_at", "")),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise TampError(f"{p}: tables.{name}: missing or invalid field ({exc})") from None
        corner_signs(out[name].corner)
        if len(out[name].measured) != 3 or len(out[name].size) != 2:
            raise TampError(f"{p}: tables.{name}: 'measured' needs 3 numbers and 'size' 2")
    return out


def apply_calibration(scene: Scene, tables: Mapping[str, TableCalibration]) -> Scene:
    """A copy of ``scene`` with its tables moved to their calibrated centres.

    The place table's centre becomes the place frame's origin (so the
    structure moves with its table); the pickup table keeps its size and
    thickness.  Yaw and size stay those of the scene.
    """
    if "place" in tables:
        scene = dataclasses.replace(scene, place_position=tables["place"].center)
    if "pickup" in tables:
        scene = dataclasses.replace(
            scene, pickup_table=dataclasses.replace(scene.pickup_table, center=tables["pickup"].center)
        )
    return scene


# -- measuring ---------------------------------------------------------------------


def measure_table(
    backend: UR10Backend,
    name: str,
    *,
    corner: str,
    size: Sequence[float],
    yaw: float,
    height_above: float = 0.0,
    ask: Callable[[str], str] | None = None,
    say: Callable[[str], None] = print,
) -> TableCalibration:
    """Teach mode, wait for Enter, read the TCP: one table's calibration.

    The arm is free-driven by hand between the prompt and Enter; teach mode
    ends before this returns (also on an error or Ctrl-C).  ``ask`` defaults
    to :func:`input`.
    """
    corner_signs(corner)
    ask = ask or input
    with backend.teach_mode():
        say(
            f"[{name} table] Teach mode is on: move the TCP by hand directly above the {corner} corner of the "
            f"{name} table top ({height_above * 1000:.0f} mm above it), then press Enter."
        )
        ask("press Enter to record, Ctrl-C to abort: ")
        backend.check("calibration")
        pos = tuple(float(v) for v in backend.tcp_pose_at(backend.still_joint_positions())[:3, 3])
    stamp = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    return TableCalibration(name, corner, pos, (float(size[0]), float(size[1])), yaw, height_above, stamp)  # type: ignore[arg-type]


def make_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m tamp.calibrate",
        description="Calibrate the table positions: hold the TCP above one corner of each table (teach mode) "
        "and write the table poses into a calibration file that scenes read.",
    )
    p.add_argument("--backend", choices=("ur10",), default="ur10", help="the robot to measure with (default: ur10)")
    p.add_argument("--host", default=None, help="UR controller address (overrides the config file and $TAMP_UR_HOST)")
    p.add_argument(
        "--robot-config",
        type=Path,
        default=None,
        metavar="PATH",
        help=f"robot config YAML (default: {default_config_path()})",
    )
    p.add_argument(
        "--gripper-driver",
        choices=GRIPPER_DRIVERS,
        default=None,
        help="gripper on the flange, for its TCP offset (default: the robot config's)",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="PATH",
        help=f"calibration file (default: {default_calibration_path()})",
    )
    p.add_argument(
        "--table",
        action="append",
        choices=TABLES,
        default=None,
        help="table to calibrate; repeat for both (default: both)",
    )
    p.add_argument(
        "--corner",
        choices=("nearest", *CORNERS),
        default="nearest",
        help="corner to hold the TCP above, by its signs along the table's axes (default: the one nearest the robot)",
    )
    p.add_argument(
        "--spec",
        default=None,
        metavar="SPEC",
        help="take the nominal tables from this spec's scene (default: the default scene)",
    )
    p.add_argument(
        "--height-above",
        type=float,
        default=0.0,
        metavar="M",
        help="height of the TCP above the table top when recording (m, default 0)",
    )
    p.add_argument("--debug", action="store_true", help="show the full traceback of an error")
    return p


def _scene(spec: str | None) -> Scene:
    if spec is None:
        return Scene()
    return load_spec(resolve_spec(spec)).scene


def main(argv: Sequence[str] | None = None) -> int:
    """Run the calibration; returns the exit status (2 with one line on stderr for a ``TampError``)."""
    args = make_parser().parse_args(argv)
    try:
        return _run(args)
    except TampError as exc:
        if args.debug:
            raise
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("error: calibration aborted; nothing was written", file=sys.stderr)
        return 2


def _run(args: argparse.Namespace) -> int:
    if not math.isfinite(args.height_above) or not 0.0 <= args.height_above <= 0.5:
        raise TampError(f"--height-above: {args.height_above:g} m is outside [0, 0.5]")
    config = load_ur10_config(args.robot_config, overrides={"host": args.host, "gripper_driver": args.gripper_driver})
    nominal = nominal_tables(_scene(args.spec))
    out = args.out or default_calibration_path()
    names = list(dict.fromkeys(args.table or TABLES))
    tcp = config.gripper.driver
    if tcp == "none":
        print("note: no gripper configured; recording the flange (tool0) position", file=sys.stderr)
    results: dict[str, TableCalibration] = {}
    # The gripper itself is not needed, only its TCP offset (from the config's gripper model).
    with UR10Backend(config, gripper=None) as backend:
        for name in names:
            center, size, yaw = nominal[name]
            corner = nearest_corner(center, size, yaw) if args.corner == "nearest" else args.corner
            tc = measure_table(backend, name, corner=corner, size=size, yaw=yaw, height_above=args.height_above)
            results[name] = tc
            moved = np.asarray(tc.center) - np.asarray(center)
            print(
                f"{name} table: corner {corner} "
                f"at ({tc.measured[0]:.4f}, {tc.measured[1]:.4f}, {tc.measured[2]:.4f}) m; "
                f"centre ({tc.center[0]:.4f}, {tc.center[1]:.4f}, {tc.center[2]:.4f}) m, "
                f"{np.linalg.norm(moved) * 1000:.1f} mm from the nominal"
            )
    path = save_calibration(out, results, robot=config.host, tcp=tcp)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
