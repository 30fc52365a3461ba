"""The children of ``apac run`` are forked from its supervisor (``apac/runtime/forked.py``):
real processes of their own, ended and reported as started ones are, with the same bits as
fresh interpreters (``APAC_SPAWN=exec``) give."""

from __future__ import annotations

import json
import os
import signal
import subprocess
from pathlib import Path

import numpy as np
import pytest

from apac.runtime.forked import SPAWN_ENV
from apac.telemetry import read_mcap_cycles

from .conftest import CONFIGS, alive, wait_for


def _status(pid: int) -> dict[str, str]:
    lines = Path(f"/proc/{pid}/status").read_text().splitlines()
    return dict(line.split(":\t", 1) for line in lines if ":\t" in line)


def _env(spawn: str) -> dict[str, str]:
    return dict(os.environ, **{SPAWN_ENV: spawn}) if spawn else dict(os.environ)


def _going(run_apac, out: Path, spawn: str) -> tuple[subprocess.Popen, dict[str, int]]:
    """A 60 s lockstep run over Zenoh, its loop going."""
    p = run_apac("run", CONFIGS / "two_link.toml", "--duration", "60", "--out", out,
                 "--no-plots", "--no-progress", out_dir=out, env=_env(spawn))
    pids = wait_for(lambda: (out / "processes.json").exists() and json.loads(
        (out / "processes.json").read_text()), 60, "processes.json")
    wait_for(lambda: (out / "telemetry.mcap").exists()
             and (out / "telemetry.mcap").stat().st_size > 100_000, 60, "telemetry")
    return p, pids


@pytest.mark.system
@pytest.mark.timeout(120)
@pytest.mark.parametrize("spawn", ["", "exec"])
def test_a_killed_child_ends_the_run_as_it_would_a_started_one(run_apac, tmp_path, spawn):
    """Forked (the default) or started afresh (``APAC_SPAWN=exec``): three processes of their
    own, children of the supervisor (forked ones run the supervisor's own command line, not
    ``apac agent``); SIGKILL of an agent ends the run alike, exit 1, named, nothing left."""
    out = tmp_path / (spawn or "fork")
    p, pids = _going(run_apac, out, spawn)
    assert sorted(pids) == ["agent joint1", "agent joint2", "plant"]
    assert len(set(pids.values())) == 3 and p.pid not in pids.values()
    sup_cmdline = Path(f"/proc/{p.pid}/cmdline").read_bytes()
    for name, pid in pids.items():
        status = _status(pid)
        assert status["Tgid"] == str(pid) and status["PPid"] == str(p.pid)  # a process
        cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
        assert (cmdline == sup_cmdline) == (spawn == ""), name
    victim = pids["agent joint1"]
    os.kill(victim, signal.SIGKILL)
    _, stderr = p.communicate(timeout=30)
    assert p.returncode == 1
    m = json.loads((out / "metrics.json").read_text())
    assert m["outcome"] == "aborted" and m["stopped_by_signal"] is None
    assert m["reasons"][0] == (f"agent joint1 (pid {victim}) exited with code -9 (killed by "
                               "SIGKILL); run stopped")
    assert m["reasons"][0] in stderr
    wait_for(lambda: not any(alive(pid) for pid in pids.values()), 10, "children to exit")


@pytest.mark.system
@pytest.mark.timeout(180)
def test_forked_children_give_the_bits_of_started_ones(run_apac, tmp_path):
    """The same lockstep run with forked children and with fresh interpreters: the same
    metrics' figures and the same telemetry, to the last bit; the plant's lines reach the
    supervisor's output in both."""
    got = {}
    for spawn in ("", "exec"):
        out = tmp_path / (spawn or "fork")
        p = run_apac("run", CONFIGS / "two_link.toml", "--duration", "0.3", "--out", out,
                     "--no-plots", "--no-progress", out_dir=out, env=_env(spawn))
        stdout, stderr = p.communicate(timeout=120)
        assert p.returncode == 0, stderr
        assert "outcome: ok" in stdout
        m = json.loads((out / "metrics.json").read_text())
        cycles = read_mcap_cycles(out / "telemetry.mcap")
        got[spawn] = (m, np.array([c["q"] + c["command"] for c in cycles]))
    (mf, qf), (me, qe) = got[""], got["exec"]
    assert mf["cycles"] == me["cycles"] == len(qf) == 1200
    for key in ("rms_error_deg", "max_error_deg"):
        assert mf[key] == me[key]
    assert qf.tobytes() == qe.tobytes()


@pytest.mark.system
@pytest.mark.timeout(180)
@pytest.mark.parametrize("spawn", ["", "exec"])
def test_an_in_process_runs_plots_are_there_when_it_returns(run_apac, tmp_path, spawn):
    """``apac run --transport inproc``: its plots drawn by a process forked before the run
    (the default) or by the run's own process (``APAC_SPAWN=exec``), written when the command
    returns, after the verdict; the plots' time in ``phases_s``."""
    out = tmp_path / "inproc"
    p = run_apac("run", CONFIGS / "two_link.toml", "--transport", "inproc", "--duration",
                 "0.3", "--out", out, "--no-progress", env=_env(spawn))
    stdout, stderr = p.communicate(timeout=120)
    assert p.returncode == 0, stderr
    assert "plots (2 PNG)" in stdout and "outcome: ok" in stdout
    for name in ("errors.png", "commands.png"):
        assert (out / name).stat().st_size > 10_000
    m = json.loads((out / "metrics.json").read_text())
    assert m["outcome"] == "ok" and m["phases_s"]["plots"] > 0
