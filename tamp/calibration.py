"""The calibration file that ``python -m tamp.calibrate`` writes and builds read (the paper's section IV-C).

See :mod:`tamp.calibrate` for the measurement and the file's fields.  A
build (``python -m tamp.build``) reads it with :func:`load_calibration` and
moves its tables with :func:`apply_calibration`.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import cast

import numpy as np

from tamp.errors import TampError, did_you_mean
from tamp.scene import Scene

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
