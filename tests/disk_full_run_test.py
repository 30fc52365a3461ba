"""A disk that fills during the run (a small tmpfs, cut to what it holds once the
telemetry has started): the run ends ``aborted`` with one line naming the fill, exit 1,
``metrics.json`` written (in the folder's reserve), no traceback, and a finished
``telemetry.mcap`` holding every cycle the line names. In process and over Zenoh (the plant's
file, the supervisor's plots of it). Needs root (``mount -t tmpfs``); skipped otherwise."""

from __future__ import annotations

import json
import time

import pytest

from apac.telemetry.reader import read_mcap_cycles

from .conftest import CONFIGS, fill_tmpfs, tmpfs, wait_for


@pytest.fixture
def small_disk(run_apac, tmp_path):
    with tmpfs(run_apac, tmp_path / "disk", "8m") as disk:
        yield disk


@pytest.mark.system
@pytest.mark.timeout(240)
@pytest.mark.parametrize("transport,after_s", [("inproc", 0.2), ("zenoh", 1.5)])
def test_a_disk_that_fills_mid_run_ends_truthfully(run_apac, small_disk, transport, after_s):
    out = small_disk / "run"
    p = run_apac("run", CONFIGS / "two_link.toml", "--transport", transport, "--duration", "4",
                 "--out", out, "--no-progress", out_dir=out)
    wait_for(lambda: (out / "telemetry.mcap").exists(), 60, "the telemetry to start")
    time.sleep(after_s)
    fill_tmpfs(small_disk)
    stdout, stderr = p.communicate(timeout=200)
    assert p.returncode == 1, stderr
    assert "Traceback" not in stderr + stdout, stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["outcome"] == "aborted"
    line = next(r for r in m["reasons"] if "the disk filled during the run" in r)
    last = int(line.split("holds cycles 0 to ")[1].split(",")[0])
    cycles = [x["cycle"] for x in read_mcap_cycles(out / "telemetry.mcap")]
    assert last > 0 and cycles == list(range(last + 1))  # every cycle it names
    print(f"{transport}: {line}; {len(cycles)} cycles in the MCAP")
