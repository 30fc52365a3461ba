"""Acceptance: the paper's two-link case study, 4 s at Tc = 0.25 ms, every actuator mode.

APAC reaches an rms position error over the second half of at most 0.01 deg per joint and at
least 10x less than the decoupled PD with the same K and Lambda.
"""

import math
from pathlib import Path

import pytest

from apac.config import load_config
from apac.runtime.inproc import run_inproc

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "two_link.toml"


@pytest.fixture(scope="module")
def pd_rms():
    m = run_inproc(load_config(CONFIG), "pd", None, progress=False).metrics
    return m["rms_error_rad"]


@pytest.mark.parametrize("drive", ["torque", "current", "voltage"])
def test_apac_two_link_each_mode(drive, pd_rms):
    cfg = load_config(CONFIG, drive_kind=drive)
    m = run_inproc(cfg, "apac", None, progress=False).metrics
    assert m["modes"] == [drive, drive]
    for k, rms in enumerate(m["rms_error_rad"]):
        assert math.degrees(rms) <= 0.01, (drive, m["rms_error_deg"])
        assert pd_rms[k] >= 10 * rms, (drive, pd_rms, m["rms_error_rad"])


def test_pd_baseline_matches_the_independent_figures(pd_rms):
    # an independent implementation of these equations reached about 0.13 / 0.05 deg
    deg = [math.degrees(x) for x in pd_rms]
    assert deg[0] == pytest.approx(0.13, rel=0.15)
    assert deg[1] == pytest.approx(0.05, rel=0.15)


def test_one_ms_period_diverges_as_design_says():
    cfg = load_config(CONFIG, control_period_s=0.001, duration_s=1.0)
    m = run_inproc(cfg, "pd", None, progress=False, warn=lambda line: None).metrics
    assert not m["stable"]
