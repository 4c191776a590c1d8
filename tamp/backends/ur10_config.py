"""Connection settings of the real UR10: a typed config read once from YAML.

:class:`UR10Config` is read by :func:`load_ur10_config` from a YAML file
(``--robot-config PATH``, else ``$TAMP_UR_CONFIG``, else
``~/.config/tamp/ur10.yaml`` when it exists), then overridden by the
environment (``TAMP_UR_HOST``, ``TAMP_UR_SPEED_SCALING``, ``TAMP_GRIPPER``),
then by command-line flags (:func:`add_ur10_arguments`)::

    host: 192.168.1.10          # the UR controller
    speed_scaling: 0.25         # speed slider fraction set at connection, (0, 1]
    frequency: 125.0            # servoJ rate, Hz (CB3: 125, e-Series: 500)
    gripper:
      driver: schunk_egh        # schunk_egh | rh_p12_rn | none | fake
      host: null                # Schunk server (default: the robot host)
      port: 502                 # Modbus TCP port of the Schunk server
      serial_port: /dev/ttyUSB0 # RH-P12-RN (Dynamixel) serial device

Every field of :class:`UR10Config` and :class:`GripperConfig` may appear
(``yes`` only as a flag); unknown keys and bad values are errors naming the
file, the line and the key, or the variable or flag.  This module is the only
place the raw YAML is seen.  Units: metres, radians, seconds, hertz.

The file is read strictly: at most :data:`MAX_CONFIG_BYTES` of UTF-8 text,
each key given once, no YAML aliases (``*name``; so no "billion laughs"),
mappings and lists nested at most :data:`MAX_CONFIG_DEPTH` deep.  Each of
these is a one-line ``TampError``.

Values that relax a safety check are refused unless the same file (or an
``overrides`` entry) confirms them with ``allow_unsafe: true`` (see
:data:`SAFE_RANGES`): the watchdog off or under 1 Hz (``watchdog_hz: 0``),
``stale_data_s`` over 1 s, ``path_tolerance`` over 0.5 rad, ``tol_start``
over 0.05 rad and ``stop_deceleration`` under 1 rad/s^2.  The hard ranges
(e.g. ``speed_scaling`` in (0, 1], the controller's own maximum) hold even
then.  The config has no joint-speed, acceleration or joint-limit fields:
those come from :data:`robots.models.UR10` and cannot be widened here.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import yaml

from robots.models import GRIPPERS
from tamp.backends.grippers import SchunkRegisterMap
from tamp.errors import TampError, did_you_mean

DEFAULT_HOST = "192.168.1.10"  # a placeholder: set your controller's address in the config file
ENV_CONFIG = "TAMP_UR_CONFIG"
ENV_HOST = "TAMP_UR_HOST"
ENV_SPEED = "TAMP_UR_SPEED_SCALING"
ENV_GRIPPER = "TAMP_GRIPPER"
GRIPPER_DRIVERS = ("schunk_egh", "rh_p12_rn", "none", "fake")
MAX_CONFIG_BYTES = 64 * 1024
"""Largest robot config file read (bytes); a real one is well under 1 KiB."""
MAX_CONFIG_DEPTH = 16
"""Deepest nesting of mappings/lists in a robot config (the schema needs 3)."""


def default_config_path(env: Mapping[str, str] = os.environ) -> Path:
    """``$XDG_CONFIG_HOME/tamp/ur10.yaml`` (default ``~/.config/tamp/ur10.yaml``)."""
    base = env.get("XDG_CONFIG_HOME") or str(Path.home() / ".config")
    return Path(base) / "tamp" / "ur10.yaml"


# =============================================================================
# configuration
# =============================================================================


@dataclass(frozen=True)
class GripperConfig:
    """Which gripper driver, and how to reach its device.

    ``driver``: ``schunk_egh`` (Modbus TCP to the Schunk server on the control
    box at ``host:port``, unit ``unit``; ``host`` None means the robot's
    host), ``rh_p12_rn`` (Dynamixel 2.0 on ``serial_port`` at ``baudrate``,
    id ``dxl_id``), ``none`` (no gripper: a gripper command is an error) or
    ``fake`` (no gripper hardware, for the controller emulator or a dry run:
    gripper commands are accepted and only recorded, so a whole build runs
    -- arm motions only, the gripper is not actuated; see
    :class:`tamp.backends.ur10.FakeGripper`).  ``timeout`` (s) bounds one finger motion;
    ``registers`` overrides the assumed Schunk register map.
    """

    driver: str = "schunk_egh"
    host: str | None = None
    port: int = 502
    unit: int = 1
    serial_port: str = "/dev/ttyUSB0"
    baudrate: int = 57600
    dxl_id: int = 1
    timeout: float = 5.0
    registers: SchunkRegisterMap = SchunkRegisterMap()  # noqa: RUF009 - frozen, so sharing it is safe


@dataclass(frozen=True)
class UR10Config:
    """Connection and execution settings of the real arm.

    ``host``: controller address.  ``speed_scaling``: speed slider fraction
    set at connection ((0, 1]; None leaves the slider alone).
    ``frequency`` (Hz): servoJ/RTDE rate.  ``connect_timeout`` (s) bounds the
    reachability probe (TCP connect and RTDE version handshake; ur_rtde's own
    constructors have no timeout, the probe makes sure a controller answers
    first).  ``lookahead_time`` (s, 0.03 to 0.2) and ``gain`` (100 to 2000)
    are servoJ's.  ``margin`` (m): collision margin for validating a
    trajectory that does not carry its own (0: no contact; the planners'
    5 mm / 2 mm are theirs to certify).  ``tol_start`` (rad): allowed gap
    between a trajectory's start and the measured joints.  ``path_tolerance`` (rad):
    allowed tracking error on top of the servo lag (``lookahead_time`` times
    the joint speed).  ``settle_tolerance`` (rad) / ``settle_timeout`` (s):
    end-of-trajectory convergence.  ``stale_data_s``: age of the newest RTDE
    sample after which the connection counts as lost.  ``watchdog_hz``:
    ur_rtde watchdog minimum frequency while streaming (0: off).
    ``stop_deceleration`` (rad/s^2): used by ``servoStop``/``speedStop``/``stopJ``.
    ``preview``/``yes``: show each trajectory in the simulator first / skip
    the confirmation.  ``allow_unsafe``: accept values outside
    :data:`SAFE_RANGES` (a watchdog off, looser monitoring, softer stops).
    ``source``: where the host came from (for messages).

    Force-guarded placing (:meth:`tamp.backends.ur10.UR10Backend.descend_until_contact`,
    used by :class:`skills.place.PlaceSkill`): ``place_force_threshold`` (N)
    is the rise of the wrist force against the direction of the descent
    (``getActualTCPForce`` after ``zeroFtSensor``) that counts as contact;
    None turns guarded placing off (the place descends blind, as without a
    force/torque reading).  ``place_max_push`` (m): how far past the expected
    contact the descent may go before it stops without contact (then the
    block is not released).  ``place_force_limit`` (N): a reading above it
    during the descent stops the arm as a fault (``RobotStopped``); it must
    exceed the threshold.  ``place_speed`` (m/s): the TCP speed of the
    guarded descent (the stopping distance after the threshold is about one
    or two controller cycles at this speed).
    """

    host: str = DEFAULT_HOST
    speed_scaling: float | None = 0.25
    frequency: float = 125.0
    connect_timeout: float = 3.0
    lookahead_time: float = 0.1
    gain: float = 300.0
    margin: float = 0.0
    tol_start: float = 0.01
    path_tolerance: float = 0.1
    settle_tolerance: float = 0.005
    settle_timeout: float = 3.0
    stale_data_s: float = 0.5
    watchdog_hz: float = 10.0
    stop_deceleration: float = 4.0
    preview: bool = False
    yes: bool = False
    allow_unsafe: bool = False
    place_force_threshold: float | None = 10.0
    place_max_push: float = 0.005
    place_force_limit: float = 30.0
    place_speed: float = 0.01
    gripper: GripperConfig = GripperConfig()
    source: str = "the default"

    def __post_init__(self) -> None:
        t = self.place_force_threshold
        if t is not None and not t < self.place_force_limit:
            raise TampError(
                f"place_force_threshold {t:g} N must be below place_force_limit {self.place_force_limit:g} N "
                "(the guarded descent stops at the threshold; the limit is the fault above it)"
            )

    @property
    def host_hint(self) -> str:
        """Where to fix the host, for messages."""
        if self.source == "--host":
            return "the IP given with --host"
        if self.source == f"${ENV_HOST}":
            return f"the IP in ${ENV_HOST} (or --host / the robot config)"
        return f"the IP in {self.source} / --host / {ENV_HOST}"


_RANGES: dict[str, tuple[float, float]] = {
    "speed_scaling": (1e-3, 1.0),
    "frequency": (1.0, 1000.0),
    "connect_timeout": (0.05, 60.0),
    "lookahead_time": (0.03, 0.2),
    "gain": (100.0, 2000.0),
    "margin": (0.0, 0.1),
    "tol_start": (0.0, 0.5),
    "path_tolerance": (0.001, 3.2),
    "settle_tolerance": (1e-4, 0.1),
    "settle_timeout": (0.0, 60.0),
    "stale_data_s": (0.01, 10.0),
    "watchdog_hz": (0.0, 1000.0),
    "stop_deceleration": (0.1, 40.0),
    "timeout": (0.1, 120.0),
    "place_force_threshold": (1.0, 100.0),
    "place_max_push": (0.0005, 0.02),
    "place_force_limit": (2.0, 150.0),
    "place_speed": (0.001, 0.05),
}
"""Hard ranges of the float fields: a value outside is always an error."""

SAFE_RANGES: dict[str, tuple[float, float, str]] = {
    "watchdog_hz": (1.0, math.inf, "lets the arm run on for over 1 s after the command stream stops"),
    "stale_data_s": (0.0, 1.0, "notices a lost connection only after more than 1 s"),
    "path_tolerance": (0.0, 0.5, "lets a tracking error of over 0.5 rad go unnoticed"),
    "tol_start": (0.0, 0.05, "lets a trajectory start over 0.05 rad away from the measured joints"),
    "stop_deceleration": (1.0, math.inf, "makes a stop from full speed take over 2 s"),
    "place_max_push": (0.0, 0.01, "lets the guarded place push over 10 mm past the expected contact"),
    "place_force_limit": (0.0, 50.0, "lets the guarded place press on the structure with over 50 N"),
    "place_speed": (0.0, 0.02, "descends onto the structure faster than 20 mm/s (a longer stop after contact)"),
}
"""Fields whose value relaxes a safety check outside (low, high): (low, high, why).

