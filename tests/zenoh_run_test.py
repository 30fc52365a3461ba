"""Distributed runs over Zenoh: real processes, real sessions on loopback, no mocks."""

from __future__ import annotations

import json
import re
import time

import pytest

from apac.config import load_config
from apac.runtime.inproc import run_inproc
from apac.telemetry import read_mcap_cycles

from .conftest import (
    CONFIGS,
    LOCKSTEP_DURATION,
    alive,
    config_variant,
    realtime_100hz_config,
    zenoh_lockstep_args,
)

DURATION = LOCKSTEP_DURATION


def inproc_reference(config, drive=None):
    cfg = load_config(config, drive_kind=drive, duration_s=float(DURATION))
    return run_inproc(cfg, "apac", None, progress=False, warn=lambda line: None)


def run_ok(run_apac, *args, out, timeout=120):
    p = run_apac("run", *args, "--out", out, "--no-plots", out_dir=out)
    stdout, stderr = p.communicate(timeout=timeout)
    assert p.returncode == 0, stderr
    pids = json.loads((out / "processes.json").read_text())
    assert not any(alive(pid) for pid in pids.values())
    return json.loads((out / "metrics.json").read_text())


@pytest.mark.timeout(180)
@pytest.mark.parametrize("drive", ["torque", "current", "voltage"])
def test_lockstep_zenoh_equals_inproc_to_the_bit(shared_run, drive):
    # the torque run is also tests/auth_run_test.py's authenticated run: one run for both
    run = shared_run(*zenoh_lockstep_args(drive))
    assert run.returncode == 0, run.stderr
    assert run.children_left == []
    out, m = run.out, run.metrics
    ref = inproc_reference(CONFIGS / "two_link.toml", drive)
    assert m["modes"] == [drive, drive] and m["transport"] == "zenoh"
    assert m["completed"] and m["cycles"] == 1000
    assert m["rms_error_rad"] == ref.metrics["rms_error_rad"]
    assert m["max_error_rad"] == ref.metrics["max_error_rad"]
    assert m["dropped_messages"] == 0
    assert m["cycle_latency_us"]["samples"] == 1000 and m["cycle_latency_us"]["p50"] > 0
    assert m["plant_step_us"]["samples"] == 999  # the steps between the cycles
    assert m["cpu_dma_latency_us"] is None  # no wake-up bound requested
    ph = m["phases_s"]  # where the user's wait went: the loop is the plant's wall_s
    assert set(ph) == {"startup", "loop", "finish", "total"}
    assert ph["startup"] > 0 and ph["finish"] > 0 and ph["loop"] >= m["wall_s"]
    assert ph["total"] == pytest.approx(ph["startup"] + ph["loop"] + ph["finish"])
    cycles = read_mcap_cycles(out / "telemetry.mcap")
    assert len(cycles) == 1000
    for c in (0, 1, 500, 999):
        assert cycles[c]["q"] == ref.recorder.q[c].tolist()
        assert cycles[c]["command"] == ref.recorder.command[c].tolist()


@pytest.mark.timeout(180)
def test_mixed_drives_torque_and_voltage(run_apac, tmp_path):
    cfg = config_variant(tmp_path, "two_link.toml", append='\n[joints.joint2.drive]\n'
                         'kind = "voltage"\n')
    out = tmp_path / "z"
    m = run_ok(run_apac, cfg, "--transport", "zenoh", "--duration", DURATION, out=out)
    assert m["modes"] == ["torque", "voltage"]
    assert m["command_unit"] == ["N m", "V"]
    ref = inproc_reference(cfg)
    assert m["rms_error_rad"] == ref.metrics["rms_error_rad"]


@pytest.mark.timeout(120)
def test_explicit_mode_the_drive_cannot_serve_is_refused_before_the_run(run_apac, tmp_path):
    out = tmp_path / "z"
    p = run_apac("run", CONFIGS / "two_link.toml", "--transport", "zenoh", "--drive", "voltage",
                 "--mode", "current", "--out", out, out_dir=out)
    _, stderr = p.communicate(timeout=100)
    assert p.returncode == 2
    # refused by the supervisor, from the drives' capabilities, before any process starts
    assert re.fullmatch(r"apac: error: joint joint[12]: current mode refused: its voltage drive "
                        r"serves only voltage\n", stderr), stderr
    assert not (out / "processes.json").exists()  # no child was started
    assert not (out / "metrics.json").exists()


@pytest.mark.timeout(60)
def test_start_barrier_names_the_missing_agents(run_apac, tmp_path):
    from bus.zenoh.session import endpoint, free_tcp_port

    cfg = config_variant(tmp_path, "two_link.toml", append="\n[transport]\nstart_timeout_s = 1.5\n")
    p = run_apac("plant", cfg, "--listen", endpoint(free_tcp_port()), "--out", tmp_path / "p")
    _, stderr = p.communicate(timeout=50)
    assert p.returncode == 1
    assert "start barrier: no ready message from agent(s) joint1, joint2 within 1.5 s" in stderr


