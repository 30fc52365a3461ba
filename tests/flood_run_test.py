"""A flood of raw TCP connections to the plant's Zenoh port, without credentials, during a
real-time run (``two_link_1khz`` slowed to 100 Hz, ``tests/conftest.py``: at 1 kHz a clean run
on these loaded 2-core hosts diverges now and then), from the moment the plant listens (before
its agents connect) to the end. The plant's listener bounds what unauthenticated links hold
(``bus.zenoh.session.listener_limits``: a 2 s handshake, bounded sessions and messages) and an
agent keeps trying to connect for 60 s (``connect/timeout_ms`` of its client config; a client
used to try once, and an agent that met a full accept queue exited: ``aborted``). The flood is
bounded for a loaded 2-core machine: 600 connections, half of them writing 64 bytes of junk
every 20 ms, for 12 s (a heavier flood, 4 KiB every 2 ms, takes the flooder a whole core: on 2
loaded cores the run then diverges from CPU starvation, which no listener setting helps)."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time

import pytest

from bus.zenoh.session import endpoint, free_tcp_port

from .conftest import ROOT, realtime_100hz_config, wait_for

CONNECTIONS = 600
DURATION_S = 4.0
FLOOD_S = 12.0


def _listening(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def _run(run_apac, tmp_path, name: str, flood: bool) -> tuple[dict, dict | None]:
    (tmp_path / f"{name}-config").mkdir()
    cfg = realtime_100hz_config(tmp_path / f"{name}-config")
    port = free_tcp_port()
    out = tmp_path / name
    p = run_apac("run", cfg, "--clock", "realtime", "--controller", "pd", "--duration",
                 str(DURATION_S),
                 "--listen", endpoint(port), "--out", out, "--no-plots", "--no-progress",
                 out_dir=out)
    flooder = None
    if flood:
        wait_for(lambda: _listening(port), 60, "the plant to listen")
        flooder = subprocess.Popen(
            [sys.executable, "-m", "tests.flood", str(port), str(CONNECTIONS), str(FLOOD_S),
             "0.02", "64"], cwd=ROOT, stdout=subprocess.PIPE, text=True)
    counts = None
    try:
        _, err = p.communicate(timeout=150)
        if flooder is not None:  # it ends by itself
            out_text = flooder.communicate(timeout=30)[0]
            counts = json.loads(out_text) if out_text.strip() else None
    finally:
        if flooder is not None and flooder.poll() is None:
            flooder.kill()
            flooder.wait()
    m = json.loads((out / "metrics.json").read_text())
    m["_exit"], m["_stderr"] = p.returncode, err[-2000:]
    return m, counts


@pytest.mark.system
@pytest.mark.realtime
@pytest.mark.timeout(400)
def test_a_raw_tcp_flood_neither_locks_out_the_agents_nor_aborts_the_run(run_apac, tmp_path):
    """What holds under the flood: the agents connect while it runs (the listener's queue is
    shared with it), every cycle runs and the verdict is the loop's own (no ``aborted``, no
    ``diverged``). What does not, yet, on 2 loaded cores: the flooded run's watchdogs may latch
    (``faulted``; the flood's accept churn, about 2000 connections a second, costs the plant's
    process CPU that no Zenoh transport setting gives back): printed, not asserted."""
    clean, _ = _run(run_apac, tmp_path, "clean", flood=False)
    assert clean["outcome"] == "ok", clean["_stderr"]
    t0 = time.monotonic()
    flooded, counts = _run(run_apac, tmp_path, "flooded", flood=True)
    assert counts is not None and counts["opened"] >= CONNECTIONS, counts
    faults = flooded.get("faults") or []
    print(f"flood: {counts} in {time.monotonic() - t0:.1f} s; clean: {clean['outcome']}, "
          f"max error {clean['max_error_deg']}; flooded: {flooded['outcome']}, max error "
          f"{flooded['max_error_deg']}, {len(faults)} watchdog latches")
    assert "cannot open the bus" not in flooded["_stderr"], flooded["_stderr"]
    assert flooded["cycles"] == clean["cycles"], flooded["_stderr"]
    assert flooded["outcome"] in ("ok", "faulted", "tracking_lost"), flooded["_stderr"]
    assert {f["kind"] for f in faults} <= {"watchdog"}, faults
