"""Structure specs: the YAML schema, its loader, and the validated ``Structure``.

The loader is the only place raw YAML data exists.  It checks the document
against the schema, resolves block types, and validates the geometry (no
overlaps, nothing below the table, every block supported, every block within
the arm's reach).  Every problem raises a :class:`~tamp.errors.SpecError`
whose one-line message names the file, the line where known, the block id
and the path to the field, e.g.::

    specs/bad.yaml:9: block 'top' (blocks[1].position): expected 3 numbers, got 2

Frames: block positions and rotations are in the place frame (origin on the
place table's top, z up); see :mod:`tamp.scene`.  Units: metres; rotations
are roll, pitch, yaw in degrees, extrinsic x-y-z.

The schema (``?`` marks optional fields)::

    name?: text                      # default: the file's stem
    description?: text
    block_types?:                    # your own types, by name
      NAME: {box: [x, y, z]}                       # a solid box (m)
      NAME: {voxels: [[i, j, k], ...], unit?: m}   # unit cubes (default 0.03 m)
      NAME: {mesh: path, scale?: s}                # any file trimesh reads,
                                                   # relative to the spec's folder
      # each also takes mass?: kg or density?: kg/m^3 (default 600)
    blocks:                          # at least one
      - id: text                     # letters, digits, '_', '-', '.'; unique
        type: rect | sl | NAME
        position: [x, y, z]          # block frame origin, place frame (m)
        rotation?: [roll, pitch, yaw]    # degrees, default [0, 0, 0]
        after?: [id, ...]            # blocks to place before this one
        approach?: [x, y, z]         # direction of the last 10 cm of motion,
                                     # place frame, default [0, 0, -1]
        pickup_rotation?: [roll, pitch, yaw]  # how it waits in its pocket (degrees,
                                     # world frame; a stable rest), default: as at its target
    scene?:
      place_frame?: {position?: [x, y, z], rotation?: [0, 0, yaw]}
      place_table?: {size?: [x, y], thickness?: m}
      pickup_table?: {center?: [x, y, z_top], size?: [x, y], thickness?: m}
      pickup?: {pitch?: m, margin?: m, pocket_depth?: m, pockets?: {id: [x, y]}}
      regrasp_area?: {center: [x, y], size: [x, y]}   # place frame (m): a free part of the
                                     # place table where blocks are put down to be re-grasped
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, NoReturn

import numpy as np
import yaml

from tamp import analysis, reach, rests
from tamp.blocks import BUILTIN_TYPES, SL_UNIT, WOOD_DENSITY, BlockType, box_type, mesh_type, voxel_type
from tamp.errors import SpecError, did_you_mean
from tamp.geometry import OVERLAP_TOL, Convex, Vec3, parts_overlap, pose_matrix, union_aabb
from tamp.scene import Pickup, Scene, Table
from tamp.structure import DOWN, BlockSpec, Structure

MAX_BLOCKS = 500
MAX_COORD = 100.0  # m; anything larger is a typo (millimetres for metres)
MAX_VOXELS = 4096
MIN_PITCH = 0.02  # m, pocket grid spacing
REGRASP_CLEARANCE = 0.05  # m, least gap between the regrasp area and any block's target (room for the gripper)
MAX_ID = 64  # characters of a block id, type or structure name (they become file names)
_ID_RE = re.compile(rf"[A-Za-z0-9_][A-Za-z0-9_.\-]{{0,{MAX_ID - 1}}}")  # used with fullmatch: no trailing newline

Path_ = tuple[str | int, ...]


# --------------------------------------------------------------------------- loading


def load_spec(path: str | Path) -> Structure:
    """Load and validate a spec file.  Raises ``SpecError`` naming the file and the problem."""
    p = Path(path)
    if not p.exists():
        raise SpecError(f"{p}: no such spec file")
    if not p.is_file():
        raise SpecError(f"{p}: not a file")
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise SpecError(f"{p}: not a UTF-8 text file (byte {exc.start})") from None
    except OSError as exc:
        raise SpecError(f"{p}: cannot read: {exc.strerror}") from None
    return parse_spec(text, source=str(p), base_dir=p.parent)


def parse_spec(
    text_or_dict: str | Mapping[str, Any],
    *,
    source: str = "<string>",
    base_dir: str | Path | None = None,
    check_reach: bool = True,
) -> Structure:
    """Parse and validate a spec given as YAML text or as already-loaded data.

    ``source`` names the spec in messages; ``base_dir`` resolves relative mesh
    paths (default: the current directory).  ``check_reach=False`` skips the
    IK reach test (for structures used away from the arm).  Raises ``SpecError``.
    """
    if isinstance(text_or_dict, str):
        data, lines = _read_yaml(text_or_dict, source)
    else:
        data, lines = text_or_dict, {}
    ctx = _Ctx(source, lines, Path(base_dir) if base_dir is not None else Path.cwd())
    structure = _build(ctx, data)
    _validate_geometry(ctx, structure)
    _validate_pickup(ctx, structure)
    _validate_regrasp_area(ctx, structure)
    if check_reach:
        _validate_reach(ctx, structure)
    return structure


def _read_yaml(text: str, source: str) -> tuple[Any, dict[Path_, int]]:
    loader: yaml.SafeLoader | None = None
    try:
        loader = yaml.SafeLoader(text)  # reads ahead: may already reject a character
        node = loader.get_single_node()
        if node is None:
            raise SpecError(f"{source}: the file is empty; a spec needs a 'blocks:' list")
        lines = _line_map(node, source)
        data = loader.construct_document(node)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        where = f"{source}:{mark.line + 1}" if mark is not None else source
        col = f" (column {mark.column + 1})" if mark is not None else ""
        what = " ".join(str(s) for s in (exc.context, exc.problem) if s)
        raise SpecError(f"{where}: YAML syntax error: {_one_line(what)}{col}") from None
    except yaml.reader.ReaderError as exc:
        line = text.count("\n", 0, exc.position) + 1
        raise SpecError(
            f"{source}:{line}: YAML syntax error: character U+{exc.character:04X} is not allowed in YAML"
        ) from None
    except yaml.YAMLError as exc:
        raise SpecError(f"{source}: YAML error: {_one_line(str(exc))}") from None
    except RecursionError:
        raise SpecError(f"{source}: YAML nesting is too deep") from None
    finally:
        if loader is not None:
            loader.dispose()
    return data, lines


def _line_map(root: yaml.Node, source: str) -> dict[Path_, int]:
    """Line (1-based) of every value by its path; flags duplicate keys."""
    lines: dict[Path_, int] = {(): root.start_mark.line + 1}
    seen: set[int] = set()
    todo: list[tuple[yaml.Node, Path_]] = [(root, ())]
    while todo:
        node, path = todo.pop()
        if id(node) in seen or len(path) > 64:
            continue
        seen.add(id(node))
        if isinstance(node, yaml.MappingNode):
            keys: set[str] = set()
            for k, v in node.value:
                if not isinstance(k, yaml.ScalarNode):
                    continue
                if k.value in keys and k.value != "<<":
                    raise SpecError(
                        f"{source}:{k.start_mark.line + 1}: {_fmt_path(path) or 'top level'}: "
                        f"duplicate key {k.value!r}; give each field once"
                    )
                keys.add(k.value)
                lines[path + (k.value,)] = k.start_mark.line + 1
                todo.append((v, path + (k.value,)))
        elif isinstance(node, yaml.SequenceNode):
            for i, v in enumerate(node.value):
                lines[path + (i,)] = v.start_mark.line + 1
                todo.append((v, path + (i,)))
    return lines


def _one_line(s: str) -> str:
    return " ".join(s.split())


def _fmt_path(path: Path_) -> str:
    out = ""
    for p in path:
        if isinstance(p, int):
            out += f"[{p}]"
        elif re.fullmatch(r"[A-Za-z0-9_\-]+", p):
            out += f".{p}" if out else p
        else:
            out += f"[{_short(p)}]"
    return out


def _short(value: Any) -> str:
    r = _one_line(repr(value))
    return r if len(r) <= 40 else r[:37] + "..."


def _kind(value: Any) -> str:
    if value is None:
        return "nothing (null)"
    if isinstance(value, bool):
        return f"a boolean ({value})"
    if isinstance(value, str):
        return f"the text {_short(value)}"
    if isinstance(value, (list, tuple)):
        return f"a list of {len(value)}"
    if isinstance(value, Mapping):
        return "a mapping"
    return f"{type(value).__name__} {_short(value)}"


class _Ctx:
    """Where we are in the document, for error messages."""

    def __init__(self, source: str, lines: dict[Path_, int], base_dir: Path) -> None:
        self.source = source
        self.lines = lines
        self.base_dir = base_dir
        self.block_ids: dict[int, str] = {}

    def line(self, path: Path_) -> int | None:
        for n in range(len(path), -1, -1):
            if path[:n] in self.lines:
                return self.lines[path[:n]]
        return None

    def fail(self, path: Path_, msg: str) -> NoReturn:
        line = self.line(path)
        loc = f"{self.source}:{line}" if line else self.source
        subject = _fmt_path(path) or "top level"
        if len(path) >= 2 and path[0] == "blocks" and isinstance(path[1], int) and path[1] in self.block_ids:
            subject = f"block {self.block_ids[path[1]]!r} ({subject})"
        raise SpecError(_one_line(f"{loc}: {subject}: {msg}"))

    def mapping(
        self, value: Any, path: Path_, *, required: Sequence[str] = (), optional: Sequence[str] = (), what: str = ""
    ) -> dict[str, Any]:
        if not isinstance(value, Mapping):
            self.fail(path, f"expected a mapping{what}, got {_kind(value)}")
        allowed = list(required) + list(optional)
        for k in value:
            if not isinstance(k, str):
                self.fail(path, f"field names must be text, got {_kind(k)}; quote it")
            if k not in allowed:
                self.fail(
                    path + (k,),
                    f"unknown field {k!r}{did_you_mean(k, allowed)}; allowed: {', '.join(allowed)}",
                )
        for k in required:
            if k not in value:
                self.fail(path, f"missing field {k!r}")
        return dict(value)

    def number(self, value: Any, path: Path_, *, positive: bool = False, limit: float = MAX_COORD) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            hint = ""
            if isinstance(value, str) and re.fullmatch(r"\s*[-+]?\d+(\.\d*)?[eE][-+]?\d+\s*", value):
                hint = " (YAML reads 1e-3 as text; write 1.0e-3)"
            self.fail(path, f"expected a number, got {_kind(value)}{hint}")
        try:
            x = float(value)
        except OverflowError:
            self.fail(path, f"number {_short(value)} is too large")
        if not math.isfinite(x):
            self.fail(path, f"expected a finite number, got {x}")
        if abs(x) > limit:
            self.fail(path, f"{x:g} is out of range (at most {limit:g} in size); units are metres and degrees")
        if positive and x <= 0:
            self.fail(path, f"must be positive, got {x:g}")
        return x

    def integer(self, value: Any, path: Path_, *, limit: int = 1000) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            self.fail(path, f"expected a whole number, got {_kind(value)}")
        if abs(value) > limit:
            self.fail(path, f"{value} is out of range (at most {limit} in size)")
        return int(value)

    def text(self, value: Any, path: Path_) -> str:
        if not isinstance(value, str):
            hint = f"; quote it ('{value}') if it is meant as text" if isinstance(value, (int, float)) else ""
            self.fail(path, f"expected text, got {_kind(value)}{hint}")
        return value

    def seq(self, value: Any, path: Path_, *, what: str = "a list") -> list[Any]:
        if not isinstance(value, (list, tuple)):
            self.fail(path, f"expected {what}, got {_kind(value)}")
        return list(value)

    def vec(self, value: Any, path: Path_, n: int, *, positive: bool = False, limit: float = MAX_COORD) -> tuple:
        items = self.seq(value, path, what=f"a list of {n} numbers")
        if len(items) != n:
            self.fail(path, f"expected {n} numbers, got {len(items)}")
        return tuple(self.number(v, path + (i,), positive=positive, limit=limit) for i, v in enumerate(items))


# --------------------------------------------------------------------------- schema

_TOP_FIELDS = ("name", "description", "blocks", "block_types", "scene")
_BLOCK_FIELDS = ("id", "type", "position", "rotation", "after", "approach", "pickup_rotation")
_SHAPE_KEYS = ("box", "voxels", "mesh")


def _build(ctx: _Ctx, data: Any) -> Structure:
    if data is None:
        ctx.fail((), "the document is empty; a spec needs a 'blocks:' list")
    if not isinstance(data, Mapping):
        ctx.fail((), f"expected a mapping with a 'blocks:' list at the top level, got {_kind(data)}")
    top = ctx.mapping(data, (), required=("blocks",), optional=[f for f in _TOP_FIELDS if f != "blocks"])
    name = _name(ctx, top)
    if "description" in top:
        ctx.text(top["description"], ("description",))
    types = dict(BUILTIN_TYPES)
    own: list[BlockType] = []
    if top.get("block_types") is not None:
        for bt in _block_types(ctx, top["block_types"]):
            types[bt.name] = bt
            own.append(bt)
    raw = ctx.seq(top["blocks"], ("blocks",), what="a list of blocks")
    if not raw:
        ctx.fail(("blocks",), "the list is empty; give at least one block")
    if len(raw) > MAX_BLOCKS:
        ctx.fail(("blocks",), f"{len(raw)} blocks; at most {MAX_BLOCKS} are supported")
    blocks = _blocks(ctx, raw, types)
    scene = _scene(ctx, top.get("scene"), tuple(b.id for b in blocks))
    return Structure(name=name, blocks=blocks, scene=scene, source=ctx.source, types=tuple(own))


def _name(ctx: _Ctx, top: dict[str, Any]) -> str:
    if top.get("name") is None:
        stem = Path(ctx.source).stem if not ctx.source.startswith("<") else "structure"
        return stem or "structure"
    name = ctx.text(top["name"], ("name",)).strip()
    if not name or not _ID_RE.fullmatch(name):
        ctx.fail(("name",), f"{_short(name)} is not a usable name; use at most 64 letters, digits, '_', '-' or '.'")
    return name


def _block_types(ctx: _Ctx, value: Any) -> list[BlockType]:
    path: Path_ = ("block_types",)
    if not isinstance(value, Mapping):
        ctx.fail(path, f"expected a mapping of type name to shape, got {_kind(value)}")
    out = []
    for name, spec in value.items():
        if not isinstance(name, str) or not _ID_RE.fullmatch(name):
            ctx.fail(path, f"type name {_short(name)} is not usable; use at most 64 letters, digits, '_', '-' or '.'")
        if name in BUILTIN_TYPES:
            ctx.fail(path + (name,), f"{name!r} is a built-in type; give your type another name")
        out.append(_block_type(ctx, name, spec, path + (name,)))
    return out


def _block_type(ctx: _Ctx, name: str, spec: Any, path: Path_) -> BlockType:
    if not isinstance(spec, Mapping):
        ctx.fail(path, f"expected a mapping with one of {', '.join(_SHAPE_KEYS)}, got {_kind(spec)}")
    shapes = [k for k in _SHAPE_KEYS if k in spec]
    if len(shapes) != 1:
        got = f"both {shapes[0]!r} and {shapes[1]!r}" if len(shapes) > 1 else "none"
        ctx.fail(path, f"give exactly one shape ({', '.join(_SHAPE_KEYS)}), got {got}")
    shape = shapes[0]
    extra = {"box": (), "voxels": ("unit",), "mesh": ("scale",)}[shape]
    fields = ctx.mapping(spec, path, required=(shape,), optional=(*extra, "mass", "density"))
    mass = ctx.number(fields["mass"], path + ("mass",), positive=True, limit=1e4) if "mass" in fields else None
    density = (
        ctx.number(fields["density"], path + ("density",), positive=True, limit=1e5)
        if "density" in fields
        else WOOD_DENSITY
    )
    source = f"{ctx.source}: block_types.{name}"
    try:
        if shape == "box":
            size = ctx.vec(fields["box"], path + ("box",), 3, positive=True, limit=10.0)
            return box_type(name, size, mass=mass, density=density, source=source)
        if shape == "voxels":
            unit = ctx.number(fields.get("unit", SL_UNIT), path + ("unit",), positive=True, limit=10.0)
            cells = _voxels(ctx, fields["voxels"], path + ("voxels",))
            return voxel_type(name, cells, unit, mass=mass, density=density, source=source)
        scale = ctx.number(fields.get("scale", 1.0), path + ("scale",), positive=True, limit=1e3)
        mesh_path = Path(ctx.text(fields["mesh"], path + ("mesh",)))
        if not mesh_path.is_absolute():
            mesh_path = ctx.base_dir / mesh_path
        return mesh_type(name, mesh_path, scale=scale, mass=mass, density=density)
    except ValueError as exc:
        ctx.fail(path + (shape,), str(exc))


def _voxels(ctx: _Ctx, value: Any, path: Path_) -> list[tuple[int, int, int]]:
    items = ctx.seq(value, path, what="a list of [x, y, z] cells")
    if len(items) > MAX_VOXELS:
        ctx.fail(path, f"{len(items)} voxels; at most {MAX_VOXELS} are supported")
    cells = []
    for i, v in enumerate(items):
        c = ctx.seq(v, path + (i,), what="a cell [x, y, z] of whole numbers")
        if len(c) != 3:
            ctx.fail(path + (i,), f"expected 3 whole numbers, got {len(c)}")
        cells.append(tuple(ctx.integer(x, path + (i, j)) for j, x in enumerate(c)))
    return cells  # type: ignore[return-value]


def _blocks(ctx: _Ctx, raw: list[Any], types: dict[str, BlockType]) -> tuple[BlockSpec, ...]:
    # Ids first, so later messages can name the block.
    for i, item in enumerate(raw):
        if isinstance(item, Mapping) and isinstance(item.get("id"), str):
            ctx.block_ids.setdefault(i, item["id"])
    seen: dict[str, int] = {}
    parsed = []
    for i, item in enumerate(raw):
        path: Path_ = ("blocks", i)
        f = ctx.mapping(item, path, required=("id", "type", "position"), optional=_BLOCK_FIELDS[3:], what=" (a block)")
        bid = ctx.text(f["id"], path + ("id",))
        if not _ID_RE.fullmatch(bid):
            ctx.fail(path + ("id",), f"id {_short(bid)} is not usable; use at most 64 letters, digits, '_', '-' or '.'")
        if bid in seen:
            ctx.fail(path + ("id",), f"duplicate id {bid!r} (also blocks[{seen[bid]}]); ids must be unique")
        seen[bid] = i
        tname = ctx.text(f["type"], path + ("type",))
        if tname not in types:
            known = ", ".join(sorted(types))
            ctx.fail(
                path + ("type",), f"unknown block type {tname!r}{did_you_mean(tname, types)}; known types: {known}"
            )
        position = ctx.vec(f["position"], path + ("position",), 3)
        rotation = ctx.vec(f["rotation"], path + ("rotation",), 3, limit=3600.0) if "rotation" in f else (0.0, 0.0, 0.0)
        approach = _approach(ctx, f.get("approach"), path + ("approach",))
        after = _after(ctx, f.get("after"), path + ("after",))
        pickup_rot = _pickup_rotation(ctx, f.get("pickup_rotation"), path + ("pickup_rotation",), types[tname])
        parsed.append(BlockSpec(bid, types[tname], position, rotation, after, approach, index=i, line=ctx.line(path),
                                pickup_rotation_deg=pickup_rot))  # fmt: skip
    ids = [b.id for b in parsed]
    for b in parsed:
        for j, a in enumerate(b.after):
            p: Path_ = ("blocks", b.index, "after", j)
            if a == b.id:
                ctx.fail(p, f"block {a!r} cannot come after itself")
            if a not in seen:
                ctx.fail(p, f"after names unknown block {a!r}{did_you_mean(a, ids)}")
    return tuple(parsed)


def _approach(ctx: _Ctx, value: Any, path: Path_) -> Vec3:
    if value is None:
        return DOWN
    d = np.array(ctx.vec(value, path, 3, limit=1e6))
    n = float(np.linalg.norm(d))
    if n < 1e-9:
        ctx.fail(path, "the approach direction must not be zero; e.g. [0, 0, -1] for straight down")
    d = d / n
    if d[2] > 1e-9:
        ctx.fail(path, f"approach {list(value)} points up: the block would come from below the table; use z <= 0")
    return (float(d[0]), float(d[1]), float(d[2]))


def _pickup_rotation(ctx: _Ctx, value: Any, path: Path_, bt: BlockType) -> Vec3 | None:
    """A block's orientation in its pocket: it must stand on a stable face of its shape (:mod:`tamp.rests`)."""
    if value is None:
        return None
    rot = ctx.vec(value, path, 3, limit=3600.0)
    if bt.hulls:
        ctx.fail(path, f"mesh block types ({bt.name!r}) cannot be regrasped yet; remove pickup_rotation")
    if rests.rest_of(bt, pose_matrix((0, 0, 0), rot)[:3, :3]) is None:
        d = rests.down_of(pose_matrix((0, 0, 0), rot)[:3, :3])
        options = "; ".join(f"{list(r.rpy_deg)} (on its {r.name()} face)" for r in rests.stable_rests(bt))
        ctx.fail(
            path,
            f"{list(value)} does not stand a {bt.name!r} block on a stable face (its down direction in the block "
            f"frame is ({d[0]:.3f}, {d[1]:.3f}, {d[2]:.3f})); stable rests, any yaw added: {options}",
        )
    return rot