Such a value needs ``allow_unsafe: true``; inside the hard :data:`_RANGES`
either way.
"""


def _short(value: Any) -> str:
    """``repr`` on one line, at most 60 characters."""
    r = " ".join(repr(value).split())
    return r if len(r) <= 60 else r[:57] + "..."


def _check_safe(name: str, value: Any, at: str, confirm: str) -> None:
    """Refuse a value outside :data:`SAFE_RANGES` (``at`` names it, ``confirm`` says how to confirm)."""
    if name not in SAFE_RANGES or not isinstance(value, (int, float)):
        return
    lo, hi, why = SAFE_RANGES[name]
    if lo <= value <= hi:
        return
    off = name == "watchdog_hz" and value == 0
    what = "turns the ur_rtde watchdog off and so" if off else "relaxes a safety check: it"
    bound = f">= {lo:g}" if value < lo else f"<= {hi:g}"
    raise TampError(f"{at}: {value:g} {what} {why}; use a value {bound}, or confirm with {confirm}")


class _StrictLoader(yaml.SafeLoader):
    """A ``SafeLoader`` that refuses aliases, duplicate keys and deep nesting.

    Errors are ``TampError`` naming ``source`` and the line.  Refusing
    aliases bounds the document to the size of the file (no alias bombs).
    """

    def __init__(self, text: str, source: str) -> None:
        super().__init__(text)
        self.source = source
        self._depth = 0

    def compose_node(self, parent: yaml.Node | None, index: Any) -> yaml.Node | None:
        event = self.peek_event()
        line = event.start_mark.line + 1
        if isinstance(event, yaml.AliasEvent):
            raise TampError(
                f"{self.source}:{line}: YAML alias *{event.anchor} is not allowed in the robot config; "
                "write the value out"
            )
        self._depth += 1
        try:
            if self._depth > MAX_CONFIG_DEPTH:
                raise TampError(
                    f"{self.source}:{line}: nested more than {MAX_CONFIG_DEPTH} levels deep; "
                    "the robot config is a mapping of a few levels"
                )
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def compose_mapping_node(self, anchor: Any) -> yaml.MappingNode:  # a str | None (types-PyYAML: a dict)
        node = super().compose_mapping_node(anchor)
        first: dict[str, int] = {}
        for k, _ in node.value:
            if not isinstance(k, yaml.ScalarNode) or k.value == "<<":
                continue
            line = k.start_mark.line + 1
            if k.value in first:
                raise TampError(
                    f"{self.source}:{line}: {k.value}: duplicate key (first given on line {first[k.value]}); "
                    "give each key once"
                )
            first[k.value] = line
        return node


def _key_lines(node: yaml.Node | None, prefix: tuple[str, ...] = ()) -> dict[tuple[str, ...], int]:
    """Line (1-based) of every mapping key in a composed YAML node tree."""
    out: dict[tuple[str, ...], int] = {}
    if isinstance(node, yaml.MappingNode):
        for k, v in node.value:
            path = prefix + (str(k.value),)
            out[path] = k.start_mark.line + 1
            out.update(_key_lines(v, path))
    return out


class _Where:
    """Names a field for error messages: ``FILE:LINE: key.path``."""

    def __init__(self, source: str, lines: Mapping[tuple[str, ...], int]):
        self.source, self.lines = source, lines

    def __call__(self, path: tuple[str, ...]) -> str:
        line = self.lines.get(path)
        at = f"{self.source}:{line}" if line else self.source
        return f"{at}: {'.'.join(path)}"


def _coerce(value: Any, typ: Any, path: tuple[str, ...], where: Callable[[tuple[str, ...]], str]) -> Any:
    name = path[-1]
    optional = typ in ("str | None", "float | None")
    if value is None and optional:
        return None
    base = typ.replace(" | None", "") if isinstance(typ, str) else typ
    try:
        if base == "bool":
            if not isinstance(value, bool):
                raise TypeError
            return value
        if base == "int":
            if isinstance(value, bool) or not isinstance(value, int):
                raise TypeError
            return value
        if base == "float":
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise TypeError
            try:
                v = float(value)
            except OverflowError:  # an integer too large for a float
                v = math.inf
            lo, hi = _RANGES.get(name, (-math.inf, math.inf))
            if not (math.isfinite(v) and lo <= v <= hi):
                raise TampError(f"{where(path)}: {v:g} is outside [{lo:g}, {hi:g}]")
            return v
        if base == "str":
            if not isinstance(value, str) or not value.strip():
                raise TypeError
            return value.strip()
    except TypeError:
        raise TampError(f"{where(path)}: expected {typ}, got {_short(value)}") from None
    raise AssertionError(f"unhandled field type {typ}")  # pragma: no cover - programming error


def _build(
    cls: type[Any], data: Any, prefix: tuple[str, ...], where: Callable[[tuple[str, ...]], str], base: Any = None
) -> Any:
    """A frozen dataclass ``cls`` from a YAML mapping, every key checked."""
    if not isinstance(data, Mapping):
        raise TampError(f"{where(prefix) if prefix else where.source}: expected a mapping, got {_short(data)}")  # type: ignore[attr-defined]
    fields = {f.name: f for f in dataclasses.fields(cls) if f.name != "source"}
    values: dict[str, Any] = {}
    for key, value in data.items():
        if key is True and not prefix:  # YAML 1.1 reads a bare `yes:` key as True
            key = "yes"
        path = prefix + (str(key),)
        if key == "yes" and not prefix:
            raise TampError(f"{where(path)}: confirmation can only be skipped on the command line (--yes)")
        if key not in fields:
            known = [k for k in fields if k != "yes"]
            raise TampError(f"{where(path)}: unknown key{did_you_mean(str(key), known)}; known: {', '.join(known)}")
        f = fields[key]
        if f.type in ("GripperConfig", "SchunkRegisterMap"):
            sub = {"GripperConfig": GripperConfig, "SchunkRegisterMap": SchunkRegisterMap}[f.type]
            values[key] = _build(sub, value, path, where)
        else:
            values[key] = _coerce(value, f.type, path, where)
    if "driver" in values and values["driver"] not in GRIPPER_DRIVERS:
        d = values["driver"]
        raise TampError(
            f"{where(prefix + ('driver',))}: unknown gripper driver {d!r}{did_you_mean(d, GRIPPER_DRIVERS)}; "
            f"known: {', '.join(GRIPPER_DRIVERS)}"
        )
    return dataclasses.replace(base, **values) if base is not None else cls(**values)


def _read_text(path: Path) -> str:
    """The file's text: at most :data:`MAX_CONFIG_BYTES`, UTF-8."""
    try:
        with path.open("rb") as f:
            raw = f.read(MAX_CONFIG_BYTES + 1)
    except OSError as exc:
        raise TampError(f"{path}: cannot read the robot config ({exc.strerror})") from None
    if len(raw) > MAX_CONFIG_BYTES:
        raise TampError(
            f"{path}: larger than {MAX_CONFIG_BYTES // 1024} KiB; a robot config is a few lines, "
            f"check that --robot-config / ${ENV_CONFIG} names the right file"
        )
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise TampError(f"{path}: not a UTF-8 text file (byte {exc.start}); save the robot config as UTF-8") from None


