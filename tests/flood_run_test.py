"""A flood of raw TCP connections to the plant's Zenoh port, without credentials, during a
real-time run, from the moment the plant listens (before its agents connect) to the end: the
run ends as a clean run does (``ok``, no watchdog latched). The plant's listener bounds what
unauthenticated links hold (``bus.zenoh.session.listener_limits``: a 2 s handshake, bounded
sessions and messages) and an agent keeps trying to connect for 60 s (``connect/timeout_ms``
of its client config, ``write_direct_configs``; a client used to try once, and an agent that
met a full accept queue exited: ``aborted``). The flood is bounded for a loaded 2-core
machine: 600 connections, half of them writing 64 bytes of junk every 20 ms, for 12 s (a
heavier flood, 4 KiB every 2 ms, takes the flooder a whole core: on 2 loaded cores the run
then diverges from CPU starvation, which no listener setting can help)."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time

import pytest

from bus.zenoh.session import endpoint, free_tcp_port

from .conftest import ROOT, config_variant, wait_for

CONNECTIONS = 600
DURATION_S = 4.0
FLOOD_S = 12.0


def _listening(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def _run(run_apac, tmp_path, name: str, flood: bool) -> tuple[dict, dict | None]:
    cfg = config_variant(tmp_path, "two_link_1khz.toml", append="""
[acceptance]
max_error_deg = 90.0
""")
    port = free_tcp_port()
    out = tmp_path / name
    p = run_apac("run", cfg, "--clock", "realtime", "--duration", str(DURATION_S),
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
def test_a_raw_tcp_flood_does_not_stall_the_plant_in_real_time(run_apac, tmp_path):
    clean, _ = _run(run_apac, tmp_path, "clean", flood=False)
    assert clean["outcome"] == "ok", clean["_stderr"]
    t0 = time.monotonic()
    flooded, counts = _run(run_apac, tmp_path, "flooded", flood=True)
    assert counts is not None and counts["opened"] >= CONNECTIONS, counts
    print(f"flood: {counts} in {time.monotonic() - t0:.1f} s; clean: {clean['outcome']}, "
          f"max error {clean['max_error_deg']}; flooded: {flooded['outcome']}, max error "
          f"{flooded['max_error_deg']}, faults {flooded.get('faults')}")
    assert flooded["outcome"] == "ok", (flooded.get("outcome_reason"), flooded["_stderr"])
    assert flooded["_exit"] == 0
    assert not flooded.get("faults"), flooded.get("faults")
