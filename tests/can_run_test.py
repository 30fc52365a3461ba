"""Distributed runs over CAN frames: ``apac run --transport can`` with real processes on the
``zenoh_can`` bus (loopback, multicast scouting off), python-can's ``can.logger`` attached.

Tolerance: the frames carry float32 (q, q', i, commands), so a CAN run equals the in-process
run only within float32 quantisation; the rms and max errors must be within
``RMS_TOLERANCE`` (1 %) of ``apac.runtime.inproc.run_inproc``'s. Measured (relative deviation,
0.25 s here and 4 s by command, see the report): about 1e-6 and below.

Every process has a deadline and is killed by its PID at the end (``tests/conftest.py``).
"""

from __future__ import annotations

import json
import os
import select
import signal
import struct
import sys
import time
from collections import Counter

import can
import pytest

from apac.config import load_config
from apac.runtime.inproc import run_inproc
from apac.telemetry import read_mcap_cycles
from bus.can.apac import codec as cc
from bus.can.interfaces.zenoh_can import ENV_ENDPOINT
from bus.zenoh.session import endpoint, free_tcp_port

from .conftest import (
    CONFIGS,
    alive,
    config_variant,
    realtime_100hz_config,
    wait_for,
)

DURATION = "0.25"
CYCLES = 1000
RMS_TOLERANCE = 0.01
F32 = struct.Struct("<f")


def f32(x: float) -> float:
    return F32.unpack(F32.pack(x))[0]


def inproc_reference(config, drive=None, duration=DURATION, controller="apac"):
    cfg = load_config(config, drive_kind=drive, duration_s=float(duration))
    return run_inproc(cfg, controller, None, progress=False, warn=lambda line: None)


def run_ok(run_apac, *args, out, timeout=120, env=None):
    p = run_apac("run", *args, "--out", out, "--no-plots", out_dir=out, env=env)
    _, stderr = p.communicate(timeout=timeout)
    assert p.returncode == 0, stderr
    pids = json.loads((out / "processes.json").read_text())
    assert not any(alive(pid) for pid in pids.values())
    return json.loads((out / "metrics.json").read_text())


def assert_within_float32_quantisation(m, ref):
    for key in ("rms_error_rad", "max_error_rad"):
        for got, want in zip(m[key], ref.metrics[key]):
            assert abs(got - want) <= RMS_TOLERANCE * want, (key, got, want)


def start_logger(run_apac, log, ep, fd=False):
    """``python -m can.logger -i zenoh_can`` on ``ep`` (it listens: started before the run)."""
    env = dict(os.environ, **{ENV_ENDPOINT: ep}, PYTHONUNBUFFERED="1")
    cmd = [sys.executable, "-m", "can.logger", "-i", "zenoh_can", "-c", "apac", "-f", str(log)]
    proc = run_apac.start(cmd + (["--fd"] if fd else []), env=env, text=False)
    buf = b""
    deadline = time.monotonic() + 20
    while b"\n" not in buf and time.monotonic() < deadline and proc.poll() is None:
        if select.select([proc.stdout], [], [], 0.2)[0]:
            buf += os.read(proc.stdout.fileno(), 4096)
    if b"zenoh_can channel apac (listening" not in buf:  # "Connected to ZenohCanBus: ..."
        stop_logger(proc)
        raise AssertionError(f"can.logger did not come up: {buf!r}")
    return proc


def stop_logger(proc):
    """Ctrl-C (python-can's logger closes its file on it); its exit code, within 15 s (else
    the harness kills it)."""
    if proc.poll() is None:
        os.kill(proc.pid, signal.SIGINT)
    return proc.wait(timeout=15)