def _parse(text: str, source: str) -> tuple[Any, yaml.Node | None]:
    """(data, root node) of a YAML document, read with :class:`_StrictLoader`."""
    loader: _StrictLoader | None = None
    try:
        loader = _StrictLoader(text, source)  # reads ahead: may already reject a character
        node = loader.get_single_node()
        data = loader.construct_document(node) if node is not None else None
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        at = f"{source}:{mark.line + 1}" if mark is not None else source
        what = " ".join(" ".join(str(s).split()) for s in (exc.context, exc.problem) if s)
        raise TampError(f"{at}: not valid YAML ({what})") from None
    except yaml.reader.ReaderError as exc:
        line = text.count("\n", 0, exc.position) + 1
        raise TampError(f"{source}:{line}: not valid YAML (character U+{exc.character:04X} is not allowed)") from None
    except yaml.YAMLError as exc:
        raise TampError(f"{source}: not valid YAML ({' '.join(str(exc).split())})") from None
    except RecursionError:
        raise TampError(f"{source}: not valid YAML (nested too deeply)") from None
    except (ValueError, TypeError, OverflowError) as exc:  # e.g. a date like 2024-13-45, a 5000-digit integer
        raise TampError(f"{source}: a value cannot be read ({' '.join(str(exc).split())})") from None
    finally:
        if loader is not None:
            loader.dispose()
    return data, node


