"""A run's folder keeps no lock file (``.apac.lock``) and no reserve (``.apac-reserve``) once
the run is over, however it ended: ok, failed (the plant diverged), interrupted (SIGINT); and
the summary line names only what was written (``--no-plots``: no plots)."""

from __future__ import annotations

import signal
import time

import pytest

from apac.metrics import RESERVE_NAME
from apac.runtime.output import LOCK_NAME

from .conftest import CONFIGS, ROOT, config_variant, wait_for


def _left(out):
    return sorted(n for n in (LOCK_NAME, RESERVE_NAME) if (out / n).exists())


@pytest.mark.timeout(120)
def test_an_ok_run_leaves_no_lock_and_says_no_plots(run_apac, tmp_path):
    out = tmp_path / "ok"
    p = run_apac("run", CONFIGS / "two_link.toml", "--transport", "inproc", "--duration", 0.05,
                 "--out", out, "--no-plots", "--no-progress", cwd=ROOT)
    stdout, err = p.communicate(timeout=90)
    assert p.returncode == 0, err
    assert _left(out) == []
    wrote = [line for line in stdout.splitlines() if line.startswith("wrote ")]
    assert wrote == [f"wrote {out}/metrics.json, telemetry.mcap (no plots)"]


@pytest.mark.timeout(120)
def test_a_run_with_plots_names_them(run_apac, tmp_path):
    out = tmp_path / "plots"
    p = run_apac("run", CONFIGS / "two_link.toml", "--transport", "inproc", "--duration", 0.05,
                 "--out", out, "--no-progress", cwd=ROOT)
    stdout, err = p.communicate(timeout=90)
    assert p.returncode == 0, err
    n = len(list(out.glob("*.png")))
    assert n > 0 and f"wrote {out}/metrics.json, telemetry.mcap, plots ({n} PNG)" in stdout
    assert _left(out) == []


@pytest.mark.timeout(120)
def test_a_failed_run_leaves_no_lock(run_apac, tmp_path):
    cfg = config_variant(tmp_path, "two_link_1khz.toml", [("K = 25.0", "K = 150.0")])
    out = tmp_path / "diverged"
    p = run_apac("run", cfg, "--transport", "inproc", "--out", out, "--no-plots",
                 "--no-progress", cwd=ROOT)
    _, err = p.communicate(timeout=90)
    assert p.returncode != 0 and "diverged" in err
    assert (out / "metrics.json").exists() and _left(out) == []


@pytest.mark.timeout(120)
def test_an_interrupted_run_leaves_no_lock(run_apac, tmp_path):
    out = tmp_path / "interrupted"
    p = run_apac("run", CONFIGS / "two_link.toml", "--transport", "inproc", "--duration", 600,
                 "--out", out, "--no-plots", "--no-progress", cwd=ROOT)
    wait_for(lambda: len(_left(out)) == 2 or p.poll() is not None, 60, "the lock and reserve")
    assert _left(out) == sorted([LOCK_NAME, RESERVE_NAME])  # held while the run runs
    time.sleep(0.5)
    p.send_signal(signal.SIGINT)
    p.communicate(timeout=60)
    assert p.returncode != 0
    assert _left(out) == []