def _after(ctx: _Ctx, value: Any, path: Path_) -> tuple[str, ...]:
    if value is None:
        return ()
    items = ctx.seq(value, path, what="a list of block ids")
    out: list[str] = []
    for j, a in enumerate(items):
        s = ctx.text(a, path + (j,))
        if s not in out:
            out.append(s)
    return tuple(out)


def _scene(ctx: _Ctx, value: Any, block_ids: tuple[str, ...]) -> Scene:
    base = Scene()
    path: Path_ = ("scene",)
    if value is None:
        return Scene(block_ids=block_ids)
    f = ctx.mapping(value, path, optional=("place_frame", "place_table", "pickup_table", "pickup", "regrasp_area"))
    kw: dict[str, Any] = {}
    if f.get("place_frame") is not None:
        p = path + ("place_frame",)
        pf = ctx.mapping(f["place_frame"], p, optional=("position", "rotation"))
        if "position" in pf:
            kw["place_position"] = ctx.vec(pf["position"], p + ("position",), 3, limit=10.0)
        if "rotation" in pf:
            rot = ctx.vec(pf["rotation"], p + ("rotation",), 3, limit=3600.0)
            if abs(rot[0]) > 1e-9 or abs(rot[1]) > 1e-9:
                ctx.fail(p + ("rotation",), "only yaw may be non-zero: the place table is horizontal; use [0, 0, yaw]")
            kw["place_rotation_deg"] = rot
    if f.get("place_table") is not None:
        p = path + ("place_table",)
        pt = ctx.mapping(f["place_table"], p, optional=("size", "thickness"))
        if "size" in pt:
            kw["place_table_size"] = ctx.vec(pt["size"], p + ("size",), 2, positive=True, limit=10.0)
        if "thickness" in pt:
            kw["place_table_thickness"] = ctx.number(pt["thickness"], p + ("thickness",), positive=True, limit=2.0)
    if f.get("pickup_table") is not None:
        p = path + ("pickup_table",)
        tt = ctx.mapping(f["pickup_table"], p, optional=("center", "size", "thickness"))
        d = base.pickup_table
        kw["pickup_table"] = Table(
            ctx.vec(tt["center"], p + ("center",), 3, limit=10.0) if "center" in tt else d.center,
            ctx.vec(tt["size"], p + ("size",), 2, positive=True, limit=10.0) if "size" in tt else d.size,
            ctx.number(tt["thickness"], p + ("thickness",), positive=True, limit=2.0)
            if "thickness" in tt
            else d.thickness,
        )
    if f.get("pickup") is not None:
        kw["pickup"] = _pickup(ctx, f["pickup"], path + ("pickup",), block_ids)
    if f.get("regrasp_area") is not None:
        p = path + ("regrasp_area",)
        ra = ctx.mapping(f["regrasp_area"], p, required=("center", "size"))
        kw["regrasp_area"] = (
            ctx.vec(ra["center"], p + ("center",), 2, limit=10.0),
            ctx.vec(ra["size"], p + ("size",), 2, positive=True, limit=10.0),
        )
    return Scene(block_ids=block_ids, **kw)


