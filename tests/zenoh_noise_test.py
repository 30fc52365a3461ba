"""Lockstep over Zenoh equals the in-process run to the last bit with the drives'
non-idealities on (encoder, PLL, current-sensor noise, latency: seeded per drive)."""

from __future__ import annotations

import pytest

from apac.config import load_config
from apac.runtime.inproc import run_inproc
from apac.telemetry import read_mcap_cycles

from .conftest import CONFIGS, config_variant
from .zenoh_run_test import DURATION, run_ok

# the geared arm: joint 1 on an ODrive-like drive (8192 CPR, 1000 rad/s PLL, 0.05 A rms,
# 24 V, 40 A, 125 us latency) with its own seed, joint 2 on a moteus-like one, noisier
PROFILES = [('profile = "ideal"', 'profile = "odrive_like"\nnoise_seed = 11')]
JOINT2 = '\n[joints.joint2.drive]\nprofile = "moteus_like"\ncurrent_noise_a = 0.2\n'


@pytest.mark.timeout(180)
def test_lockstep_zenoh_equals_inproc_with_noise_on(run_apac, tmp_path):
    cfg = config_variant(tmp_path, "two_link_geared.toml", PROFILES, append=JOINT2)
    out = tmp_path / "z"
    m = run_ok(run_apac, cfg, "--transport", "zenoh", "--duration", DURATION, out=out)
    ref = run_inproc(load_config(cfg, duration_s=float(DURATION)), "apac", None,
                     progress=False, warn=lambda line: None)
    assert ref.metrics["stable"]
    assert m["rms_error_rad"] == ref.metrics["rms_error_rad"]
    assert m["max_error_rad"] == ref.metrics["max_error_rad"]
    assert m["saturation"] == ref.metrics["saturation"]
    cycles = read_mcap_cycles(out / "telemetry.mcap")
    assert m["cycles"] == 250 and len(cycles) == 250
    for c in (0, 1, 100, 249):
        assert cycles[c]["q"] == ref.recorder.q[c].tolist()
        assert cycles[c]["command"] == ref.recorder.command[c].tolist()
    ideal = run_inproc(load_config(CONFIGS / "two_link_geared.toml",
                                   duration_s=float(DURATION)),
                       "apac", None, progress=False, warn=lambda line: None)
    assert ref.metrics["rms_error_rad"] != ideal.metrics["rms_error_rad"]  # noise was on
