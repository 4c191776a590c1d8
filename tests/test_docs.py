"""The user documentation under docs/ is checked against the code.

Two kinds of checks:

* **The spec reference cannot drift** (``docs/specs.md``).  The field tables
  list every field by its full path (``blocks[].position``,
  ``block_types.<name>.unit``, ``scene.pickup.pockets`` ...).  The fields the
  loader accepts are taken from ``tamp/spec.py`` itself: every ``required=`` /
  ``optional=`` argument of its ``ctx.mapping(...)`` calls (read with ``ast``;
  names such as ``_TOP_FIELDS``, ``_BLOCK_FIELDS`` and ``_SHAPE_KEYS`` are
  resolved from the module), and, with their full paths, by recording what
  ``_Ctx.mapping`` allows while the page's own examples are loaded.  A field
  the loader accepts that the page does not list fails, and so does a listed
  field the loader does not accept.  Every default written as a literal is
  checked by loading a spec with the field set to it and one without.

* **The robot config keys** (``docs/real_cell.md``): the key table lists
  exactly the fields of ``UR10Config`` and ``GripperConfig`` (read with
  ``dataclasses.fields``), with their numeric defaults.

* **Every code block meant to run is run.**  In every ``docs/*.md``:
  ``python`` blocks are executed in a temporary folder; ``yaml`` blocks are
  spec examples loaded with :func:`tamp.spec.parse_spec` (a ``brick.stl`` mesh
  is put next to them), or robot config files (marked ``<!-- robot-config -->``,
  loaded with :func:`tamp.backends.ur10_config.load_ur10_config`) or
  calibration files (``<!-- calibration -->``,
  :func:`tamp.calibrate.load_calibration`); ``bash`` blocks marked
  ``<!-- run -->`` are run with bash in a temporary folder that has ``specs/``
  (a command shown on two pages runs once).
  A block that must not run says why: ``<!-- no-run: needs a robot -->``; a
  ``bash`` block has to say one or the other.  ``console`` and ``text`` blocks
  are transcripts and are not run; a block of any other language, or without
  one, fails.  The marker is the HTML comment on the line before the fence.
"""

from __future__ import annotations

import ast
import contextlib
import dataclasses
import io
import os
import re
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest
import yaml

import tamp.spec
from tamp.backends.grippers import SchunkRegisterMap
from tamp.backends.ur10_config import GripperConfig, UR10Config, load_ur10_config
from tamp.calibrate import load_calibration
from tamp.errors import SpecError

REPO = Path(__file__).resolve().parents[1]
DOCS = REPO / "docs"
SPECS_MD = DOCS / "specs.md"
LANGS_RUN = ("python", "yaml", "bash")
LANGS_TRANSCRIPT = ("console", "text")
BASH_TIMEOUT_S = 40

# --------------------------------------------------------------------------- markdown


@dataclass(frozen=True)
class Block:
    page: str
    line: int  # of the opening fence, 1-based
    lang: str
    code: str
    marker: str  # the HTML comment on the line before the fence, without <!-- -->, or ""

    @property
    def id(self) -> str:
        return f"{self.page}:{self.line}:{self.lang or 'no-lang'}"

    @property
    def skipped(self) -> bool:
        return self.marker.startswith("no-run")


_FENCE = re.compile(r"^(\s*)(```+)\s*([\w+-]*)\s*$")
_MARKER = re.compile(r"^\s*<!--\s*(.*?)\s*-->\s*$")


def code_blocks(path: Path) -> list[Block]:
    """Fenced code blocks of a markdown file (indented fences inside lists too)."""
    lines = path.read_text(encoding="utf-8").splitlines()
    out: list[Block] = []
    i = 0
    while i < len(lines):
        m = _FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        indent, fence, lang = m.group(1), m.group(2), m.group(3)
        j = i - 1
        while j >= 0 and not lines[j].strip():
            j -= 1
        mk = _MARKER.match(lines[j]) if j >= 0 else None
        body: list[str] = []
        k = i + 1
        while k < len(lines) and lines[k].strip() != fence:
            body.append(lines[k][len(indent) :] if lines[k].startswith(indent) else lines[k])
            k += 1
        assert k < len(lines), f"{path.name}:{i + 1}: unclosed code fence"
        out.append(Block(path.name, i + 1, lang, "\n".join(body) + "\n", mk.group(1) if mk else ""))
        i = k + 1
    return out


def all_blocks() -> list[Block]:
    return [b for page in sorted(DOCS.glob("*.md")) for b in code_blocks(page)]


@dataclass(frozen=True)
class Row:
    path: str
    cells: tuple[str, ...]  # type, unit, frame, default, meaning
    line: int