def _pickup(ctx: _Ctx, value: Any, path: Path_, block_ids: tuple[str, ...]) -> Pickup:
    d = Pickup()
    f = ctx.mapping(value, path, optional=("pitch", "margin", "pocket_depth", "pockets"))
    pitch = ctx.number(f["pitch"], path + ("pitch",), positive=True, limit=10.0) if "pitch" in f else d.pitch
    if pitch < MIN_PITCH:
        ctx.fail(path + ("pitch",), f"{pitch:g} m is too small; pockets must be at least {MIN_PITCH:g} m apart")
    margin = ctx.number(f["margin"], path + ("margin",), limit=10.0) if "margin" in f else d.margin
    if margin < 0:
        ctx.fail(path + ("margin",), f"must not be negative, got {margin:g}")
    depth = (
        ctx.number(f["pocket_depth"], path + ("pocket_depth",), limit=1.0) if "pocket_depth" in f else d.pocket_depth
    )
    if depth < 0:
        ctx.fail(path + ("pocket_depth",), f"must not be negative, got {depth:g}")
    pockets: list[tuple[str, tuple[float, float]]] = []
    if f.get("pockets") is not None:
        pp = path + ("pockets",)
        if not isinstance(f["pockets"], Mapping):
            ctx.fail(pp, f"expected a mapping of block id to [x, y], got {_kind(f['pockets'])}")
        for bid, xy in f["pockets"].items():
            if not isinstance(bid, str) or bid not in block_ids:
                ctx.fail(pp, f"pocket for unknown block {_short(bid)}{did_you_mean(str(bid), block_ids)}")
            pockets.append((bid, ctx.vec(xy, pp + (bid,), 2, limit=10.0)))
    return Pickup(pitch=pitch, margin=margin, pocket_depth=depth, pockets=tuple(pockets))


