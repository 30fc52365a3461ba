"""The code's health, checked on the source with the tools a new maintainer would reach for:
no function above radon's grade C (cyclomatic complexity over 20), tests included, and no
code that vulture finds unused at 80 % confidence or more (outside the tests).

Rerun by hand: ``radon cc -n D -s contract joint_agent plant_sim bus apac benchmarks tests``
(lists nothing) and ``vulture`` (its settings are in ``pyproject.toml``)."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CODE = ("contract", "joint_agent", "plant_sim", "bus", "apac", "benchmarks")
TESTED = (*CODE, "tests")
"""Where the complexity is checked: the code and every test."""
MAX_COMPLEXITY = 20
"""Radon's grade C ends here: D (21-30) and worse are refused."""


def _python_files() -> list[Path]:
    return [p for pkg in TESTED for p in sorted((ROOT / pkg).rglob("*.py"))]


def test_no_function_above_grade_c():
    complexity = pytest.importorskip("radon.complexity")
    too_complex = []
    for path in _python_files():
        for block in complexity.cc_visit(path.read_text()):
            if block.complexity > MAX_COMPLEXITY:
                too_complex.append(f"{path.relative_to(ROOT)}:{block.lineno} {block.name} "
                                   f"{complexity.cc_rank(block.complexity)} ({block.complexity})")
    assert not too_complex, "\n".join(too_complex)


def test_vulture_finds_no_unused_code():
    vulture = pytest.importorskip("vulture")
    conf = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["vulture"]
    v = vulture.Vulture(verbose=False, ignore_names=conf["ignore_names"])
    v.scavenge([str(ROOT / p) for p in conf["paths"]])
    unused = [f"{Path(i.filename).relative_to(ROOT)}:{i.first_lineno} {i.typ} {i.name} "
              f"({i.confidence} %)"
              for i in v.get_unused_code(min_confidence=conf["min_confidence"])]
    assert not unused, "\n".join(unused)
