"""Shared helpers for whole-system tests: configs in temp folders, process cleanup by PID."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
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


def kill_tree(proc: subprocess.Popen, out_dir: Path | None = None) -> None:
    """Kill a supervisor we started and every child it recorded, by PID."""
    pids = []
    if out_dir is not None and (out_dir / "processes.json").exists():
        with contextlib.suppress(Exception):
            pids = list(json.loads((out_dir / "processes.json").read_text()).values())
    if proc.poll() is None:
        proc.kill()
        proc.wait(10)
    for pid in pids:
        if alive(pid):
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)


def wait_for(predicate, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        v = predicate()
        if v:
            return v
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


@pytest.fixture
def run_apac(tmp_path):
    """Start ``apac ...`` as a subprocess; always cleaned up (by PID) at the end."""
    started = []

    def start(*args, out_dir=None, **kw):
        kw.setdefault("preexec_fn", default_sigint)  # stoppable by SIGINT however started
        p = subprocess.Popen(apac_cmd(*args), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True, **kw)
        started.append((p, out_dir))
        return p

    yield start
    for p, out in started:
        kill_tree(p, out)
