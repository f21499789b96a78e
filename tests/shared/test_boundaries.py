"""The package boundaries the architecture promises: ``shared/`` imports no service, and no service imports
another. Services talk over HTTP through the contracts. Only a package whose pyproject declares a dependency on every
service (``services/bench/sm_bench``, the benches that drive several services in one process) may import them."""

from __future__ import annotations

import ast
import tomllib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
SHARED = REPO / "shared" / "supermimic"
SERVICES = {"sm_coordinator": "supermimic-coordinator", "sm_planner": "supermimic-planner",
            "sm_perception": "supermimic-perception", "sm_videogen": "supermimic-videogen",
            "sm_robot": "supermimic-robot"}  # package -> its distribution


def imported_packages(path: Path) -> list[tuple[int, str]]:
    """(line, top-level package) of every import in a module, nested ones (inside functions) included."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name.split(".")[0]) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.append((node.lineno, node.module.split(".")[0]))
    return found


def packages() -> list[Path]:
    """Every ``services/<x>/sm_<x>`` package."""
    return sorted(p for p in (REPO / "services").glob("*/sm_*") if p.is_dir() and (p / "__init__.py").exists())


def depends_on_every_service(package: Path) -> bool:
    project = tomllib.loads((package.parent / "pyproject.toml").read_text())["project"]
    return set(SERVICES.values()) <= {d.split("[")[0].split(";")[0].strip() for d in project["dependencies"]}


def test_shared_imports_no_service() -> None:
    modules = sorted(SHARED.rglob("*.py"))
    assert len(modules) > 20  # the walk reached the package
    banned = set(SERVICES) | {p.name for p in packages()}
    bad = [f"{m.relative_to(REPO)}:{line} imports {pkg}" for m in modules for line, pkg in imported_packages(m)
           if pkg in banned]
    assert not bad, "shared/ must not import a service (talk HTTP, or move the code):\n" + "\n".join(bad)


def test_only_the_bench_package_depends_on_every_service() -> None:
    names = {p.name for p in packages()}
    assert set(SERVICES) <= names
    assert {p.name for p in packages() if depends_on_every_service(p)} == {"sm_bench"}


@pytest.mark.parametrize("package", [p for p in packages() if not depends_on_every_service(p)], ids=lambda p: p.name)
def test_a_service_imports_only_shared_and_itself(package: Path) -> None:
    others = {p.name for p in packages()} - {package.name}
    bad = [f"{m.relative_to(REPO)}:{line} imports {pkg}" for m in sorted(package.rglob("*.py"))
           for line, pkg in imported_packages(m) if pkg in others]
    assert not bad, f"{package.name} may import only supermimic and itself:\n" + "\n".join(bad)


def test_the_checker_sees_nested_imports(tmp_path: Path) -> None:
    module = tmp_path / "m.py"
    module.write_text("import os\n\ndef f():\n    from sm_robot.sim import world\n    import sm_planner.bench as b\n")
    assert imported_packages(module) == [(1, "os"), (4, "sm_robot"), (5, "sm_planner")]


def test_every_project_module_imported_anywhere_exists() -> None:
    """An import of one of this project's modules names a module that exists, lazy imports inside functions included
    (a module moved to another package leaves no import of its old name behind: ``sm_perception.bench_gpu`` still
    imported the perception bench after it moved to ``sm_bench``, and failed only when run)."""
    import importlib.util

    ours = set(SERVICES) | {p.name for p in packages()} | {"supermimic"}
    missing = []
    for m in sorted([*SHARED.rglob("*.py"), *(REPO / "services").glob("*/sm_*/**/*.py")]):
        for node in ast.walk(ast.parse(m.read_text(), filename=str(m))):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                     [node.module] if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module else [])
            for name in names:
                if name.split(".")[0] in ours and importlib.util.find_spec(name) is None:
                    missing.append(f"{m.relative_to(REPO)}:{node.lineno} imports {name}")
    assert not missing, "imports of modules that do not exist:\n" + "\n".join(missing)
