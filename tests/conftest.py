"""Shared helpers for whole-system tests: configs in temp folders, the process harness
(:class:`Processes`, fixture ``run_apac``) and the ``system`` marker of every test that uses it."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"


def realtime_100hz_config(tmp_path: Path, max_error_deg: float = 60.0) -> Path:
    """``two_link_1khz.toml`` slowed to 100 Hz with PD gains for it: a real-time run that a
    loaded 2-core machine keeps up with (the clock rules, not the machine, under test). Those
    gains track loosely (PD max error about 39 deg), so the acceptance bound is
    ``max_error_deg`` (60 deg), not the default 5 deg."""
    return config_variant(tmp_path, "two_link_1khz.toml", replacements=[
        ("control_period_s = 0.001", "control_period_s = 0.01"), ("K = 25.0", "K = 4.0"),
        ("Lambda = 25.0", "Lambda = 5.0")],
        append=f"\n[acceptance]\nmax_error_deg = {max_error_deg}\n")


def config_variant(tmp_path: Path, name: str, replacements=(), append: str = "") -> Path:
    """Copy ``configs/<name>`` (and every URDF) into ``tmp_path`` with text replacements."""
    text = (CONFIGS / name).read_text()
    for old, new in replacements:
        assert old in text, old
        text = text.replace(old, new, 1)
    for urdf in CONFIGS.glob("*.urdf"):
        (tmp_path / urdf.name).write_text(urdf.read_text())
    p = tmp_path / name
    p.write_text(text + append)
    return p


def default_sigint() -> None:
    """``preexec_fn`` of a child a test stops with SIGINT: SIGINT back to its default action
    in the child, whatever the suite inherited. A shell that runs pytest as a background job
    starts it with SIGINT ignored, an ignored signal stays ignored across exec, and Python
    then installs no KeyboardInterrupt handler: ``python -m can.logger`` would never stop.
    (``Popen(restore_signals=True)`` restores SIGPIPE, SIGXFZ and SIGXFSZ only.)"""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def apac_cmd(*args) -> list[str]:
    return [sys.executable, "-m", "apac.cli", *map(str, args)]


def alive(pid: int) -> bool:
    """True if ``pid`` exists and is not a zombie."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except (FileNotFoundError, ProcessLookupError):  # gone (the read can race the exit)
        return False