# --------------------------------------------------------------------------- validation


def _block_path(structure: Structure, block_id: str, *rest: str) -> Path_:
    return ("blocks", structure.block(block_id).index, *rest)


def _validate_geometry(ctx: _Ctx, s: Structure) -> None:
    layout = analysis.Layout(s)
    for bid, depth in analysis.below_table(layout):
        low = float(layout.bounds[bid][0][2])
        ctx.fail(
            _block_path(s, bid, "position"),
            f"reaches {depth * 1000:.1f} mm below the table surface (its lowest point is at z = {low:.4f} m "
            "in the place frame, whose z = 0 is the table top); raise it",
        )
    for a, b, depth in analysis.overlaps(layout):
        ctx.fail(
            _block_path(s, b, "position"),
            f"blocks {a!r} (blocks[{s.block(a).index}]) and {b!r} (blocks[{s.block(b).index}]) overlap by "
            f"{depth * 1000:.2f} mm; move one of them",
        )
    supported = {sup.upper for sup in analysis.supports(layout)}
    for bid in sorted(s.ids, key=lambda i: (float(layout.bounds[i][0][2]), s.block(i).index)):
        if bid not in supported:
            ctx.fail(_block_path(s, bid, "position"), _floating_message(s, layout, bid))


def _floating_message(s: Structure, layout: analysis.Layout, bid: str) -> str:
    low = float(layout.bounds[bid][0][2])
    if low <= analysis.CONTACT_TOL:
        sx, sy = s.scene.place_table_size
        return (
            f"has no support: it is at table height but not on the place table ({sx:g} x {sy:g} m centred "
            "on the place frame); move it onto the table"
        )
    return (
        f"has no support (floating): nothing is under it within {analysis.CONTACT_TOL * 1000:g} mm "
        f"(its lowest point is at z = {low:.4f} m); lower it onto the table or onto another block"
    )


