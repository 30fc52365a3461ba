"""The python-can plug-in ``zenoh_can`` stands alone: of ours it imports ``contract`` at most,
besides the standard library, python-can and Zenoh (checked on the source, as
``tests/layering_test.py`` checks the packages)."""

from __future__ import annotations

import ast
import sys
from pathlib import Path

PLUGIN = Path(__file__).with_name("zenoh_can.py")
OURS = ("contract", "joint_agent", "plant_sim", "bus", "apac")
ALLOWED = {"contract", "can", "zenoh"}


def top_level_imports(path: Path) -> set[str]:
    """The top-level package of everything ``path`` imports; ``.`` for a relative import."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            out.add("." if node.level else (node.module or "").split(".")[0])
    return out


def test_zenoh_can_imports_only_contract_python_can_zenoh_and_the_standard_library():
    names = top_level_imports(PLUGIN)
    assert "." not in names, "zenoh_can must not import relatively (it is a stand-alone plug-in)"
    foreign = {n for n in names - ALLOWED if n not in sys.stdlib_module_names and n != "__future__"}
    assert not foreign, f"zenoh_can imports {sorted(foreign)}"
    assert not (names & set(OURS)) - {"contract"}, f"zenoh_can imports {sorted(names & set(OURS))}"
    assert {"can", "zenoh"} <= names


def test_the_entry_point_names_the_plugin():
    text = (Path(__file__).resolve().parents[3] / "pyproject.toml").read_text()
    assert 'zenoh_can = "bus.can.interfaces.zenoh_can:ZenohCanBus"' in text