def wait_for(predicate, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        v = predicate()
        if v:
            return v
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def _stat(pid: int) -> list[str] | None:
    """The fields of ``/proc/<pid>/stat`` after the command (state, ppid, ...), or None."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[-1].split()
    except (FileNotFoundError, ProcessLookupError):
        return None


def _descendants(roots: set[int]) -> set[int]:
    """Every living process under ``roots`` (by the parent PID of each one in /proc)."""
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit() and (st := _stat(int(entry))) is not None and st[0] != "Z":
            children.setdefault(int(st[1]), []).append(int(entry))
    found: set[int] = set()
    todo = list(roots)
    while todo:
        for c in children.get(todo.pop(), ()):
            if c not in found:
                found.add(c)
                todo.append(c)
    return found


def _recorded_children(out_dir: Path | None) -> set[int]:
    """The PIDs a supervisor recorded in ``<out>/processes.json`` (plant and agents)."""
    if out_dir is None or not (out_dir / "processes.json").exists():
        return set()
    with contextlib.suppress(Exception):
        return set(json.loads((out_dir / "processes.json").read_text()).values())
    return set()


class Processes:
    """Every process one test starts (``tests/`` uses no other way to start one).

    ``procs("run", cfg, ...)`` starts ``apac run cfg ...`` (stdout and stderr piped, text);
    ``procs.start(cmd, ...)`` any command, with Popen's keywords; ``procs.run(cmd, timeout=)``
    one to its end, as ``subprocess.run`` (killed at the timeout, which fails the test);
    ``out_dir=`` names the folder where an ``apac run`` records its children
    (``processes.json``). At teardown every process started, each child it recorded and every
    descendant is stopped by its PID (SIGKILL); the test fails if one is left alive, or if a
    process that had ended by itself left a recorded child running.
    """

    def __init__(self, grace_s: float = 10.0) -> None:
        self.grace_s = grace_s  # how long the children of an ended process may take to end
        self._started: list[tuple[subprocess.Popen, Path | None]] = []
        self.stderr: dict[int, list[str]] = {}
        # clock ticks since boot, as /proc/<pid>/stat's start time: a PID recorded by a run
        # and reused since by a process older than the test is never taken for one of ours
        self._since = int(time.clock_gettime(time.CLOCK_BOOTTIME) * os.sysconf("SC_CLK_TCK"))

    def _ours(self, pid: int) -> bool:
        """``pid`` is alive (not a zombie) and started during this test."""
        st = _stat(pid)
        return st is not None and st[0] != "Z" and int(st[19]) >= self._since - 1

    def __call__(self, *args, out_dir: Path | None = None, **kw) -> subprocess.Popen:
        return self.start(apac_cmd(*args), out_dir=out_dir, **kw)

    def start(self, cmd, *, out_dir: Path | None = None, collect_stderr: bool = False,
              **kw) -> subprocess.Popen:
        """Start ``cmd``; ``collect_stderr``: its stderr lines go to ``self.stderr[pid]``
        (a reader thread), as they come."""
        kw.setdefault("stdout", subprocess.PIPE)
        kw.setdefault("stderr", subprocess.PIPE)
        kw.setdefault("text", True)
        kw.setdefault("preexec_fn", default_sigint)  # stoppable by SIGINT however started
        p = subprocess.Popen(cmd, **kw)
        self._started.append((p, out_dir))
        if collect_stderr:
            lines = self.stderr.setdefault(p.pid, [])

            def collect() -> None:
                with contextlib.suppress(ValueError, OSError):  # closed at teardown
                    for line in p.stderr:
                        lines.append(line)

            threading.Thread(target=collect, daemon=True).start()
        return p

    def run(self, cmd, *, timeout: float = 120, input: str | None = None,
            **kw) -> subprocess.CompletedProcess:
        """Run ``cmd`` to its end (stdout and stderr captured, text)."""
        if input is not None:
            kw.setdefault("stdin", subprocess.PIPE)
        p = self.start(cmd, **kw)
        try:
            out, err = p.communicate(input, timeout=timeout)
        except subprocess.TimeoutExpired:
            p.kill()
            p.communicate()
            raise
        return subprocess.CompletedProcess(p.args, p.returncode, out, err)

    def stop_all(self) -> list[str]:
        """Stop every process by its PID; what was left (one line each), none if clean."""
        left = self._leaks()
        roots = {p.pid for p, _ in self._started if p.poll() is None}
        pids = _descendants(roots)  # before the kill: then they are still found by parent
        for _, out in self._started:
            pids |= _recorded_children(out)
        self._kill(pids - roots)
        left += self._survivors(pids)
        self._close_pipes()
        return left

    def _leaks(self) -> list[str]:
        """Children recorded by a process that ended by itself (not killed by the test) that
        are still running ``grace_s`` later."""
        left: list[str] = []
        for p, out in self._started:
            if p.poll() is None or p.returncode == -signal.SIGKILL:
                continue
            kids = _recorded_children(out)
            with contextlib.suppress(AssertionError):
                wait_for(lambda kids=kids: not any(map(self._ours, kids)), self.grace_s,
                         "children")
            left += [f"pid {k} (recorded in {out}/processes.json) outlived pid {p.pid}"
                     for k in kids if self._ours(k)]
        return left

    def _kill(self, others: set[int]) -> None:
        """SIGKILL every process started, then every other one of ours in ``others``."""
        for p, _ in self._started:
            if p.poll() is None:
                p.kill()
        for pid in others:
            if self._ours(pid):
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)

    def _survivors(self, pids: set[int]) -> list[str]:
        left: list[str] = []
        for p, _ in self._started:
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(10)
            if p.poll() is None:
                left.append(f"pid {p.pid} ({' '.join(map(str, p.args))[:80]}) survived SIGKILL")
        with contextlib.suppress(AssertionError):
            wait_for(lambda: not any(map(self._ours, pids)), 10, "every process to end")
        return left + [f"pid {k} survived SIGKILL" for k in pids if self._ours(k)]

    def _close_pipes(self) -> None:
        for p, _ in self._started:
            for f in (p.stdin, p.stdout, p.stderr):
                if f is not None:
                    with contextlib.suppress(Exception):
                        f.close()


@pytest.fixture
def run_apac():
    """The process harness of the whole-system tests (:class:`Processes`): every test that
    starts a process takes it, and is marked ``system`` for it."""
    procs = Processes()
    yield procs
    left = procs.stop_all()
    if left:
        pytest.fail("processes left after the test: " + "; ".join(left), pytrace=False)


def pytest_collection_modifyitems(config, items):
    """``system``: every test that starts processes (it takes ``run_apac``) and every test of
    a ``*_run_test.py`` module."""
    for item in items:
        if "run_apac" in getattr(item, "fixturenames", ()) or \
                item.path.name.endswith("_run_test.py"):
            item.add_marker(pytest.mark.system)
