"""A run tells the truth: each case where a verdict could lie becomes the right outcome and exit
code, with real processes (in process, and plant + agents over Zenoh on loopback), each with a
timeout and killed by PID at the end."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import pytest

from apac.telemetry import read_mcap_cycles

from .conftest import (
    CONFIGS,
    alive,
    apac_cmd,
    config_variant,
    fill_tmpfs,
    realtime_100hz_config,
    tmpfs,
    wait_for,
)


def _finish(p: subprocess.Popen, timeout: float = 120) -> tuple[str, str]:
    return p.communicate(timeout=timeout)  # past it: failed, and killed by the harness


def _metrics(out: Path) -> dict:
    return json.loads((out / "metrics.json").read_text())


def _no_child_left(out: Path) -> None:
    pids = json.loads((out / "processes.json").read_text())
    wait_for(lambda: not any(alive(pid) for pid in pids.values()), 10, "children to exit")


@pytest.mark.timeout(60)
def test_inproc_divergence_is_diverged_exit_1_without_a_numpy_warning(run_apac, tmp_path):
    out = tmp_path / "d"
    p = run_apac("run", CONFIGS / "two_link.toml", "--transport", "inproc", "--control-period",
                 "0.01", "--out", out, "--no-plots")
    _, stderr = _finish(p)
    assert p.returncode == 1
    assert "RuntimeWarning" not in stderr and "Traceback" not in stderr
    m = _metrics(out)
    assert m["outcome"] == "diverged" and not m["completed"] and not m["stable"]
    assert m["reasons"][0] == ("joint1, joint2: the plant diverged (non-finite state) at cycle 5 "
                               "(t = 0.0500 s)")


@pytest.mark.timeout(120)
def test_zenoh_divergence_is_the_same_verdict(run_apac, tmp_path):
    out = tmp_path / "d"
    p = run_apac("run", CONFIGS / "two_link.toml", "--control-period", "0.01", "--out", out,
                 "--no-plots", out_dir=out)
    _finish(p)
    assert p.returncode == 1
    m = _metrics(out)
    assert m["outcome"] == "diverged"
    assert m["reasons"][0] == ("joint1, joint2: the plant diverged (non-finite state) at cycle 5 "
                               "(t = 0.0500 s)")
    _no_child_left(out)


@pytest.mark.timeout(60)
def test_tracking_past_the_acceptance_bound_is_tracking_lost(run_apac, tmp_path):
    # a bound below what the two-link reaches (max 0.031 deg on joint1): the run fails, saying
    # where; the per-joint override keeps joint2 out of it
    cfg = config_variant(tmp_path, "two_link.toml", append="""