def _validate_pickup(ctx: _Ctx, s: Structure) -> None:
    path: Path_ = ("scene", "pickup")
    try:
        pockets = s.scene.pocket_assignment()
    except ValueError as exc:
        ctx.fail(path, str(exc))
    table = s.scene.pickup_table
    parts: dict[str, tuple[Convex, ...]] = {}
    for bid in s.ids:
        T = s.pocket_pose(bid)
        parts[bid] = tuple(p.transformed(T) for p in s.block(bid).type.parts)
        lo, hi = union_aabb(parts[bid])
        if not (table.contains(lo[0], lo[1]) and table.contains(hi[0], hi[1])):
            x, y = pockets[bid]
            ctx.fail(
                _block_path(s, bid),
                f"does not fit on the pickup table at its pocket ({x:.3f}, {y:.3f}) m; "
                "move the pocket (scene.pickup.pockets) or enlarge scene.pickup_table.size",
            )
    ids = list(s.ids)
    for i, a in enumerate(ids):
        for b in ids[i + 1 :]:
            if math.dist(pockets[a], pockets[b]) > 1.0 or s.scene.batch_of(a) != s.scene.batch_of(b):
                continue  # far apart, or never on the pickup table together
            if parts_overlap(parts[a], parts[b]) > OVERLAP_TOL:
                ctx.fail(
                    _block_path(s, b),
                    f"blocks {a!r} and {b!r} would overlap in their pickup pockets; "
                    "raise scene.pickup.pitch or move a pocket (scene.pickup.pockets)",
                )


