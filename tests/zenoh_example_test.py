"""docs/examples/zenoh_agent.py is an outside agent: it imports zenoh, msgpack and the
standard library, nothing of APAC-bus (its run: tests/outside_agent_run_test.py)."""

from __future__ import annotations

import ast
import sys

from .conftest import ROOT


def test_the_example_agent_imports_nothing_of_this_project():
    tree = ast.parse((ROOT / "docs" / "examples" / "zenoh_agent.py").read_text())
    names = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import)
             for a in n.names}
    names |= {(n.module or "").split(".")[0] for n in ast.walk(tree)
              if isinstance(n, ast.ImportFrom) and n.level == 0}
    names.discard("__future__")
    assert names - set(sys.stdlib_module_names) == {"zenoh", "msgpack"}
