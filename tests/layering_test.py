"""The layout's rules, checked on the source: who may import whom, no cycle between packages,
the shared vocabulary defined once, and no reference to a document outside the repository
(``docs/DESIGN.md`` section 6)."""

from __future__ import annotations

import ast
import functools
import os
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("contract", "joint_agent", "plant_sim", "bus", "apac")
ALLOWED = {  # package -> the packages of ours it may import (besides itself)
    "contract": set(),
    "joint_agent": {"contract"},
    "plant_sim": {"contract"},
    "bus": {"contract"},
    "apac": {"contract", "joint_agent", "plant_sim", "bus"},
}


def _sources(include_tests: bool = False) -> list[Path]:
    files = []
    for pkg in PACKAGES:
        for p in sorted((ROOT / pkg).rglob("*.py")):
            if include_tests or not (p.name.endswith("_test.py") or p.name == "conftest.py"):
                files.append(p)
    return files


def _module_of(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imports_of(path: Path) -> set[str]:
    """The absolute names of everything ``path`` imports (relative imports resolved)."""
    tree = ast.parse(path.read_text(), str(path))
    mod = _module_of(path)
    package = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            out.add(name)
    return out


@functools.cache  # the sources do not change during a run: parsed once, not once a test
def package_graph() -> dict[str, set[str]]:
    """Top-level package -> the top-level packages of ours it imports."""
    graph: dict[str, set[str]] = {p: set() for p in PACKAGES}
    for path in _sources():
        top = _module_of(path).split(".")[0]
        for name in imports_of(path):
            dep = name.split(".")[0]
            if dep in PACKAGES and dep != top:
                graph[top].add(dep)
    return graph


def test_relative_imports_resolve_to_absolute_names():
    names = imports_of(ROOT / "bus" / "can" / "apac" / "port.py")
    assert {"bus.can.apac.codec", "bus.errors", "contract.messages"} <= names


@pytest.mark.parametrize("pkg", PACKAGES)
def test_each_package_imports_only_what_its_layer_allows(pkg):
    graph = package_graph()
    assert graph[pkg] <= ALLOWED[pkg], (
        f"{pkg} imports {sorted(graph[pkg] - ALLOWED[pkg])}: not allowed by the layout")


def test_no_cycle_between_packages():
    graph = package_graph()
    seen: dict[str, int] = {}

    def visit(n: str, path: list[str]) -> None:
        if seen.get(n) == 1:
            raise AssertionError(f"import cycle: {' -> '.join(path + [n])}")
        if seen.get(n) == 2:
            return
        seen[n] = 1
        for m in sorted(graph[n]):
            visit(m, path + [n])
        seen[n] = 2

    for n in PACKAGES:
        visit(n, [])


@pytest.mark.parametrize("name", ["MODES", "DRIVE_KINDS", "COMMAND_UNITS", "SERVABLE_MODES",
                                  "FAULT_WATCHDOG", "FAULT_INVALID_COMMAND", "FAULT_STOPPED",
                                  "FAULT_MASK", "NAME_RULE", "CLOCKS"])
def test_the_vocabulary_is_defined_once(name):
    rule = re.compile(rf"^{name}\s*(:[^=]*)?=", re.M)
    where = [str(p.relative_to(ROOT)) for p in _sources() if rule.search(p.read_text())]
    assert where == ["contract/vocabulary.py"], f"{name} defined in {where}"


def test_no_file_cites_a_document_outside_the_repository():
    pattern = re.compile(r"\.\./shared|shared/DESIGN|LAYOUT-EXAMPLE|founding contract")
    def skipped(part: str) -> bool:
        return part.startswith(".") or part in ("venv", "runs", "build") \
            or part.endswith(".egg-info")

    files = []
    for folder, dirs, names in os.walk(ROOT):  # the skipped folders (.venv, ...) not walked
        dirs[:] = [d for d in dirs if not skipped(d)]
        files += [Path(folder) / n for n in names if not skipped(n) and Path(n).suffix in (
            ".py", ".md", ".toml", ".json5", ".urdf", ".txt")]
    hits = [str(p.relative_to(ROOT)) for p in files if pattern.search(p.read_text(errors="ignore"))
            and p.name != "layering_test.py"]
    assert hits == []
    design = ROOT / "docs" / "DESIGN.md"
    assert design.is_file()
    sections = re.findall(r"^## (\d)\. ", design.read_text(), re.M)
    assert sections == ["1", "2", "3", "4", "5", "6"]
