"""Install extras by role: each package's third-party imports are what pyproject declares for
it, and the companion computer's code imports without the GCS's or the simulator's
dependencies."""

from __future__ import annotations

import ast
import re
import subprocess
import sys
import tomllib
from importlib.metadata import packages_distributions
from pathlib import Path

import pytest

from tests.support.timing import slow

ROOT = Path(__file__).resolve().parents[2]
PROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
OURS = {"shared", "companion", "gcs", "sim"}

ROLES = {"shared": [], "companion": ["agent"], "gcs": ["gcs"], "sim": ["sim"]}
"""package → the extras its code runs under (on top of the base dependencies)"""

PART_OF = {"pydantic-core": "pydantic", "starlette": "fastapi"}
"""distributions imported directly that a declared one pins as its own dependency"""

RUNTIME_ONLY = {
    "gcs": {
        "python-multipart": "Starlette's Request.form() parses the multipart upload with it",
        "websockets": "uvicorn serves the dashboard's WebSocket with it",
    },
}
"""declared distributions no module imports by name: what loads them, per package"""

NOT_IN_AGENT = ["fastapi", "starlette", "uvicorn", "amqtt", "matplotlib", "rich", "httpx"]
"""top-level modules the companion computer must not need (they are not in [agent])"""


def _norm(dist: str) -> str:
    return re.sub(r"[-_.]+", "-", dist).lower()


def _name(req: str) -> str:
    return _norm(re.split(r"[\s\[<>=!~;]", req, maxsplit=1)[0])


def _declared(extras: list[str]) -> set[str]:
    """Distribution names of the base dependencies plus ``extras``, self-references resolved."""
    out = {_name(r) for r in PROJECT["dependencies"]}
    todo, seen = list(extras), set()
    while todo:
        extra = todo.pop()
        if extra in seen:
            continue
        seen.add(extra)
        for req in PROJECT["optional-dependencies"][extra]:
            if _name(req) == PROJECT["name"]:
                todo += re.search(r"\[(.*)\]", req).group(1).split(",")  # type: ignore[union-attr]
            else:
                out.add(_name(req))
    return out


def _own(extras: list[str]) -> set[str]:
    """What ``extras`` themselves list (no base, no self-references)."""
    return {
        _name(r)
        for e in extras
        for r in PROJECT["optional-dependencies"][e]
        if _name(r) != PROJECT["name"]
    }


def _imports(package: str) -> dict[str, str]:
    """Third-party distribution → one file of ``package`` that imports it."""
    dists = packages_distributions()
    out: dict[str, str] = {}
    for path in sorted((ROOT / package).rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for name in names:
                top = name.partition(".")[0]
                if top in sys.stdlib_module_names or top in OURS:
                    continue
                assert top in dists, f"{path}: {top} is installed by no distribution"
                dist = _norm(dists[top][0])
                dist = PART_OF.get(dist, dist)
                out.setdefault(dist, str(path.relative_to(ROOT)))
    return out


@pytest.mark.parametrize("package", sorted(ROLES))
def test_declared_dependencies_are_what_the_package_imports(package: str) -> None:
    used = _imports(package)
    declared = _declared(ROLES[package])
    missing = {d: f for d, f in used.items() if d not in declared}
    assert not missing, f"{package} imports undeclared distributions: {missing}"
    runtime = RUNTIME_ONLY.get(package, {})
    own = (
        {_name(r) for r in PROJECT["dependencies"]} if package == "shared" else _own(ROLES[package])
    )
    unused = own - set(used) - set(runtime)
    assert not unused, f"{package}'s dependencies list what it never imports: {sorted(unused)}"
    assert set(runtime) <= own


def test_every_extra_has_its_role() -> None:
    assert set(PROJECT["optional-dependencies"]) == {"agent", "gcs", "sim", "test"}
    assert _declared(["agent"]).isdisjoint(NOT_IN_AGENT)


BLOCKER = """
import importlib.abc, sys
BLOCKED = set(sys.argv[1].split(","))
class Blocker(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name.partition(".")[0] in BLOCKED:
            raise ModuleNotFoundError(f"{name} is not installed on the companion", name=name)
        return None
sys.meta_path.insert(0, Blocker())
"""

AGENT_HELP = """
import argparse
import companion.cli
parser = argparse.ArgumentParser(prog="skyform")
companion.cli.register(parser.add_subparsers(dest="command"))
parser.parse_args(["agent", "--help"])
"""


def _run_blocked(code: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-c", BLOCKER + code, ",".join(NOT_IN_AGENT)],
        cwd=ROOT, capture_output=True, text=True, timeout=slow(60),
    )  # fmt: skip


def test_the_blocker_blocks() -> None:
    r = _run_blocked("import fastapi")
    assert r.returncode != 0
    assert "fastapi is not installed on the companion" in r.stderr


def test_the_companion_runs_without_gcs_or_sim_dependencies() -> None:
    modules = sorted(
        f"companion.{p.stem}" for p in (ROOT / "companion").glob("*.py") if p.stem != "__init__"
    )
    r = _run_blocked(f"import importlib\nfor m in {modules!r}: importlib.import_module(m)\n")
    assert r.returncode == 0, r.stderr
    r = _run_blocked(AGENT_HELP)
    assert r.returncode == 0, r.stderr
    assert "usage: skyform agent" in r.stdout