def documented_fields() -> dict[str, Row]:
    """The rows of the field tables of specs.md: ``| `path` | type | unit | frame | default | meaning |``."""
    rows: dict[str, Row] = {}
    for n, line in enumerate(SPECS_MD.read_text(encoding="utf-8").splitlines(), 1):
        m = re.match(r"^\|\s*`([^`]+)`\s*\|(.*)\|\s*$", line)
        if not m:
            continue
        cells = tuple(c.strip() for c in m.group(2).split("|"))
        assert m.group(1) not in rows, f"specs.md:{n}: field {m.group(1)} listed twice"
        rows[m.group(1)] = Row(m.group(1), cells, n)
    return rows


# --------------------------------------------------------------------------- what the loader accepts


def _strings(node: ast.AST, func: ast.FunctionDef, seen: set[str] | None = None) -> set[str]:
    """String constants an argument expression of ``ctx.mapping`` can yield."""
    seen = set() if seen is None else seen
    with contextlib.suppress(Exception):  # a module-level expression (e.g. _BLOCK_FIELDS[3:]): evaluate it
        value = eval(compile(ast.Expression(node), "<spec>", "eval"), vars(tamp.spec))  # noqa: S307
        if isinstance(value, str):
            return {value}
        return {v for v in value if isinstance(v, str)}
    if isinstance(node, ast.Constant):
        return {node.value} if isinstance(node.value, str) else set()
    if isinstance(node, (ast.Tuple, ast.List, ast.Set)):
        return set().union(*(_strings(e, func, seen) for e in node.elts)) if node.elts else set()
    if isinstance(node, ast.Starred):
        return _strings(node.value, func, seen)
    if isinstance(node, ast.Dict):
        return set().union(*(_strings(v, func, seen) for v in node.values)) if node.values else set()
    if isinstance(node, ast.Subscript):
        return _strings(node.value, func, seen)
    if isinstance(node, (ast.ListComp, ast.GeneratorExp, ast.SetComp)):
        return set().union(*(_strings(g.iter, func, seen) for g in node.generators))
    if isinstance(node, ast.Name):  # a local variable: what it is assigned in the function
        if node.id in seen:
            return set()
        seen.add(node.id)
        out: set[str] = set()
        for a in ast.walk(func):
            if isinstance(a, ast.Assign) and any(isinstance(t, ast.Name) and t.id == node.id for t in a.targets):
                out |= _strings(a.value, func, seen)
        return out
    raise AssertionError(f"tamp/spec.py:{node.lineno}: cannot read the fields of {ast.unparse(node)}; extend the test")


def accepted_keys() -> set[str]:
    """Every field name ``tamp/spec.py`` lets through ``ctx.mapping`` (required or optional)."""
    tree = ast.parse(Path(tamp.spec.__file__).read_text(encoding="utf-8"))
    keys: set[str] = set()
    calls = 0
    for func in (n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)):
        for call in (n for n in ast.walk(func) if isinstance(n, ast.Call)):
            if isinstance(call.func, ast.Attribute) and call.func.attr == "mapping" and func.name != "mapping":
                calls += 1
                for kw in call.keywords:
                    if kw.arg in ("required", "optional"):
                        keys |= _strings(kw.value, func)
    assert calls >= 7, f"found only {calls} ctx.mapping calls in tamp/spec.py; the test no longer reads it right"
    keys |= set(tamp.spec._TOP_FIELDS) | set(tamp.spec._BLOCK_FIELDS) | set(tamp.spec._SHAPE_KEYS)
    return keys


def _doc_path(path: tuple, key: str) -> str:
    """``("blocks", 3)`` + ``"id"`` -> ``blocks[].id``; block type names become ``<name>``."""
    out = ""
    for i, p in enumerate(path):
        if isinstance(p, int):
            out += "[]"
        elif i > 0 and path[i - 1] == "block_types":
            out += ".<name>"
        else:
            out += f".{p}" if out else p
    return f"{out}.{key}" if out else key


@pytest.fixture(scope="module")
def mesh_dir(tmp_path_factory) -> Path:
    """A folder with ``brick.stl``: a 100 x 50 x 50 mm box in millimetres, for the mesh examples."""
    import trimesh

    d = tmp_path_factory.mktemp("docs_mesh")
    trimesh.creation.box((100.0, 50.0, 50.0)).export(d / "brick.stl")
    return d


def spec_examples(page: Path = SPECS_MD) -> list[Block]:
    return [b for b in code_blocks(page) if b.lang == "yaml" and not b.marker]


