"""The layering of the code, checked from the source (see docs/pipeline.md, "Architecture").

Floors, bottom up: 1 robot models and kinematics (``robots``); 2 the cell's
data and geometry, the planning world and the backends (part of ``tamp``);
3 skills (``skills``); 4 orchestration: spec loading, graph, order,
pipeline, report, CLI (the rest of ``tamp``).  A module imports only from its
own floor or below; the project's import graph has no cycles; project
modules are imported at the top of a file, never inside a function; and
backends are asked for features with ``isinstance``, never ``hasattr``.
"""

from __future__ import annotations

import ast
from pathlib import Path

import networkx as nx
import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("robots", "tamp", "skills")

FLOOR_2_TAMP = {
    "tamp.errors", "tamp.geometry", "tamp.blocks", "tamp.scene", "tamp.structure", "tamp.world",
    "tamp.sim_scene", "tamp.reach", "tamp.backends", "tamp.parallel", "tamp.isolate", "tamp.rests",
}  # fmt: skip
"""The modules (and packages) of ``tamp`` on floor 2; every other ``tamp`` module is floor 4."""


def floor(module: str) -> int:
    top = module.split(".")[0]
    if top == "robots":
        return 1
    if top == "skills":
        return 3
    parts = module.split(".")
    for k in range(len(parts), 0, -1):
        if ".".join(parts[:k]) in FLOOR_2_TAMP:
            return 2
    return 4


def _modules() -> dict[str, Path]:
    mods = {}
    for pkg in PACKAGES:
        for f in (ROOT / pkg).rglob("*.py"):
            parts = list(f.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            mods[".".join(parts)] = f
    return mods


MODULES = _modules()


def _resolve(name: str) -> str | None:
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name or None


def _is_type_checking(node: ast.AST) -> bool:
    t = node.test if isinstance(node, ast.If) else None
    return (isinstance(t, ast.Name) and t.id == "TYPE_CHECKING") or (
        isinstance(t, ast.Attribute) and t.attr == "TYPE_CHECKING"
    )


def imports(module: str) -> list[tuple[int, str, str]]:
    """(line, imported project module, where: "top" | "typing" | "function") of one module."""
    path = MODULES[module]
    tree = ast.parse(path.read_text(), str(path))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    out: list[tuple[int, str, str]] = []

    def targets(node: ast.Import | ast.ImportFrom) -> list[str]:
        if isinstance(node, ast.Import):
            return [a.name for a in node.names]
        base = node.module or ""
        if node.level:
            pkg = package.split(".")[: len(package.split(".")) - (node.level - 1)]
            base = ".".join(pkg + ([node.module] if node.module else []))
        # ``from pkg import sub`` imports the submodule where there is one
        return [f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base for a in node.names]

    def visit(node: ast.AST, where: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
                visit(child, "function")
            elif isinstance(child, ast.If) and _is_type_checking(child) and where == "top":
                visit(child, "typing")
            elif isinstance(child, (ast.Import, ast.ImportFrom)):
                for name in targets(child):
                    if name.split(".")[0] in PACKAGES:
                        target = _resolve(name)
                        # a module's own packages are imported with it anyway
                        if target and target != module and not module.startswith(target + "."):
                            out.append((child.lineno, target, where))
            else:
                visit(child, where)

    visit(tree, "top")
    return out


def test_every_project_module_is_found() -> None:
    assert {"tamp.pipeline", "skills.place", "skills.placing.env", "robots.kinematics", "tamp.backends.base"} <= set(
        MODULES
    )


def test_no_function_local_imports_of_project_modules() -> None:
    bad = [f"{m}:{line} imports {t}" for m in MODULES for line, t, where in imports(m) if where == "function"]
    assert not bad, "import project modules at the top of the file:\n" + "\n".join(bad)


def test_modules_import_only_their_own_floor_or_below() -> None:
    bad = [
        f"{m} (floor {floor(m)}):{line} imports {t} (floor {floor(t)})"
        for m in MODULES
        for line, t, _ in imports(m)
        if floor(t) > floor(m)
    ]
    assert not bad, "upward imports:\n" + "\n".join(bad)


def test_import_graph_has_no_cycles() -> None:
    g = nx.DiGraph()
    g.add_nodes_from(MODULES)
    g.add_edges_from((m, t) for m in MODULES for _, t, where in imports(m) if where == "top")
    cycles = list(nx.simple_cycles(g))
    assert not cycles, f"import cycles: {cycles}"


def _hasattr_on_backend(path: Path) -> list[int]:
    lines = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "hasattr" and node.args:
            arg = node.args[0]
            name = arg.id if isinstance(arg, ast.Name) else arg.attr if isinstance(arg, ast.Attribute) else ""
            if "backend" in name.lower():
                lines.append(node.lineno)
    return lines


def test_backends_are_asked_for_features_not_probed_with_hasattr() -> None:
    bad = [f"{m}:{line}" for m, f in MODULES.items() for line in _hasattr_on_backend(f)]
    assert not bad, "use isinstance(backend, <feature>) from tamp.backends.base: " + ", ".join(bad)


@pytest.mark.parametrize(
    ("source", "expect"),
    [
        ("def f(backend):\n    return hasattr(backend, 'render')\n", [2]),
        ("def f(self):\n    return hasattr(self.backend, 'x')\n", [2]),
        ("def f(w):\n    return hasattr(w, 'sync')\n", []),
    ],
)
def test_the_hasattr_check_sees_what_it_should(tmp_path: Path, source: str, expect: list[int]) -> None:
    f = tmp_path / "m.py"
    f.write_text(source)
    assert _hasattr_on_backend(f) == expect


def test_the_floors_are_what_the_readme_says() -> None:
    assert floor("robots.kinematics") == 1
    assert floor("tamp.backends.sim") == floor("tamp.world") == floor("tamp.structure") == 2
    assert floor("skills.placing.env") == 3
    assert floor("tamp.pipeline") == floor("tamp.spec") == floor("tamp.build") == 4