@pytest.mark.timeout(60)
def test_agent_k_never_receives_joint_j_data():
    """Real Zenoh sessions: the plant publishes both joints' states; each agent port (its own
    session) receives only its own joint's."""
    from bus.zenoh.ports import ZenohAgentPort, ZenohPlantPort
    from bus.zenoh.session import endpoint, free_tcp_port
    from contract.messages import DriveCapabilities, StateMsg

    ep = endpoint(free_tcp_port())
    caps = [DriveCapabilities(joint=j, kind="torque", has_current_servo=True,
                              torque_constant_known=True, torque_constant=1.0,
                              command_unit="N m", max_command=10.0, watchdog_s=0.05,
                              current_bandwidth_hz=2000.0)
            for j in ("joint1", "joint2")]
    plant = ZenohPlantPort("two_link", ["joint1", "joint2"], caps, listen=[ep])
    agents = [ZenohAgentPort("two_link", j, connect=[ep]) for j in ("joint1", "joint2")]
    try:
        for a in agents:
            assert a.query_capabilities(10.0).joint == a.joint
        assert agents[0].subscribed_keys == ["apac/two_link/joint1/state", "apac/two_link/control"]
        time.sleep(0.3)
        for c in range(50):
            for k in (0, 1):
                plant.publish_state(k, StateMsg(c, 0.0, float(k + 1), 0.0, 0.0, 0))
        got = {0: [], 1: []}
        for k, a in enumerate(agents):
            while (ev := a.recv(1.0)) is not None:
                got[k].append(StateMsg.decode(ev[1]).q)
        assert got[0] == [1.0] * 50  # joint1's agent: joint1's states only, all of them
        assert got[1] == [2.0] * 50
    finally:
        for a in agents:
            a.close()
        plant.close()


@pytest.mark.timeout(240)
@pytest.mark.parametrize("config,drive", [("biped6.toml", "torque"), ("biped6.toml", "voltage"),
                                          ("biped6_tuned.toml", "voltage")])
def test_biped_seven_processes_equal_inproc(run_apac, tmp_path, config, drive):
    out = tmp_path / "z"
    m = run_ok(run_apac, CONFIGS / config, "--transport", "zenoh", "--drive", drive,
               "--duration", "0.1", out=out, timeout=200)
    pids = json.loads((out / "processes.json").read_text())
    assert len(pids) == 7  # the plant and six joint agents
    cfg = load_config(CONFIGS / config, drive_kind=drive, duration_s=0.1)
    ref = run_inproc(cfg, "apac", None, progress=False, warn=lambda line: None)
    assert m["modes"] == [drive] * 6
    assert m["rms_error_rad"] == ref.metrics["rms_error_rad"]
    assert m["max_error_rad"] == ref.metrics["max_error_rad"]
    cycles = read_mcap_cycles(out / "telemetry.mcap")
    assert [c["q"] for c in cycles[-3:]] == ref.recorder.q[-3:].tolist()


@pytest.mark.timeout(120)
@pytest.mark.realtime
def test_realtime_clock_over_zenoh(run_apac, tmp_path):
    """Wall-clock pacing over Zenoh: the 1 kHz config slowed to 100 Hz (robust to a loaded
    2-core machine). The cycles are paced, every one is accounted for (on time, held, or in
    a pause of the plant), and each state tells its agent which command was in force."""
    cfg = realtime_100hz_config(tmp_path)
    out = tmp_path / "r"
    t0 = time.monotonic()
    m = run_ok(run_apac, cfg, "--clock", "realtime", "--controller", "pd", "--duration", "1",
               out=out)
    assert time.monotonic() - t0 > 1.0  # paced by the wall clock
    assert m["clock"] == "realtime" and m["completed"] and m["cycles"] == 100
    assert m["cycle_latency_us"]["samples"] == 100
    for key in ("deadline_misses", "late_commands", "overruns", "paused_cycles",
                "worst_pause_s"):
        assert key in m, key
    # at 10 ms a period a miss is a machine stall: 0 on a quiet host, measured 14 / 100 in the
    # suite at load 15 and 12 / 100 under two busy loops on 2 cores: at most 40 (it still
    # fails a run that misses most of its deadlines); every miss is accounted for
    print(f"realtime over zenoh: {m['deadline_misses']} deadline misses / {m['cycles']}")
    assert m["deadline_misses"] <= 40
    assert m["dropped_by_reason"].get("missing", 0) >= m["deadline_misses"]
