"""The forked child's handle and the child itself (``forked.py``): its exit code, its signals,
its stdout pipe, its environment, and when the supervisor may fork at all."""

from __future__ import annotations

import gc
import os
import signal
import subprocess
import threading
import time
from pathlib import Path

import pytest

from . import forked
from .forked import (
    Forked,
    can_fork,
    collector_off_to_exit,
    collector_paused,
    fork_command,
    fork_flushed,
    keep_to_exit,
    preload,
)

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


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


def test_a_forked_child_never_scans_what_it_inherited_and_the_parent_is_left_as_it_was(
        monkeypatch):
    monkeypatch.setattr(forked, "enabled", False)  # apac.run in a user's program
    assert gc.get_freeze_count() == 0
    read_end, write_end = os.pipe()
    pid = fork_flushed()
    if pid == 0:  # pragma: no cover - the child: every object it inherited is frozen
        os.write(write_end, str(gc.get_freeze_count()).encode())
        os._exit(0)
    os.close(write_end)
    frozen_in_child = int(os.read(read_end, 64))
    os.close(read_end)
    os.waitpid(pid, 0)
    assert frozen_in_child > 10_000  # the interpreter's, numpy's, this test run's objects
    assert gc.get_freeze_count() == 0  # the parent's collector sees its objects again


def test_the_collector_is_paused_and_restored_as_it_was():
    assert gc.isenabled()
    with collector_paused():
        assert not gc.isenabled()
    assert gc.isenabled()
    gc.disable()
    try:
        with collector_paused():
            pass
        assert not gc.isenabled()  # off before: off after
    finally:
        gc.enable()


def test_outside_the_apac_command_nothing_is_kept_and_the_collector_stays(monkeypatch):
    monkeypatch.setattr(forked, "enabled", False)
    kept = len(forked._kept)
    keep_to_exit(object())
    collector_off_to_exit()
    assert len(forked._kept) == kept and gc.isenabled()


def test_the_preload_loads_the_agents_compiled_cycle():
    """After ``preload("apac", cfg)``, an agent's first compiled cycle (built as the agent
    builds it, from its drive's answer) compiles and loads nothing more."""
    from numba.core.dispatcher import Dispatcher

    from apac import api
    from apac.build import build_agent_core, build_drives
    from joint_agent import basis_rows, hot, reference_rows

    def loaded() -> dict[str, int]:  # the compiled signatures of each kernel of the cycle
        return {f"{m.__name__}.{n}": len(d.overloads) for m in (hot, reference_rows, basis_rows)
                for n, d in vars(m).items() if isinstance(d, Dispatcher)}

    cfg = api.resolve(api.run_options(CONFIGS / "two_link.toml", {}))
    preload("apac", cfg)
    before = loaded()
    assert before["joint_agent.hot.hot_step"] == 1
    assert before["joint_agent.reference_rows.cosine_rows"] == 1  # the arm's references
    joint, drive = cfg.joints[1], build_drives(cfg)[1]
    step = build_agent_core(cfg, joint, "apac", drive.capabilities).compiled_step()
    step.prepare(0)
    assert loaded() == before