[acceptance]
max_error_deg = 0.01
[joints.joint2.acceptance]
max_error_deg = 1.0
""")
    out = tmp_path / "t"
    p = run_apac("run", cfg, "--transport", "inproc", "--duration", "0.5", "--out", out,
                 "--no-plots")
    _, stderr = _finish(p)
    assert p.returncode == 1, stderr
    m = _metrics(out)
    assert m["outcome"] == "tracking_lost"
    assert len(m["reasons"]) == 1 and m["reasons"][0].startswith(
        "joint1: tracking error") and "exceeds the bound 0.01 deg from cycle" in m["reasons"][0]


@pytest.mark.timeout(150)
@pytest.mark.realtime
def test_a_latched_watchdog_in_a_realtime_run_is_faulted_exit_1(run_apac, tmp_path):
    """The issue's first lie: joint2's watchdog latched, the run said `completed`, exit 0.
    Here joint2's agent is stopped (SIGSTOP) for 0.6 s of a 2 s real-time run: its drive
    latches and the joint falls past its 60 deg bound. The resumed agent re-arms its drive
    (recovery, tests/recovery_run_test.py), but the fall stays in the verdict."""
    cfg = realtime_100hz_config(tmp_path, max_error_deg=60.0)  # PD at 100 Hz: 39 deg max
    out = tmp_path / "r"
    p = run_apac("run", cfg, "--clock", "realtime", "--controller", "pd", "--duration", "2",
                 "--out", out, "--no-plots", "--no-progress", out_dir=out)
    pids = wait_for(lambda: (out / "processes.json").exists()
                    and json.loads((out / "processes.json").read_text()), 60, "processes")
    wait_for(lambda: (out / "telemetry.mcap").exists(), 60, "the run to start")
    time.sleep(0.5)
    victim = pids["agent joint2"]
    os.kill(victim, signal.SIGSTOP)
    try:
        time.sleep(0.6)
    finally:
        os.kill(victim, signal.SIGCONT)
    _, stderr = _finish(p)
    assert p.returncode == 1, stderr
    m = _metrics(out)
    assert m["outcome"] == "faulted" and not m["completed"]
    # joint2's latch makes the verdict (on a loaded host joint1's late agent may latch its
    # drive too, even first: measured under two busy loops on 2 cores)
    assert any(r.startswith("joint2: drive fault (watchdog) latched at cycle ")
               for r in m["reasons"]), m["reasons"]
    assert any(r.startswith("joint2: tracking error") for r in m["reasons"])
    assert "joint2" in [c["joint"] for c in m["fault_clears"]]  # re-armed on resume
    assert "outcome: faulted" in stderr
    _no_child_left(out)


def _long_run(run_apac, tmp_path, name="z", telemetry_bytes=200_000):
    """A 60 s lockstep run over Zenoh, going (``telemetry_bytes`` of telemetry written)."""
    out = tmp_path / name
    p = run_apac("run", CONFIGS / "two_link.toml", "--duration", "60", "--out", out,
                 "--no-plots", "--no-progress", out_dir=out)
    pids = wait_for(lambda: (out / "processes.json").exists() and json.loads(
        (out / "processes.json").read_text()), 60, "processes.json")
    wait_for(lambda: (out / "telemetry.mcap").exists()
             and (out / "telemetry.mcap").stat().st_size > telemetry_bytes, 60, "telemetry")
    return p, out, pids


def _telemetry_is_every_cycle(out: Path, m: dict) -> None:
    """The run stopped short, and its telemetry has every cycle it completed, in order."""
    assert not m["completed"] and m["cycles"] > 0
    cycles = read_mcap_cycles(out / "telemetry.mcap")
    assert len(cycles) == m["cycles"]  # every completed cycle is in the file
    assert [c["cycle"] for c in cycles] == list(range(m["cycles"]))


@pytest.mark.timeout(120)
def test_a_killed_plant_leaves_metrics_naming_it_and_a_readable_telemetry(run_apac, tmp_path):
    p, out, pids = _long_run(run_apac, tmp_path, telemetry_bytes=600_000)  # > 1000 cycles
    os.kill(pids["plant"], signal.SIGKILL)
    _, stderr = _finish(p, 30)
    assert p.returncode == 1
    m = _metrics(out)
    assert m["outcome"] == "aborted" and m["written_by"] == "supervisor"
    assert m["reasons"][0] == (f"plant (pid {pids['plant']}) exited with code -9 (killed by "
                               f"SIGKILL); run stopped")
    cycles = read_mcap_cycles(out / "telemetry.mcap")  # no footer: read record by record
    assert len(cycles) == m["cycles"] > 1000
    assert [c["cycle"] for c in cycles] == list(range(len(cycles)))
    _no_child_left(out)
    recovered = out / "fixed.mcap"
    r = run_apac("recover", out / "telemetry.mcap", "--out", recovered)
    _finish(r, 30)
    assert r.returncode == 0
    from mcap.reader import make_reader

    with open(recovered, "rb") as f:  # a complete file: the summary reader takes it
        assert sum(1 for _ in make_reader(f).iter_messages()) == len(cycles)


@pytest.mark.timeout(120)
def test_a_killed_agent_is_named_in_metrics(run_apac, tmp_path):
    """A dead agent ends the run, named on stderr and in metrics.json, no child left."""
    p, out, pids = _long_run(run_apac, tmp_path)
    victim = pids["agent joint2"]
    os.kill(victim, signal.SIGKILL)
    _, stderr = _finish(p, 30)
    assert p.returncode == 1
    assert f"agent joint2 (pid {victim}) exited with code -9" in stderr
    m = _metrics(out)
    assert m["outcome"] == "aborted"
    assert m["reasons"][0] == (f"agent joint2 (pid {victim}) exited with code -9 (killed by "
                               f"SIGKILL); run stopped")
    assert m["stopped_by_signal"] is None  # the run was not interrupted: a process died
    _no_child_left(out)


@pytest.mark.timeout(120)
def test_sigterm_is_interrupted_exit_130_with_the_signal_received(run_apac, tmp_path):
    """SIGTERM stops every child and keeps the telemetry (SIGINT: the next test)."""
    p, out, _ = _long_run(run_apac, tmp_path)
    p.send_signal(signal.SIGTERM)
    _finish(p, 30)
    assert p.returncode == 130
    _no_child_left(out)
    m = _metrics(out)
    assert m["outcome"] == "interrupted" and m["stopped_by_signal"] == signal.SIGTERM
    assert m["reasons"][0] == f"interrupted by signal {int(signal.SIGTERM)}"
    _telemetry_is_every_cycle(out, m)


@pytest.mark.timeout(120)
def test_a_second_run_into_the_same_folder_is_refused(run_apac, tmp_path):
    p, out, _ = _long_run(run_apac, tmp_path)
    for transport in ("zenoh", "inproc"):
        q = run_apac("run", CONFIGS / "two_link.toml", "--transport", transport, "--duration",
                     "0.1", "--out", out, "--no-plots")
        _, stderr = _finish(q, 60)
        assert q.returncode == 2
        assert stderr.count("\n") == 1 and f"pid {p.pid}) is writing into it" in stderr
    assert p.poll() is None  # the first run goes on
    # then SIGINT stops every child of it and keeps the telemetry: one run's, intact
    p.send_signal(signal.SIGINT)
    _finish(p, 30)
    assert p.returncode != 0
    _no_child_left(out)
    _telemetry_is_every_cycle(out, _metrics(out))


@pytest.mark.timeout(60)
def test_a_folder_with_another_runs_files_is_cleared(run_apac, tmp_path):
    out = tmp_path / "o"
    out.mkdir()
    (out / "metrics.json").write_text('{"outcome": "ok", "completed": true}')
    (out / "errors.png").write_bytes(b"old")
    (out / "agent-joint1.json").write_text("{}")  # an agent's own-work record
    (out / "notes.txt").write_text("mine")
    p = run_apac("run", CONFIGS / "two_link.toml", "--transport", "inproc", "--control-period",
                 "0.01", "--out", out, "--no-plots")
    _finish(p)
    assert p.returncode == 1
    assert _metrics(out)["outcome"] == "diverged"
    assert not (out / "errors.png").exists() and (out / "notes.txt").read_text() == "mine"
    assert not (out / "agent-joint1.json").exists()


@pytest.mark.timeout(60)
@pytest.mark.parametrize("transport", ["inproc", "zenoh"])
def test_an_unwritable_out_is_one_line_exit_2_before_any_process(run_apac, tmp_path, transport):
    blocker = tmp_path / "file"
    blocker.write_text("")
    p = run_apac("run", CONFIGS / "two_link.toml", "--transport", transport, "--duration", "0.1",
                 "--out", blocker / "sub", "--no-plots")
    _, stderr = _finish(p)
    assert p.returncode == 2
    assert stderr.count("\n") == 1 and "not writable" in stderr and "--out" in stderr


@pytest.mark.timeout(60)
def test_a_full_out_is_refused_up_front(run_apac, tmp_path):
    with tmpfs(run_apac, tmp_path / "small", "1m") as mnt:
        p = run_apac("run", CONFIGS / "two_link.toml", "--out", mnt / "run", "--no-plots")
        _, stderr = _finish(p)
        assert p.returncode == 2
        assert stderr.count("\n") == 1 and "MB free; the run needs about" in stderr


@pytest.mark.timeout(60)
def test_a_disk_that_fills_during_the_run_ends_it_cleanly(run_apac, tmp_path):
    """The issue's hang: the disk fills while the plant writes telemetry. The run ends (well
    under 10 s after the disk is full), exit 1, outcome aborted naming the write, no process
    left."""
    with tmpfs(run_apac, tmp_path / "small", "12m") as mnt:
        out = mnt / "run"
        p = run_apac("run", CONFIGS / "two_link.toml", "--duration", "5", "--out", out,
                     "--no-plots", "--no-progress", out_dir=out)
        wait_for(lambda: (out / "telemetry.mcap").exists()
                 and (out / "telemetry.mcap").stat().st_size > 300_000, 40, "telemetry")
        fill_tmpfs(mnt)
        t_full = time.monotonic()
        _, stderr = _finish(p, 30)
        took = time.monotonic() - t_full
        print(f"disk full -> run ended in {took:.2f} s, exit {p.returncode}", stderr)
        assert took < 10 and p.returncode in (1, 2)
        _no_child_left(out)
        m = _metrics(out)
        assert m["outcome"] == "aborted"
        assert any("the disk filled during the run" in r or "No space left on device" in r
                   for r in m["reasons"]), m["reasons"]


@pytest.mark.timeout(120)
@pytest.mark.parametrize("writer", ["process", "inline"])
def test_a_disk_that_fills_during_an_in_process_run_is_one_line(run_apac, tmp_path, writer):
    """The disk fills while the in-process run writes its MCAP (the up-front check passed):
    exit 1, ``metrics.json`` written (outcome aborted, the fill named: the folder's reserve
    made room for it), no traceback, with either writer."""
    cfg = config_variant(tmp_path, "two_link.toml", append=f'\n[telemetry]\nwriter = "{writer}"\n')
    with tmpfs(run_apac, tmp_path / "small", "16m") as mnt:
        out = mnt / "run"
        p = run_apac("run", cfg, "--transport", "inproc", "--duration", "8", "--out", out,
                     "--no-plots", "--no-progress")
        wait_for(lambda: (out / "telemetry.mcap").exists()
                 and (out / "telemetry.mcap").stat().st_size > 100_000, 40, "telemetry")
        fill_tmpfs(mnt)
        _, stderr = _finish(p, 100)
        assert p.returncode == 1, stderr
        assert "Traceback" not in stderr
        assert "outcome: aborted" in stderr and "the disk filled during the run" in stderr
        assert str(out / "telemetry.mcap") in stderr
        m = _metrics(out)
        assert m["outcome"] == "aborted"


BAD_URDF = [
    ('<mass value="0.5"/>', '<mass value="0.0"/>',
     "mass = 0 with a non-zero inertia: a massless link has none"),
    ('<mass value="0.5"/>', '<mass value="-2"/>', "mass = -2: must be in [0, 100000] kg"),
    ('<mass value="0.5"/>', '<mass value="nan"/>', "mass value = 'nan': must be 1 finite"),
    ('ixx="', 'ixx="-1', "must be positive definite"),
    ('lower="-6.3"', 'lower="9"', "must be finite with lower < upper"),
]


@pytest.mark.timeout(60)
@pytest.mark.parametrize("old,new,message", BAD_URDF)
def test_a_bad_urdf_is_one_line_exit_2(run_apac, tmp_path, old, new, message):
    cfg = config_variant(tmp_path, "two_link.toml")
    urdf = tmp_path / "two_link.urdf"
    text = urdf.read_text()
    assert old in text, old
    urdf.write_text(text.replace(old, new, 1))
    p = run_apac.run(apac_cmd("run", cfg, "--transport", "inproc", "--out", tmp_path / "o"),
                       timeout=50)
    assert p.returncode == 2
    assert p.stderr.count("\n") == 1 and message in p.stderr, p.stderr
    assert "robot.urdf" in p.stderr


@pytest.mark.timeout(60)
def test_a_continuous_joint_is_accepted(run_apac, tmp_path):
    cfg = config_variant(tmp_path, "two_link.toml", [("duration_s = 4.0", "duration_s = 0.2")])
    urdf = tmp_path / "two_link.urdf"
    text = urdf.read_text()
    urdf.write_text(text.replace('<joint name="joint2" type="revolute">',
                                 '<joint name="joint2" type="continuous">'))
    p = run_apac.run(apac_cmd("run", cfg, "--transport", "inproc", "--out", tmp_path / "o",
                                "--no-plots"), timeout=50)
    assert p.returncode == 0, p.stderr
    m = _metrics(tmp_path / "o")
    assert m["outcome"] == "ok" and max(m["rms_error_deg"]) < 0.05