def check_capture(log, m, telemetry):
    """Every frame of the run's capture decodes with the shipped DBC; counts and values."""
    if "zenoh_can" not in can.interfaces.BACKENDS:  # pragma: no cover - package installed
        pytest.skip("the zenoh_can entry point is not installed (pip install -e .)")
    frames = list(can.LogReader(str(log)))
    db = cc.database()
    names = Counter()
    commands = {}
    for f in frames:
        msg = db.get_message_by_frame_id(f.arbitration_id)  # KeyError: not in the DBC
        values = db.decode_message(f.arbitration_id, f.data)
        names[msg.name] += 1
        if msg.name.endswith("Set_Input_Torque"):
            commands[(msg.name, values["Cycle"])] = values["Input_Torque"]
    assert names["SYNC"] == CYCLES
    for n in (1, 2):
        for base in ("Get_Encoder_Estimates", "Get_Iq", "Set_Input_Torque"):
            assert names[f"Node{n}_{base}"] == CYCLES, (base, n)
        assert names[f"Node{n}_Run_Control"] == 2  # start, stop
        assert names[f"Node{n}_Agent_Ready"] >= 1 and names[f"Node{n}_Get_Capabilities"] >= 1
        assert names[f"Node{n}_Capabilities_A"] >= 1 and names[f"Node{n}_Heartbeat"] >= 1
    for c in (0, 1, 500, CYCLES - 1):  # the applied command is the frame's float32, exactly
        assert telemetry[c]["command"][0] == commands[("Node1_Set_Input_Torque", c)]
        assert telemetry[c]["command"][1] == commands[("Node2_Set_Input_Torque", c)]
    assert len(frames) >= m["can"]["sent"] + m["can"]["received"]  # all of the plant's traffic


@pytest.mark.timeout(120)
@pytest.mark.parametrize("drive", ["torque", "current", "voltage"])
def test_lockstep_can_matches_inproc_within_float32(run_apac, tmp_path, drive):
    out = tmp_path / "c"
    ep = endpoint(free_tcp_port())
    capture = drive == "torque"  # a capture of one real run (the others need the time)
    log = tmp_path / "capture.log"
    logger = start_logger(run_apac, log, ep) if capture else None
    try:
        m = run_ok(run_apac, CONFIGS / "two_link.toml", "--transport", "can", "--drive", drive,
                   "--duration", DURATION, "--can-allow-overload", out=out,
                   env=dict(os.environ, **{ENV_ENDPOINT: ep}))
    finally:
        if logger is not None:
            assert stop_logger(logger) == 0, logger.stderr.read()[-2000:]
    ref = inproc_reference(CONFIGS / "two_link.toml", drive)
    assert m["modes"] == [drive, drive] and m["transport"] == "can"
    assert m["completed"] and m["cycles"] == CYCLES
    assert_within_float32_quantisation(m, ref)
    assert m["dropped_messages"] == 0 and m["can"]["dropped"] == {}
    assert m["cycle_latency_us"]["samples"] == CYCLES and m["cycle_latency_us"]["p50"] > 0
    assert m["can"]["endpoint"] == ep and m["can"]["frames_per_cycle_measured"] == 7.0
    load = m["bus_load"]
    assert load["bus"] == "classical CAN" and load["overload_allowed"]
    assert load["configured"]["utilisation"] == pytest.approx(3.62)
    assert load["configured"]["frames_per_s"] == 28_000 and not load["configured"]["fits"]
    assert load["fd"]["utilisation"] == pytest.approx(1.315, abs=1e-3)
    telemetry = read_mcap_cycles(out / "telemetry.mcap")
    assert len(telemetry) == CYCLES
    # float32 frames: the plant's q is close to, not equal to, the in-process q
    assert max(abs(a - b) for a, b in zip(telemetry[-1]["q"], ref.recorder.q[-1])) < 1e-4
    if capture:
        check_capture(log, m, telemetry)


@pytest.mark.timeout(60)
def test_overloaded_bus_is_refused_before_anything_starts(run_apac, tmp_path):
    out = tmp_path / "c"
    p = run_apac("run", CONFIGS / "two_link.toml", "--transport", "can", "--out", out,
                 out_dir=out)
    _, stderr = p.communicate(timeout=50)
    assert p.returncode == 2
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    for words in ("apac: error: transport.can: classical CAN 1 Mbit/s at 4000 Hz",
                  "28,000 frames/s", "3,620,000 bit/s", "utilisation 362.0% (limit 80%)",
                  "does not fit", "transport.can.allow_overload = true", "--can-allow-overload"):
        assert words in lines[0]
    assert not (out / "processes.json").exists()
    p = run_apac("plant", CONFIGS / "two_link.toml", "--transport", "can", "--out", out)
    _, stderr = p.communicate(timeout=50)  # by hand: the plant's port refuses it the same way
    assert p.returncode == 2 and stderr.count("\n") == 1 and "utilisation 362.0%" in stderr