def _validate_regrasp_area(ctx: _Ctx, s: Structure) -> None:
    """The regrasp area lies on the place table, clear of every block's target by ``REGRASP_CLEARANCE``."""
    area = s.scene.regrasp_area
    if area is None:
        return
    path: Path_ = ("scene", "regrasp_area")
    (cx, cy), (sx, sy) = area
    tx, ty = s.scene.place_table_size
    if abs(cx) + sx / 2 > tx / 2 + 1e-9 or abs(cy) + sy / 2 > ty / 2 + 1e-9:
        ctx.fail(
            path, f"reaches past the place table ({tx:g} x {ty:g} m centred on the place frame); move or shrink it"
        )
    layout = analysis.Layout(s)
    m = REGRASP_CLEARANCE
    for b in s.blocks:
        lo, hi = layout.bounds[b.id]
        if lo[0] < cx + sx / 2 + m and hi[0] > cx - sx / 2 - m and lo[1] < cy + sy / 2 + m and hi[1] > cy - sy / 2 - m:
            ctx.fail(
                path,
                f"is not free: block {b.id!r} (blocks[{b.index}]) stands within {m * 1000:g} mm of it at its target; "
                "move the area to a free part of the place table",
            )


def _validate_reach(ctx: _Ctx, s: Structure) -> None:
    targets = [b.id for b in s.blocks if not reach.check_reach(s.world_pose(b.id)).reachable]
    if targets:
        T = s.world_pose(targets[0])
        x, y, z = T[:3, 3]
        why = reach.check_reach(T).reason
        others = f" (also out of reach: {', '.join(repr(t) for t in targets[1:])})" if len(targets) > 1 else ""
        ctx.fail(
            _block_path(s, targets[0], "position"),
            f"is out of the arm's reach: no top-down grasp at its target ({x:.3f}, {y:.3f}, {z:.3f}) m "
            f"(world frame, robot base at the origin) has an IK solution ({why}){others}; "
            "move it closer to the robot or move scene.place_frame",
        )
    for b in s.blocks:
        P = s.pocket_pose(b.id)
        res = reach.check_reach(P)
        if not res.reachable:
            x, y, z = P[:3, 3]
            ctx.fail(
                _block_path(s, b.id),
                f"cannot be grasped in its pickup pocket at ({x:.3f}, {y:.3f}, {z:.3f}) m: no IK solution "
                f"({res.reason}); move the pocket (scene.pickup.pockets) or the pickup table",
            )
