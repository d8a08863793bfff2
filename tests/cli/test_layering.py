"""The package layering: the modules of every product package import each other without a
cycle; the simulator never imports the command line; the SITL never imports the agent; the
companion computer's packages never import the GCS or the simulator; no package imports
another's private name; no module grows past 500 lines (the agent core past 400).
Imports anywhere in a module count, those made for the type checker too."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("sim", "skyform", "shared", "companion", "gcs")
MAX_LINES = 500
MAX_CORE_LINES = 400  # companion/core.py, the agent core


def _module(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(path: Path, known: set[str]) -> set[str]:
    """The modules of ``known`` that ``path`` imports."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        out.update(n for n in names if n in known)
    return out


def _graph() -> dict[str, set[str]]:
    paths = [p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")]
    known = {_module(p) for p in paths}
    return {_module(p): _imports(p, known) - {_module(p)} for p in paths}


def test_sim_never_imports_the_command_line() -> None:
    graph = _graph()
    bad = {m: sorted(d for d in deps if d.split(".")[0] == "skyform") for m, deps in graph.items()}
    assert {m: d for m, d in bad.items() if d and m.startswith("sim")} == {}


def test_no_import_cycle() -> None:
    graph = _graph()
    state: dict[str, int] = {}
    cycles: list[list[str]] = []

    def visit(m: str, stack: list[str]) -> None:
        state[m] = 1
        for d in sorted(graph.get(m, ())):
            if m.startswith(d + "."):
                continue  # a submodule importing its own package
            if state.get(d) == 1:
                cycles.append([*stack[stack.index(d) :], d] if d in stack else [m, d])
            elif d not in state:
                visit(d, [*stack, d])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])
    assert cycles == []


def _imports_of(prefix: str) -> dict[str, list[str]]:
    graph = _graph()
    return {
        m: sorted(deps) for m, deps in graph.items() if m == prefix or m.startswith(prefix + ".")
    }


def test_the_sitl_does_not_import_the_agent() -> None:
    bad = {
        m: [d for d in deps if d.startswith("companion")]
        for m, deps in _imports_of("sim.sitl").items()
    }
    assert {m: d for m, d in bad.items() if d} == {}


def test_the_companion_imports_neither_the_gcs_nor_the_simulator() -> None:
    bad = {
        m: [d for d in deps if d.split(".")[0] in ("gcs", "sim", "skyform")]
        for m, deps in _imports_of("companion").items()
    }
    assert {m: d for m, d in bad.items() if d} == {}


def test_no_package_imports_a_private_name_of_another() -> None:
    found: list[str] = []
    for pkg in PACKAGES:
        for path in (ROOT / pkg).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                    top = node.module.split(".")[0]
                    for a in node.names:
                        if top in PACKAGES and top != pkg and a.name.startswith("_"):
                            found.append(f"{_module(path)}: {node.module}.{a.name}")
    assert found == []


def test_modules_stay_small() -> None:
    big = {}
    for pkg in (*PACKAGES, "tests", "bench", "docs"):
        for path in (ROOT / pkg).rglob("*.py"):
            n = len(path.read_text().splitlines())
            limit = MAX_CORE_LINES if _module(path) == "companion.core" else MAX_LINES
            if n > limit:
                big[_module(path)] = n
    assert big == {}
