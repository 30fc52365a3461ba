"""``phases_s``: the wall time of a run split as its user waits for it."""

import time

import pytest

from apac.runtime.phases import loop_window, phases, process_start_unix, with_plots


def test_this_process_started_before_now_and_not_long_ago():
    started = process_start_unix()
    assert started <= time.time()
    assert time.time() - started < 3600.0  # a test process is young


def test_phases_split_the_wall_time_at_the_loop_window():
    m = {"loop_wall_clock_s": loop_window(102.0, 105.5)}
    p = phases(m, started_unix=100.0, verdict_unix=106.0)
    assert p == pytest.approx({"startup": 2.0, "loop": 3.5, "finish": 0.5, "total": 6.0})
    p = with_plots(p, 0.75)
    assert p is not None
    assert p["plots"] == 0.75 and p["total"] == pytest.approx(6.75)


def test_a_run_whose_loop_never_ran_has_no_phases():
    assert phases({}, started_unix=100.0, verdict_unix=101.0) is None
    assert with_plots(None, 1.0) is None