@pytest.mark.timeout(120)
def test_can_fd_two_link_at_1khz_fits_and_matches_inproc(run_apac, tmp_path):
    cfg = config_variant(tmp_path, "two_link_1khz.toml",
                         append="\n[transport.can]\nfd = true\ndata_bitrate = 5_000_000\n")
    out = tmp_path / "c"
    ep = endpoint(free_tcp_port())
    log = tmp_path / "capture_fd.log"
    logger = start_logger(run_apac, log, ep, fd=True)
    try:
        m = run_ok(run_apac, cfg, "--transport", "can", "--duration", DURATION, out=out,
                   env=dict(os.environ, **{ENV_ENDPOINT: ep}))
    finally:
        assert stop_logger(logger) == 0, logger.stderr.read()[-2000:]
    db = cc.database()
    names = Counter(db.get_message_by_frame_id(f.arbitration_id).name
                    for f in can.LogReader(str(log)) if db.decode_message(f.arbitration_id, f.data))
    assert names["SYNC"] == names["Node1_State_FD"] == names["Node2_Command_FD"] == 250
    ref = inproc_reference(cfg)
    assert m["completed"] and m["cycles"] == 250
    assert_within_float32_quantisation(m, ref)
    assert m["dropped_messages"] == 0
    load = m["bus_load"]
    assert load["bus"] == "CAN-FD" and load["configured"]["fits"]
    assert load["configured"]["utilisation"] == pytest.approx(0.3874)
    assert m["can"]["fd"] and m["can"]["frames_per_cycle_measured"] == 5.0


@pytest.mark.timeout(120)
@pytest.mark.skipif(not (CONFIGS / "biped6.toml").exists(), reason="configs/biped6.toml absent")
def test_biped_six_joints_at_1khz_over_can_fd_1_and_8_mbit(run_apac, tmp_path):
    """The chosen CAN-FD bus (1 Mbit/s nominal, 8 Mbit/s data): 79.6 %, fits 0.8; 7 processes."""
    cfg = config_variant(tmp_path, "biped6.toml", append="\n[transport.can]\nfd = true\n"
                         "bitrate = 1_000_000\ndata_bitrate = 8_000_000\n")
    out = tmp_path / "c"
    m = run_ok(run_apac, cfg, "--transport", "can", "--control-period", "0.001", "--drive",
               "torque", "--duration", "0.05", out=out)
    c = load_config(cfg, drive_kind="torque", duration_s=0.05, control_period_s=0.001)
    ref = run_inproc(c, "apac", None, progress=False, warn=lambda line: None)
    assert m["completed"] and m["cycles"] == 50 and len(m["joints"]) == 6
    assert_within_float32_quantisation(m, ref)
    conf = m["bus_load"]["configured"]
    assert conf["fits"] and conf["utilisation"] == pytest.approx(0.796, abs=1e-3)
    assert m["can"]["frames_per_cycle_measured"] == 13.0 and m["dropped_messages"] == 0


@pytest.mark.timeout(120)
@pytest.mark.realtime
def test_realtime_clock_over_can(run_apac, tmp_path):
    """Wall-clock pacing over the CAN frames (100 Hz PD: robust to a loaded 2-core machine;
    classical CAN at 100 Hz fits, 9 %)."""
    cfg = realtime_100hz_config(tmp_path)
    out = tmp_path / "c"
    t0 = time.monotonic()
    m = run_ok(run_apac, cfg, "--transport", "can", "--clock", "realtime", "--controller", "pd",
               "--duration", "1", out=out)
    assert time.monotonic() - t0 > 1.0  # paced by the wall clock
    assert m["clock"] == "realtime" and m["completed"] and m["cycles"] == 100
    assert m["cycle_latency_us"]["samples"] == 100 and "deadline_misses" in m
    assert m["bus_load"]["configured"]["fits"]
    assert m["bus_load"]["configured"]["utilisation"] == pytest.approx(0.0905)
    assert m["wall_s"] >= 0.98