@pytest.fixture(scope="module")
def recorded_paths(mesh_dir) -> set[str]:
    """Full paths of the fields the loader allowed while loading the examples of specs.md."""
    seen: set[str] = set()
    original = tamp.spec._Ctx.mapping

    def recording(self, value, path, *, required=(), optional=(), what=""):
        for k in (*required, *optional):
            seen.add(_doc_path(tuple(path), k))
        return original(self, value, path, required=required, optional=optional, what=what)

    tamp.spec._Ctx.mapping = recording
    try:
        for b in spec_examples():
            tamp.spec.parse_spec(b.code, source=b.id, base_dir=mesh_dir, check_reach=False)
    finally:
        tamp.spec._Ctx.mapping = original
    return seen


# --------------------------------------------------------------------------- drift tests


def test_every_field_the_loader_accepts_is_documented():
    documented = {p.rsplit(".", 1)[-1].removesuffix("[]") for p in documented_fields()}
    missing = sorted(accepted_keys() - documented)
    assert not missing, f"fields tamp/spec.py accepts but docs/specs.md does not list: {missing}"


def test_documented_fields_are_exactly_the_loaders(recorded_paths):
    documented = set(documented_fields())
    # the examples must reach every mapping of the loader, else the paths below are incomplete
    reached = {p.rsplit(".", 1)[-1] for p in recorded_paths}
    assert accepted_keys() <= reached, (
        f"no example in specs.md uses the mapping of: {sorted(accepted_keys() - reached)}"
    )
    undocumented = sorted(recorded_paths - documented)
    assert not undocumented, f"fields the loader accepts that docs/specs.md does not list: {undocumented}"
    unknown = sorted(documented - recorded_paths)
    assert not unknown, f"docs/specs.md lists fields the loader does not accept: {unknown}"


def test_every_field_row_has_type_unit_frame_default_and_meaning():
    for row in documented_fields().values():
        assert len(row.cells) == 5, (
            f"specs.md:{row.line}: {row.path}: expected | type | unit | frame | default | meaning |"
        )
        assert all(row.cells), f"specs.md:{row.line}: {row.path}: an empty cell (write '–' where nothing applies)"


def _set(doc: dict, dotted: str, value) -> dict:
    """``doc`` with the field at ``dotted`` (``blocks[].x`` -> the first block) set to ``value``."""
    node = doc
    parts = dotted.split(".")
    for p in parts[:-1]:
        if p.endswith("[]"):
            node = node[p[:-2]][0]
        else:
            node = node.setdefault(p, {})
    node[parts[-1]] = value
    return doc


def _base(dotted: str) -> dict:
    doc: dict = {
        "blocks": [
            {"id": "a", "type": "rect", "position": [0.0, 0.0, 0.025]},
            {"id": "b", "type": "rect", "position": [0.0, 0.0, 0.075], "rotation": [0, 0, 90]},
        ]
    }
    if dotted.startswith("block_types.<name>."):
        field = dotted.rsplit(".", 1)[-1]
        if field in ("unit",):
            shape = {"voxels": [[0, 0, 0], [1, 0, 0]]}
        elif field == "scale":
            shape = {"mesh": "brick.stl"}
        else:
            shape = {"box": [0.1, 0.05, 0.05]}
        doc["block_types"] = {"t": shape}
        doc["blocks"][0]["type"] = "t"
        doc["blocks"][0]["position"] = [0.0, 0.0, 0.015] if "voxels" in shape else [0.0, 0.0, 0.025]
    return doc


def _outcome(doc: dict, base_dir: Path):
    try:
        s = tamp.spec.parse_spec(doc, base_dir=base_dir, check_reach=False)
    except SpecError as exc:
        return ("error", str(exc))
    return ("ok", s.blocks, s.scene, s.types, s.name)


def test_documented_defaults_are_the_loaders(mesh_dir):
    checked = 0
    for path, row in documented_fields().items():
        m = re.match(r"^`([^`]+)`", row.cells[3])
        if not m:
            continue  # a default in words ("the file's stem", "density x volume")
        value = yaml.safe_load(m.group(1))
        dotted = path.replace("<name>", "t")
        without = _outcome(_base(path), mesh_dir)
        with_default = _outcome(_set(_base(path), dotted, value), mesh_dir)
        assert with_default == without, (
            f"specs.md:{row.line}: {path}: the documented default {m.group(1)} is not the loader's"
        )
        checked += 1
    assert checked >= 15, f"only {checked} literal defaults found in specs.md"


# --------------------------------------------------------------------------- robot config keys