def _read_file(path: Path) -> UR10Config:
    data, node = _parse(_read_text(path), str(path))
    if data is None:
        return UR10Config(source=str(path))
    where = _Where(str(path), _key_lines(node))
    cfg = _build(UR10Config, data, (), where)
    if not cfg.allow_unsafe:
        for name in SAFE_RANGES:
            if name in data:
                _check_safe(name, getattr(cfg, name), where((name,)), f"'allow_unsafe: true' in {path}")
    return cast("UR10Config", dataclasses.replace(cfg, source=str(path)))


def load_ur10_config(
    path: str | os.PathLike | None = None,
    *,
    env: Mapping[str, str] = os.environ,
    overrides: Mapping[str, Any] | None = None,
) -> UR10Config:
    """The robot config: defaults < file < environment < ``overrides`` (CLI flags).

    ``path`` None looks at ``$TAMP_UR_CONFIG``, then the default path (used
    only if it exists).  An explicit path that does not exist is an error.
    ``overrides`` keys: any :class:`UR10Config` field, plus
    ``gripper_driver``; None values are ignored.  Raises ``TampError`` naming
    the file, key and line (or the variable) for an invalid value.
    """
    if path is None and env.get(ENV_CONFIG):
        path = env[ENV_CONFIG]
    if path is not None:
        p = Path(path).expanduser()
        if not p.exists():
            raise TampError(f"{p}: no such robot config file (from --robot-config or {ENV_CONFIG})")
        if not p.is_file():
            raise TampError(f"{p}: not a regular file (a directory or a device); give the robot config YAML file")
        cfg = _read_file(p)
    else:
        p = default_config_path(env)
        cfg = _read_file(p) if p.is_file() else UR10Config(source=f"{p} (not present)")

    def env_where(var: str) -> Callable[[tuple[str, ...]], str]:
        return lambda _path: f"${var}"

    if env.get(ENV_HOST):
        cfg = dataclasses.replace(cfg, host=env[ENV_HOST].strip(), source=f"${ENV_HOST}")
    if env.get(ENV_SPEED):
        raw = env[ENV_SPEED]
        try:
            value = float(raw)
        except ValueError:
            raise TampError(f"${ENV_SPEED}: expected a number in (0, 1], got {raw!r}") from None
        cfg = dataclasses.replace(cfg, speed_scaling=_coerce(value, "float", ("speed_scaling",), env_where(ENV_SPEED)))
    if env.get(ENV_GRIPPER):
        cfg = _with_driver(cfg, env[ENV_GRIPPER].strip(), f"${ENV_GRIPPER}")
    overrides = dict(overrides or {})
    if overrides.get("allow_unsafe") is not None:  # first, so it covers the other overrides
        confirm = _coerce(overrides.pop("allow_unsafe"), "bool", ("allow_unsafe",), lambda _p: "allow_unsafe")
        cfg = dataclasses.replace(cfg, allow_unsafe=confirm)
    for key, value in overrides.items():
        if value is None:
            continue
        if key == "gripper_driver":
            cfg = _with_driver(cfg, value, "--gripper-driver")
        elif key == "host":
            cfg = dataclasses.replace(cfg, host=str(value), source="--host")
        else:
            f = {f.name: f for f in dataclasses.fields(UR10Config)}.get(key)
            if f is None:
                raise TampError(
                    f"unknown robot setting {key!r}"
                    f"{did_you_mean(key, [x.name for x in dataclasses.fields(UR10Config)])}"
                )
            flag = f"--{key.replace('_', '-')}"

            def flag_where(_p: tuple[str, ...], flag: str = flag) -> str:
                return flag

            value = _coerce(value, f.type, (key,), flag_where)
            if not cfg.allow_unsafe:
                _check_safe(key, value, flag, "allow_unsafe")
            cfg = dataclasses.replace(cfg, **{key: value})
    return cfg


