"""``metrics.json`` summaries: the rms error over the second half of the run, the max over all
of it, cycle-latency percentiles."""

import math

import numpy as np
import pytest

from apac.metrics import latency_summary, tracking_summary


def quarters(n_per_quarter: int, amplitudes) -> np.ndarray:
    """An error series of four quarters, each ``+-a`` alternating (mean square ``a^2``)."""
    signs = np.where(np.arange(n_per_quarter) % 2 == 0, 1.0, -1.0)
    return np.concatenate([a * signs for a in amplitudes])


def test_rms_is_over_the_second_half_and_max_over_the_whole_run():
    """Joint 1: quarters of amplitude 4, 2, 0.3, 0.1 rad; the second half's rms is
    sqrt((0.3^2 + 0.1^2) / 2) = sqrt(0.05); the whole run's would be ~2.25, the last quarter's
    0.1, the last three quarters' ~1.17. Joint 2: zero in the first half, 0.5 after."""
    n = 100  # per quarter
    j1 = quarters(n, [4.0, 2.0, 0.3, 0.1])
    j2 = quarters(n, [0.0, 0.0, 0.5, 0.5])
    j1[7] = -6.0  # the largest error, in the first half, negative
    s = tracking_summary(np.column_stack([j1, j2]))
    assert s["rms_error_rad"][0] == pytest.approx(math.sqrt(0.05), rel=1e-12)
    assert s["rms_error_rad"][1] == pytest.approx(0.5, rel=1e-12)
    assert s["max_error_rad"] == [6.0, 0.5]
    assert all(type(x) is float for x in s["rms_error_rad"] + s["max_error_rad"])


def test_second_half_of_an_odd_number_of_cycles_starts_at_n_over_2():
    """Five cycles: the window is cycles 2, 3, 4 (``n // 2`` onwards)."""
    e = np.array([[10.0], [10.0], [3.0], [0.0], [4.0]])
    s = tracking_summary(e)
    assert s["rms_error_rad"] == [pytest.approx(math.sqrt(25.0 / 3.0), rel=1e-12)]
    assert s["max_error_rad"] == [10.0]


def test_empty_run_gives_nan_per_joint():
    s = tracking_summary(np.zeros((0, 3)))
    assert len(s["rms_error_rad"]) == 3 and all(math.isnan(x) for x in s["rms_error_rad"])
    assert all(math.isnan(x) for x in s["max_error_rad"])


def test_latency_summary_in_microseconds():
    lat = np.arange(1, 101) * 1e-5  # 10 us .. 1000 us
    s = latency_summary(lat)
    assert s["samples"] == 100
    assert s["p50"] == pytest.approx(505.0, rel=1e-9)
    assert s["p99"] == pytest.approx(990.1, rel=1e-9)
    assert s["max"] == pytest.approx(1000.0, rel=1e-12)
    assert latency_summary([]) == {"p50": None, "p99": None, "max": None, "samples": 0}
