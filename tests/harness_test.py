"""The process harness of the whole-system tests (``tests/conftest.py``, fixture ``run_apac``):
every process a test starts, and every descendant, is stopped by its PID at teardown; a child
that a process which ended by itself recorded and left running is reported (the test fails)."""

from __future__ import annotations

import json
import sys

import pytest

from .conftest import Processes, alive, wait_for

pytestmark = pytest.mark.system

# a process that starts a sleeping child, records it as apac run does (processes.json), says
# its PID and then either waits (``wait``) or ends at once (``leave``)
PARENT = r"""
import json, subprocess, sys, time
child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
with open(sys.argv[1], "w") as f:
    json.dump({"plant": child.pid}, f)
print(child.pid, flush=True)
if sys.argv[2] == "wait":
    time.sleep(120)
"""


def _parent(procs: Processes, tmp_path, how: str) -> tuple[object, int]:
    p = procs.start([sys.executable, "-c", PARENT, str(tmp_path / "processes.json"), how],
                    out_dir=tmp_path)
    child = int(p.stdout.readline())
    assert alive(child)
    return p, child


def test_a_running_process_and_its_descendants_are_stopped_by_pid(tmp_path):
    procs = Processes()
    p, child = _parent(procs, tmp_path, "wait")
    assert procs.stop_all() == []
    assert p.poll() is not None
    wait_for(lambda: not alive(child), 10, "the child to be gone")
    assert json.loads((tmp_path / "processes.json").read_text()) == {"plant": child}


def test_a_child_left_behind_by_a_process_that_ended_fails_the_test(tmp_path):
    procs = Processes(grace_s=0.5)
    p, child = _parent(procs, tmp_path, "leave")
    assert p.wait(30) == 0 and alive(child)  # the parent ended; its child runs on
    (left,) = procs.stop_all()
    assert f"pid {child} (recorded in {tmp_path}/processes.json) outlived pid {p.pid}" == left
    wait_for(lambda: not alive(child), 10, "the child to be killed all the same")


def test_run_gives_the_output_and_kills_at_the_timeout(tmp_path):
    procs = Processes()
    r = procs.run([sys.executable, "-c", "import sys; print(sys.stdin.read()[::-1])"],
                  input="abc", timeout=60)
    assert (r.returncode, r.stdout) == (0, "cba\n")
    with pytest.raises(Exception, match="timed out"):
        procs.run([sys.executable, "-c", "import time; time.sleep(120)"], timeout=0.5)
    assert procs.stop_all() == []