def config_rows() -> dict[str, tuple[str, ...]]:
    """The robot config key table of real_cell.md: ``| `key` | default | range | meaning |``."""
    lines = (DOCS / "real_cell.md").read_text(encoding="utf-8").splitlines()
    start = lines.index("| key | default | range | meaning |")
    rows: dict[str, tuple[str, ...]] = {}
    for line in lines[start + 2 :]:
        if not line.startswith("|"):
            break
        m = re.match(r"^\|\s*`([^`]+)`\s*\|(.*)\|\s*$", line)
        assert m, f"real_cell.md: not a key row: {line}"
        rows[m.group(1)] = tuple(c.strip() for c in m.group(2).split("|"))
    return rows


def test_robot_config_keys_are_documented_with_their_defaults():
    rows = config_rows()
    fields = {f.name: f.default for f in dataclasses.fields(UR10Config) if f.name not in ("source", "gripper")}
    fields |= {f"gripper.{f.name}": f.default for f in dataclasses.fields(GripperConfig)}
    fields["gripper"] = None
    undocumented = sorted(set(fields) - set(rows))
    assert not undocumented, f"robot config keys docs/real_cell.md does not list: {undocumented}"
    unknown = sorted(set(rows) - set(fields))
    assert not unknown, f"docs/real_cell.md lists robot config keys that do not exist: {unknown}"
    for key, default in fields.items():
        if isinstance(default, bool) or not isinstance(default, (int, float)):
            continue
        m = re.search(r"[-+]?\d+(\.\d+)?(e-?\d+)?", rows[key][0])
        assert m and float(m.group(0)) == default, (
            f"real_cell.md: {key}: default {rows[key][0]!r}, the code's is {default}"
        )
    registers = rows["gripper.registers"][-1]
    missing = [f.name for f in dataclasses.fields(SchunkRegisterMap) if f"`{f.name}`" not in registers]
    assert not missing, f"real_cell.md: gripper.registers does not name: {missing}"


# --------------------------------------------------------------------------- code blocks

BLOCKS = all_blocks()


def test_docs_have_code_blocks_and_known_languages():
    assert len(BLOCKS) >= 10
    for b in BLOCKS:
        assert b.lang in LANGS_RUN + LANGS_TRANSCRIPT, (
            f"{b.id}: code block language {b.lang!r}; use python, yaml or bash (run) or console/text (transcripts)"
        )
        if b.lang == "bash":
            assert b.marker == "run" or b.skipped, f"{b.id}: a bash block needs <!-- run --> or <!-- no-run: why -->"
        if b.skipped:
            assert b.marker.partition(":")[2].strip(), f"{b.id}: <!-- no-run: ... --> must say why"


@pytest.mark.parametrize("block", [b for b in BLOCKS if b.lang == "python" and not b.skipped], ids=lambda b: b.id)
def test_python_block_runs(block, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(REPO))
    code = compile(block.code, f"docs/{block.page}:{block.line}", "exec")
    with contextlib.redirect_stdout(io.StringIO()):
        exec(code, {"__name__": "__docs__"})  # noqa: S102


@pytest.mark.parametrize("block", [b for b in BLOCKS if b.lang == "yaml" and not b.skipped], ids=lambda b: b.id)
def test_yaml_block_loads(block, tmp_path, mesh_dir):
    if block.marker == "robot-config":
        f = tmp_path / "ur10.yaml"
        f.write_text(block.code)
        load_ur10_config(f, env={})
    elif block.marker == "calibration":
        f = tmp_path / "calibration.yaml"
        f.write_text(block.code)
        assert load_calibration(f)
    else:
        assert not block.marker, f"{block.id}: unknown marker {block.marker!r} on a yaml block"
        tamp.spec.parse_spec(block.code, source=f"docs/{block.page}:{block.line}", base_dir=mesh_dir)


def _distinct(blocks: list[Block]) -> list[Block]:
    """The first of each set of blocks with the same code (a command shown on two pages runs once)."""
    seen: dict[str, Block] = {}
    for b in blocks:
        seen.setdefault(b.code, b)
    return list(seen.values())


@pytest.mark.parametrize(
    "block", _distinct([b for b in BLOCKS if b.lang == "bash" and b.marker == "run"]), ids=lambda b: b.id
)
def test_bash_block_runs(block, tmp_path):
    (tmp_path / "specs").symlink_to(REPO / "specs")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep))
    env["PATH"] = os.path.dirname(sys.executable) + os.pathsep + env.get("PATH", "")
    r = subprocess.run(
        ["bash", "-euo", "pipefail", "-c", block.code],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=BASH_TIMEOUT_S,
    )
    assert r.returncode == 0, f"{block.id} exited {r.returncode}:\n{r.stdout[-2000:]}\n{r.stderr[-2000:]}"
