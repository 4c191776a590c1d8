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
import datetime as _dt
import math
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from tamp.backends.ur10 import UR10Backend
from tamp.backends.ur10_config import GRIPPER_DRIVERS, default_config_path, load_ur10_config
from tamp.build import resolve_spec
from tamp.calibration import (  # re-exported: the file format lives there, the measurement here
    CALIBRATION_VERSION,
    CORNERS,
    TABLES,
    TableCalibration,
    apply_calibration,
    calibration_to_dict,
    corner_position,
    corner_signs,
    default_calibration_path,
    load_calibration,
    nearest_corner,
    nominal_tables,
    save_calibration,
    table_center,
)
from tamp.errors import TampError
from tamp.scene import Scene
from tamp.spec import load_spec

__all__ = [
    "TABLES",
    "CORNERS",
    "CALIBRATION_VERSION",
    "default_calibration_path",
    "TableCalibration",
    "corner_signs",
    "table_center",
    "corner_position",
    "nominal_tables",
    "nearest_corner",
    "calibration_to_dict",
    "save_calibration",
    "load_calibration",
    "apply_calibration",
    "main",
    "measure_table",
]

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
    status = _main(argv)
    ur10 = sys.modules.get("tamp.backends.ur10.connection")
    if argv is None and ur10 is not None:  # the command line: see tamp.build.main
        ur10.exit_status(status)
    return status


def _main(argv: Sequence[str] | None) -> int:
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
