"""A flood of raw TCP connections to the plant's Zenoh port, without credentials, during a
lockstep run (``two_link_1khz`` slowed to 100 Hz, ``tests/conftest.py``), from the moment the
plant listens (before its agents connect) to the end. The plant's listener bounds what
unauthenticated links hold (``bus.zenoh.session.listener_limits``: a 2 s handshake, at most 10
links in it, bounded sessions and messages) and an agent keeps trying to connect for 60 s
(``connect/timeout_ms`` of its client config), so the agents get through and the flooded run
is the clean one to the last bit.

The flooder (``tests/flood.py``) models a remote attacker: 600 connections held, half of them
writing 64 bytes of junk every 20 ms, each one the plant closes opened again at once, until the
run has ended (12 s at most), the flooder at ``SCHED_IDLE`` so that its own CPU, which would be
a remote machine's, does not count against this host's (the receiving half of the network
stack and the plant's accepts still do).

The clock is lockstep, not real time: what the flood could break is the bus (the agents'
links, their sessions, the plant's), and lockstep shows that exactly (every command of every
cycle applied, the same bits as in process). In real time the same run also depends on the
host keeping up at 100 Hz: under two busy loops on 2 cores a flooded real-time run ended with
both drives latched at the same cycle (a stall of the whole machine) in about 1 run of 3, with
this code and before it, which says nothing of the listener (``docs/zenoh-security.md`` has
the real-time figures)."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time

import pytest

from bus.zenoh.session import endpoint, free_tcp_port

from .conftest import ROOT, inproc_metrics, realtime_100hz_config, wait_for

CONNECTIONS = 600
RATE = 0  # new connections a second after the first CONNECTIONS (0: as fast as closed)
DURATION_S = 40.0  # lockstep: 4000 cycles, a few seconds of wall time under the flood
FLOOD_S = 12.0
# the loose 100 Hz PD gains reach about 59 deg clean against the reference (deterministic);
# the bound leaves room for a few held commands, not for a latched drive (watchdog: 5 cycles)
MAX_ERROR_DEG = 75.0


def _listening(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def _flooded_run(run_apac, tmp_path) -> tuple[dict, dict | None]:
    (tmp_path / "flooded-config").mkdir()
    cfg = realtime_100hz_config(tmp_path / "flooded-config", max_error_deg=MAX_ERROR_DEG)
    port = free_tcp_port()
    out = tmp_path / "flooded"
    p = run_apac("run", cfg, "--clock", "lockstep", "--controller", "pd", "--duration",
                 str(DURATION_S),
                 "--listen", endpoint(port), "--out", out, "--no-plots", "--no-progress",
                 out_dir=out)
    wait_for(lambda: _listening(port), 60, "the plant to listen")
    flooder = subprocess.Popen(
        [sys.executable, "-m", "tests.flood", str(port), str(CONNECTIONS), str(FLOOD_S),
         "--period", "0.02", "--bytes", "64", "--rate", str(RATE), "--idle"],
        cwd=ROOT, stdout=subprocess.PIPE, text=True)
    try:
        _, err = p.communicate(timeout=150)
        # the run is over: the flood too (SIGTERM: it prints its counts); FLOOD_S is only
        # its limit
        flooder.terminate()
        out_text = flooder.communicate(timeout=30)[0]
        counts = json.loads(out_text) if out_text.strip() else None
    finally:
        if flooder.poll() is None:
            flooder.kill()
            flooder.wait()
    m = json.loads((out / "metrics.json").read_text())
    m["_exit"], m["_stderr"] = p.returncode, err[-2000:]
    return m, counts


@pytest.mark.system
@pytest.mark.timeout(400)
def test_a_raw_tcp_flood_leaves_the_run_as_the_clean_one(run_apac, tmp_path):
    """The agents connect while the flood runs (the listener's queue is shared with it),
    every cycle runs, and the flooded lockstep run equals the clean one to the last bit: no
    drive latched, every command applied."""
    # the clean run: the same config, in this process (lockstep over Zenoh equals it to the bit)
    (tmp_path / "clean-config").mkdir()
    clean = inproc_metrics(realtime_100hz_config(tmp_path / "clean-config",
                                                 max_error_deg=MAX_ERROR_DEG), "pd",
                           duration_s=DURATION_S)
    assert clean["outcome"] == "ok", clean["reasons"]
    t0 = time.monotonic()
    flooded, counts = _flooded_run(run_apac, tmp_path)
    assert counts is not None and counts["opened"] >= CONNECTIONS, counts
    print(f"flood: {counts} in {time.monotonic() - t0:.1f} s; clean: {clean['outcome']}, "
          f"max error {clean['max_error_deg']}; flooded: "
          f"{flooded['outcome']}, max error {flooded['max_error_deg']}, "
          f"{flooded['deadline_misses']} misses, {len(flooded.get('faults') or [])} latches")
    assert "cannot open the bus" not in flooded["_stderr"], flooded["_stderr"]
    assert flooded["cycles"] == clean["cycles"], flooded["_stderr"]
    assert not flooded.get("faults"), flooded["faults"]
    assert flooded["outcome"] == "ok" and flooded["_exit"] == 0, flooded["_stderr"]
    for k in ("rms_error_deg", "max_error_deg", "max_abs_command"):
        assert flooded[k] == clean[k], k  # to the last bit
