"""``docs/api.md`` runs: every block of Python in it, in order, in one namespace, in a folder
that holds ``configs/`` (the examples' paths are the repository's). It runs whole robots and a
Zenoh run (a plant and agent processes), hence ``system``."""

from __future__ import annotations

import json
import os
import re
import signal
from pathlib import Path

import pytest

from apac.pytest_plugin import alive

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "api.md"

pytestmark = pytest.mark.system


def python_blocks(text: str) -> list[str]:
    """The ```python blocks of a Markdown text."""
    return re.findall(r"^```python\n(.*?)^```$", text, flags=re.S | re.M)


def test_the_blocks_are_found():
    blocks = python_blocks(DOC.read_text())
    assert len(blocks) == 7
    assert blocks[0].startswith("import apac\n")


def test_every_example_of_docs_api_md_runs(tmp_path, monkeypatch, capsys):
    (tmp_path / "configs").symlink_to(ROOT / "configs")
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    for i, block in enumerate(python_blocks(DOC.read_text())):
        exec(compile(block, f"{DOC}: python block {i + 1}", "exec"), namespace)  # noqa: S102
    printed = capsys.readouterr().out
    # the errors the second block prints are the ones it says it prints
    assert "argument --drive: invalid choice: 'hydraulic' (choose from 'torque', 'current', " \
           "'voltage')\n--duration = -1.0: must be a number > 0\n'speed': not an override" \
           in printed
    assert (tmp_path / "runs" / "api-smoke" / "runs.csv").exists()
    # apac.run over Zenoh returned when its plant and agents had ended (any left: killed by
    # PID, and the test fails)
    pids = json.loads((tmp_path / "runs" / "api-two_link-zenoh" / "processes.json").read_text())
    left = [pid for pid in pids.values() if alive(pid)]
    for pid in left:
        os.kill(pid, signal.SIGKILL)
    assert len(pids) == 3 and left == []
