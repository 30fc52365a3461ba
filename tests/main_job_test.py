"""The main job as its user waits for it: ``apac run`` returns with its PNGs written, its
``phases_s`` add up and fit in the command's wall time, and a plot that fails changes neither
the verdict nor the exit code."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import pytest

from apac import api
from apac.runtime.outcome import RunOutcome

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


@pytest.mark.timeout(300)
def test_the_main_job_returns_with_its_plots_and_phases_within_its_wall(run_apac, tmp_path):
    out = tmp_path / "main"
    t0 = time.time()
    p = run_apac("run", CONFIGS / "two_link.toml", "--duration", "0.5", "--out", out,
                 "--no-progress", out_dir=out)
    stdout, stderr = p.communicate(timeout=240)
    wall = time.time() - t0
    assert p.returncode == 0, stderr
    for png in ("errors.png", "commands.png", "cycle_latency.png"):  # there on return
        assert (out / png).stat().st_size > 10_000, png
    assert "plots (3 PNG)" in stdout and "outcome: ok" in stdout
    m = json.loads((out / "metrics.json").read_text())
    ph = m["phases_s"]
    parts = ph["startup"] + ph["loop"] + ph["finish"] + ph["plots"]
    assert ph["total"] == pytest.approx(parts)
    assert min(ph.values()) >= 0.0 and ph["loop"] > 0.0
    # the phases lie inside the command's life, seen from outside (its start is read from
    # /proc, to about 10 ms)
    assert ph["total"] <= wall + 0.05


def _metrics(transport: str = "zenoh") -> dict:
    return {"transport": transport, "robot": "two_link", "controller": "apac",
            "command_unit": ["N m", "N m"], "modes": ["torque", "torque"],
            "control_period_s": 0.001, "clock": "lockstep"}


class _Recorder:
    count = 0  # a telemetry of nothing: errors.png and commands.png are not drawn


def test_a_plot_drawn_beside_that_fails_warns_and_leaves_the_rest(tmp_path, capfd,
                                                                  monkeypatch):
    (tmp_path / "cycle_latency_s.npy").write_bytes(b"not an array")  # unreadable
    cfg = api.resolve(api.run_options(CONFIGS / "two_link.toml", {}))
    forked: list[int] = []
    fork = os.fork

    def recorded_fork() -> int:
        pid = fork()
        if pid:
            forked.append(pid)
        return pid

    monkeypatch.setattr(os, "fork", recorded_fork)
    api.write_plots(cfg, RunOutcome(_metrics(), _Recorder(), tmp_path), tmp_path)  # no raise
    err = capfd.readouterr().err
    assert f"apac: warning: cycle_latency.png not written into {tmp_path}" in err
    assert not list(tmp_path.glob("*.png"))
    assert len(forked) == 1
    with pytest.raises(ChildProcessError):  # the drawing process was waited for (reaped)
        os.waitpid(forked[0], os.WNOHANG)


def test_the_latency_plot_is_drawn_beside_and_there_on_return(tmp_path):
    import numpy as np

    np.save(tmp_path / "cycle_latency_s.npy", np.full(400, 2e-4) + np.arange(400) * 1e-8)
    cfg = api.resolve(api.run_options(CONFIGS / "two_link.toml", {}))
    api.write_plots(cfg, RunOutcome(_metrics(), _Recorder(), tmp_path), tmp_path)
    assert (tmp_path / "cycle_latency.png").stat().st_size > 10_000


def _broken(*args, **kw):
    raise OSError(28, "No space left on device")


def test_a_failing_plot_leaves_the_verdict_and_the_exit_code(tmp_path, monkeypatch):
    import apac.plots

    monkeypatch.setattr(apac.plots, "plot_errors", _broken)  # drawn by this process
    warned: list[str] = []
    r = api.run(CONFIGS / "two_link.toml", duration=0.2, transport="inproc",
                out=tmp_path / "r", warn=warned.append)
    assert r.outcome == "ok" and r.exit_code == 0
    assert json.loads((tmp_path / "r" / "metrics.json").read_text())["outcome"] == "ok"
    assert any("plots not written" in w and "No space left" in w for w in warned), warned
    assert not (tmp_path / "r" / "errors.png").exists()


def test_a_plot_that_fails_in_its_own_process_leaves_the_others(tmp_path, monkeypatch, capfd):
    import apac.plots

    monkeypatch.setattr(apac.plots, "plot_commands", _broken)  # drawn by a forked process
    warned: list[str] = []
    r = api.run(CONFIGS / "two_link.toml", duration=0.2, transport="inproc",
                out=tmp_path / "r", warn=warned.append)
    assert r.outcome == "ok" and r.exit_code == 0 and warned == []
    assert "commands.png not written" in capfd.readouterr().err
    assert (tmp_path / "r" / "errors.png").stat().st_size > 10_000
    assert not (tmp_path / "r" / "commands.png").exists()


def test_a_bus_runs_telemetry_is_read_only_when_plotted(tmp_path):
    from apac.runtime.supervisor import read_telemetry

    reads: list[int] = []
    cfg = api.resolve(api.run_options(CONFIGS / "two_link.toml", {}))

    def read():
        reads.append(1)
        return read_telemetry(cfg, tmp_path)  # no file: a recorder of nothing

    o = RunOutcome(_metrics(), read, tmp_path)
    assert reads == []
    assert o.recorder.count == 0 and o.recorder is o.recorder and reads == [1]


def test_exit_now_runs_the_exit_handlers_flushes_and_keeps_the_code(tmp_path):
    import subprocess
    import sys

    script = ("import atexit, threading, time\n"
              "from apac.cli import exit_now\n"
              "t = threading.Thread(target=lambda: (time.sleep(0.2), print('joined')))\n"
              "t.start()\n"
              "atexit.register(lambda: print('handler ran'))\n"
              "print('buffered', end=' ')\n"
              "exit_now(3)\n")
    p = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                       timeout=60)
    assert p.returncode == 3, p.stderr
    assert p.stdout.split() == ["buffered", "joined", "handler", "ran"]
