"""Shared helpers for whole-system tests: configs in temp folders, the process harness
(:class:`Processes`, fixture ``run_apac``) and the ``system`` marker of every test that uses it.

The harness is the one the project's pytest plugin gives its users (``apac.pytest_plugin``,
fixture ``apac_runner``); ``run_apac`` takes it as it is, except that a process still running
at the end of a test is stopped without failing it (these tests leave runs to the teardown)."""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import json
import os
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from apac.pytest_plugin import (  # noqa: F401 - the tests import them from here
    Processes,
    alive,
    apac_cmd,
    default_sigint,
    wait_for,
)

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


def inproc_metrics(config: Path, controller: str = "apac", **overrides) -> dict:
    """The in-process run's metrics (``apac run --transport inproc`` writes the same
    ``metrics.json``), in the test's own process: a reference without an interpreter's
    start-up. ``overrides``: ``apac.config.load_config``'s (``duration_s``, ...)."""
    from apac.config import load_config
    from apac.runtime.inproc import run_inproc
    return run_inproc(load_config(config, **overrides), controller, None, progress=False,
                      warn=lambda line: None).metrics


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


@pytest.fixture
def run_apac():
    """The process harness of the whole-system tests (:class:`Processes`): every test that
    starts a process takes it, and is marked ``system`` for it."""
    procs = Processes()
    yield procs
    left = procs.stop_all()
    if left:
        pytest.fail("processes left after the test: " + "; ".join(left), pytrace=False)


@contextlib.contextmanager
def tmpfs(procs, path: Path, size: str) -> Iterator[Path]:
    """A tmpfs of ``size`` (``mount -t tmpfs -o size=...``) at the new folder ``path``, lazily
    unmounted at the end; the test is skipped where it cannot be mounted (not root, no
    tmpfs)."""
    path.mkdir()
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    r = procs.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)])
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({r.stderr.strip()[:200] or r.returncode})")
    try:
        yield path
    finally:
        procs.run(["umount", "-l", str(path)])


FILL_MARGIN_BYTES = 128 * 1024
"""Room that :func:`fill_tmpfs` first leaves above what the disk holds when it looks: what the
run may write between that look and the remount (two of the telemetry's 64 KiB writes)."""

_MS_REMOUNT = 32  # <sys/mount.h>


def fill_tmpfs(mount: Path, timeout_s: float = 30.0) -> int:
    """The tmpfs at ``mount`` fills at once: its size is cut to what it holds now plus a margin
    (``mount(2)`` with ``MS_REMOUNT``, ``size=...``), so that the run's writes find the disk
    full within that margin. A remount below what is held by then is refused and changes
    nothing: the run outgrew the margin meanwhile, and the next try doubles it (a writer
    faster than the look and the remount would otherwise win every try until it had written
    everything). Returns the new size.

    A filler process writing or ``fallocate``-ing until ENOSPC races the run for the last
    blocks: a write of the run that fails only while the filler's allocation is in progress
    (tmpfs undoes a failed ``fallocate``) makes the run give up its reserve, and the filler's
    next try takes that room too (a disk with a writer that never stops, not one that
    filled). The remount has no such moment."""
    libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
    deadline = time.monotonic() + timeout_s
    margin = FILL_MARGIN_BYTES
    while True:
        st = os.statvfs(mount)
        held = (st.f_blocks - st.f_bfree) * st.f_frsize
        size = min(held + margin, st.f_blocks * st.f_frsize)
        if libc.mount(b"tmpfs", str(mount).encode(), b"tmpfs", _MS_REMOUNT,
                      f"size={size}".encode()) == 0:
            return size
        err = os.strerror(ctypes.get_errno())
        if time.monotonic() > deadline:
            pytest.fail(f"could not cut the tmpfs {mount} to {size} bytes: {err}",
                        pytrace=False)
        margin *= 2


@dataclass
class SharedRun:
    """An ``apac run`` that ended (its exit code, output, folder), judged by several tests."""

    returncode: int
    stdout: str
    stderr: str
    out: Path
    children_left: list[int]  # its recorded children still running when it had ended

    @property
    def metrics(self) -> dict:
        return json.loads((self.out / "metrics.json").read_text())


class SharedRuns:
    """``shared_run(*args)``: ``apac run ARGS --out <its own folder>`` to its end, once per
    test session for each distinct command line; every test that asks for the same line reads
    the same finished run. Only for runs that the tests read and never act on (no signal, no
    pause, no process of their own beside it): tests that start the same run then pay for it
    once. The run has a timeout (killed then, by the harness) and its processes are stopped
    by PID at the end of the session (:class:`Processes`)."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.procs = Processes()
        self._runs: dict[tuple[str, ...], SharedRun] = {}

    def __call__(self, *args: object, timeout: float = 200) -> SharedRun:
        key = tuple(map(str, args))
        if key not in self._runs:
            out = self.root / f"run-{len(self._runs)}"
            p = self.procs("run", *key, "--out", out, out_dir=out)
            done = self.procs.communicate(p, timeout)
            pids = json.loads((out / "processes.json").read_text()) \
                if (out / "processes.json").exists() else {}
            left = [pid for pid in pids.values() if alive(pid)]
            self._runs[key] = SharedRun(done.returncode, done.stdout, done.stderr, out, left)
        return self._runs[key]


@pytest.fixture(scope="session")
def shared_run(tmp_path_factory):
    """The session's :class:`SharedRuns` (the tests that take it are ``system`` tests)."""
    runs = SharedRuns(tmp_path_factory.mktemp("shared-runs"))
    yield runs
    left = runs.procs.stop_all()
    if left:
        pytest.fail("processes left after the shared runs: " + "; ".join(left), pytrace=False)


# the two-link lockstep run over Zenoh that several modules judge (tests/zenoh_run_test.py
# against the in-process run, tests/auth_run_test.py authenticated by default and as the
# clean run beside the forged commands): one command line, so one run (``shared_run``)
LOCKSTEP_DURATION = "0.25"


def zenoh_lockstep_args(drive: str = "torque", config: Path | None = None) -> tuple:
    """``apac run`` arguments of the two-link (or ``config``) lockstep run over Zenoh."""
    return (config or CONFIGS / "two_link.toml", "--transport", "zenoh", "--drive", drive,
            "--duration", LOCKSTEP_DURATION, "--no-plots", "--no-progress")


SYSTEM_FIXTURES = ("run_apac", "shared_run")


def pytest_collection_modifyitems(config, items):
    """``system``: every test that starts processes (it takes ``run_apac`` or
    ``shared_run``) and every test of a ``*_run_test.py`` module. The tests that read a
    shared run go to one xdist worker (one group), whose session holds the runs: each run
    once in the whole suite, not once per worker."""
    for item in items:
        fixtures = getattr(item, "fixturenames", ())
        if any(f in fixtures for f in SYSTEM_FIXTURES) or item.path.name.endswith("_run_test.py"):
            item.add_marker(pytest.mark.system)
        if "shared_run" in fixtures:
            item.add_marker(pytest.mark.xdist_group("shared-runs"))