def _with_driver(cfg: UR10Config, driver: str, where: str) -> UR10Config:
    if driver not in GRIPPER_DRIVERS:
        raise TampError(
            f"{where}: unknown gripper driver {driver!r}{did_you_mean(driver, GRIPPER_DRIVERS)}; "
            f"known: {', '.join(GRIPPER_DRIVERS)}"
        )
    return dataclasses.replace(cfg, gripper=dataclasses.replace(cfg.gripper, driver=driver))


def add_ur10_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the real-robot flags to a CLI parser (``--host``, ``--robot-config``, ...); returns it."""
    g = parser.add_argument_group("real robot (--backend ur10)")
    g.add_argument("--host", default=None, help=f"UR controller address (overrides the config file and ${ENV_HOST})")
    g.add_argument(
        "--robot-config",
        type=Path,
        default=None,
        metavar="PATH",
        help=f"robot config YAML (default: ${ENV_CONFIG}, else {default_config_path()})",
    )
    g.add_argument(
        "--speed-scaling",
        type=float,
        default=None,
        metavar="F",
        help=f"speed slider fraction in (0, 1] set at connection (overrides ${ENV_SPEED})",
    )
    g.add_argument(
        "--gripper-driver",
        choices=GRIPPER_DRIVERS,
        default=None,
        help=f"gripper driver (overrides the config file and ${ENV_GRIPPER}); 'fake' for the emulator or a dry "
        "run: arm motions only, the gripper is not actuated",
    )
    g.add_argument("--preview", action="store_true", help="show every trajectory in the simulator before it runs")
    g.add_argument("--yes", action="store_true", help="with --preview: run without asking for confirmation")
    return parser


def ur10_config_from_args(args: argparse.Namespace, *, env: Mapping[str, str] = os.environ) -> UR10Config:
    """The robot config for parsed :func:`add_ur10_arguments` flags."""
    overrides = {
        "host": getattr(args, "host", None),
        "speed_scaling": getattr(args, "speed_scaling", None),
        "gripper_driver": getattr(args, "gripper_driver", None),
        "preview": True if getattr(args, "preview", False) else None,
        "yes": True if getattr(args, "yes", False) else None,
    }
    return load_ur10_config(getattr(args, "robot_config", None), env=env, overrides=overrides)


def planning_gripper(args: argparse.Namespace, env: Mapping[str, str] = os.environ) -> str:
    """The gripper model (a key of :data:`robots.models.GRIPPERS`) a build plans with.

    ``--backend ur10``: the gripper the robot config (or ``--gripper-driver``)
    names, ``rh_p12_rn`` for the ``fake`` driver (the fake gripper's model) and
    ``none``.  Other backends: ``--gripper-driver`` where it names a gripper
    model, else ``rh_p12_rn``.
    """
    if getattr(args, "backend", None) == "ur10":
        driver = ur10_config_from_args(args, env=env).gripper.driver
    else:
        driver = getattr(args, "gripper_driver", None) or "rh_p12_rn"
    return driver if driver in GRIPPERS else "rh_p12_rn"
