"""The cycle-latency plot of bus runs."""

import numpy as np

from apac.plots import plot_cycle_latency

METRICS = {"robot": "two_link_1khz", "transport": "zenoh", "clock": "realtime",
           "control_period_s": 0.001, "realtime_deadline_us": 800.0, "deadline_misses": 2,
           "paused_cycles": 1, "overruns": 1}


def test_cycle_latency_plot_is_written(tmp_path):
    lat = np.full(500, 350e-6)
    lat[[10, 20]] = 800e-6  # closed at the deadline
    lat[30] = 0.05  # a pause
    assert plot_cycle_latency(lat, METRICS, tmp_path) == ["cycle_latency.png"]
    png = (tmp_path / "cycle_latency.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000


def test_lockstep_and_empty_runs(tmp_path):
    lock = {**METRICS, "clock": "lockstep", "realtime_deadline_us": None}
    assert plot_cycle_latency(np.full(50, 3e-4), lock, tmp_path) == ["cycle_latency.png"]
    assert plot_cycle_latency([], lock, tmp_path / "nowhere") == []
