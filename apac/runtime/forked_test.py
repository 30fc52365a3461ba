"""The forked child's handle and the child itself (``forked.py``): its exit code, its signals,
its stdout pipe, its environment, and when the supervisor may fork at all."""

from __future__ import annotations

import os
import signal
import subprocess
import threading
import time

import pytest

from . import forked
from .forked import Forked, can_fork, fork_command


def test_a_forked_command_refusing_its_input_exits_2_with_one_line(tmp_path, capfd):
    child = fork_command(["plant", str(tmp_path / "missing.toml")], dict(os.environ))
    assert child.wait(60) == 2 and child.poll() == 2
    err = capfd.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("apac: error: ") and "file not found" in err[0]


def test_the_forked_commands_stdout_is_a_pipe_to_the_parent():
    child = fork_command(["--version"], dict(os.environ), pipe_stdout=True)
    assert child.stdout is not None
    text = child.stdout.read().decode()
    assert child.wait(60) == 0  # argparse's exit(0) is the child's exit code
    assert text.startswith("apac ") and text.endswith("\n")


def test_the_handle_waits_signals_and_reports_the_signal_as_a_negative_code():
    pid = os.fork()
    if pid == 0:  # pragma: no cover - the sleeping child
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        time.sleep(30)
        os._exit(0)
    child = Forked(pid, None)
    assert child.poll() is None
    with pytest.raises(subprocess.TimeoutExpired):
        child.wait(0.05)
    child.send_signal(signal.SIGTERM)
    assert child.wait(10) == -signal.SIGTERM
    child.kill()  # reaped: no signal goes to a PID that may be another process's by now
    assert child.returncode == -signal.SIGTERM


def test_only_the_apac_command_with_a_single_thread_forks(monkeypatch):
    threads = [1]  # what threading.active_count() says (other tests may leave threads)
    monkeypatch.setattr(forked.threading, "active_count", lambda: threads[0])
    monkeypatch.setattr(forked, "enabled", False)
    assert not can_fork()  # e.g. apac.run in a user's program
    monkeypatch.setattr(forked, "enabled", True)
    monkeypatch.delenv(forked.SPAWN_ENV, raising=False)
    assert can_fork()
    monkeypatch.setenv(forked.SPAWN_ENV, "exec")
    assert not can_fork()
    monkeypatch.delenv(forked.SPAWN_ENV)
    threads[0] = 2
    assert not can_fork()  # its locks would be copied held
    threads[0] = 1
    seen: list[bool] = []
    t = threading.Thread(target=lambda: seen.append(can_fork()))
    t.start()
    t.join()
    assert seen == [False] and can_fork()  # from the main thread only