@pytest.mark.timeout(60)
def test_socketcan_run_is_refused_here_with_the_reason(run_apac, tmp_path):
    if os.path.exists("/sys/class/net/vcan0"):
        pytest.skip("this host has vcan0: the socketcan path runs in bus/can/ports_test.py")
    out = tmp_path / "c"
    p = run_apac("run", CONFIGS / "two_link.toml", "--transport", "can", "--can-interface",
                 "socketcan", "--can-channel", "vcan0", "--can-allow-overload", "--out", out,
                 out_dir=out)
    _, stderr = p.communicate(timeout=50)
    assert p.returncode == 2
    assert "no network interface 'vcan0'" in stderr and "Traceback" not in stderr


@pytest.mark.timeout(60)
def test_a_dead_agent_ends_a_can_run_naming_it(run_apac, tmp_path):
    out = tmp_path / "c"
    p = run_apac("run", CONFIGS / "two_link.toml", "--transport", "can", "--duration", "60",
                 "--can-allow-overload", "--out", out, "--no-plots", out_dir=out)
    pids = wait_for(lambda: (out / "processes.json").exists() and json.loads(
        (out / "processes.json").read_text()), 40, "processes.json")
    wait_for(lambda: (out / "telemetry.mcap").exists(), 40, "the first cycle")  # after start
    time.sleep(0.5)
    victim = pids["agent joint1"]
    os.kill(victim, signal.SIGKILL)
    _, stderr = p.communicate(timeout=30)
    assert p.returncode == 1
    assert f"agent joint1 (pid {victim}) exited with code -9" in stderr
    wait_for(lambda: not any(alive(pid) for pid in pids.values()), 10, "children to exit")


@pytest.mark.timeout(150)
def test_forged_frames_on_the_bus_are_a_bus_conflict(run_apac, tmp_path):
    """A python-can bus of its own on the run's zenoh_can channel: for each SYNC it sees, it
    sends a second Set_Input_Torque for node 2 in that cycle and an impostor
    Get_Encoder_Estimates of node 2. CAN has no sender authentication: the plant cannot tell
    which command of the cycle was forged, but it sees two senders where there is one, flags
    a ``bus_conflict`` fault, counts and drops the frames, and the run is ``faulted``, exit 1
    (docs/DESIGN.md section 4: what CAN can and cannot protect)."""
    ep = endpoint(free_tcp_port())
    out = tmp_path / "c"
    rogue = can.Bus(interface="zenoh_can", channel="apac", endpoint=ep)
    try:
        # 0.5 s (2000 cycles), not DURATION: under two busy loops the rogue, reading every
        # frame of the bus, fell behind and the run ended after 17 of its 20 forged cycles
        p = run_apac("run", CONFIGS / "two_link.toml", "--transport", "can", "--duration",
                     "0.5", "--can-allow-overload", "--out", out, "--no-plots",
                     "--no-progress", out_dir=out, env=dict(os.environ, **{ENV_ENDPOINT: ep}))
        sent = 0
        deadline = time.monotonic() + 100
        while p.poll() is None and time.monotonic() < deadline and sent < 20:
            msg = rogue.recv(0.5)
            if msg is None:
                continue
            try:
                frame = cc.decode_frame(msg.arbitration_id, msg.data)
            except cc.CanFrameError:
                continue
            if isinstance(frame, cc.SyncFrame) and frame.cycle >= 200:
                for arb, data in (cc.encode_command(2, "torque", 0.0, frame.cycle),
                                  cc.encode_encoder_estimates(2, 0.0, 0.0)):
                    rogue.send(can.Message(arbitration_id=arb, data=data, is_extended_id=False))
                sent += 1
        _, stderr = p.communicate(timeout=100)
    finally:
        rogue.shutdown()
    assert sent == 20
    assert p.returncode == 1, stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["outcome"] == "faulted"
    conflicts = [f for f in m["faults"] if f["kind"] == "bus_conflict"]
    assert conflicts and {f["joint"] for f in conflicts} == {"joint2"}
    assert len(conflicts) >= 20  # the impostor state frames at least, each counted
    assert m["can"]["dropped"]["wrong_kind"] >= 20
    assert any(r.startswith("joint2: bus_conflict at cycle") for r in m["reasons"])
