"""``phases_s``: the wall time of a run split as its user waits for it."""

import time

import pytest

from apac.runtime.phases import loop_window, phases, process_start_unix, with_plots


def test_this_process_started_before_now_and_not_long_ago():
    started = process_start_unix()
    assert started <= time.time()
    assert time.time() - started < 3600.0  # a test process is young


def test_phases_split_the_wall_time_at_the_loop_window():
    m = {"loop_wall_clock_s": loop_window(102.0, 3.5)}
    p = phases(m, started_unix=100.0, verdict_unix=106.0)
    assert p == pytest.approx({"startup": 2.0, "loop": 3.5, "finish": 0.5, "total": 6.0})
    p = with_plots(p, 0.75)
    assert p is not None
    assert p["plots"] == 0.75 and p["total"] == pytest.approx(6.75)


def test_a_run_whose_loop_never_ran_has_no_phases():
    assert phases({}, started_unix=100.0, verdict_unix=101.0) is None
    assert with_plots(None, 1.0) is None


def test_the_loop_phase_is_the_loop_s_own_length_not_the_wall_clock_s_difference():
    """A start of 1.8e9 s holds its value to about 2e-7 s: the end less the start is not the
    loop's length to the bit, and the loop phase must hold the loop's ``wall_s``."""
    seconds = 0.9019581050015404
    window = loop_window(1_798_000_000.123, seconds)
    p = phases({"loop_wall_clock_s": window}, started_unix=1_798_000_000.0,
               verdict_unix=window["end"] + 0.1)
    assert p is not None and p["loop"] == seconds
    assert window["end"] - window["start"] != seconds  # why the length is kept apart
