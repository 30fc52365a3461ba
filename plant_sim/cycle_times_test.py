"""The per-cycle durations in fixed memory (``plant_sim.cycle_times``)."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from plant_sim.cycle_times import (
    BUCKET_RATIO,
    BUCKETS,
    FOLD_AT,
    HIGHEST_S,
    LOWEST_S,
    RELATIVE_PRECISION,
    CycleTimes,
    EventLog,
    bucket_of,
)


def _durations(n: int, seed: int = 1) -> np.ndarray:
    """Latency-like samples [s]: a log-normal body around 300 us and a tail to 40 ms."""
    rng = np.random.default_rng(seed)
    a = rng.lognormal(np.log(3e-4), 0.4, n)
    tail = rng.random(n) < 0.02
    a[tail] = rng.uniform(5e-3, 4e-2, int(tail.sum()))
    return a


def _fed(a: np.ndarray, exact: int, fold_every: int = 997, sink=None) -> CycleTimes:
    t = CycleTimes(sink=sink, exact=exact)
    for k, x in enumerate(a.tolist()):
        t.append(x)
        if k % fold_every == 0:
            t.fold()
    return t


def test_a_run_that_fits_reports_numpy_s_figures_to_the_bit():
    a = _durations(5000)
    t = _fed(a, exact=5000)
    assert t.exact and len(t) == 5000
    for q in (0, 50, 90, 99, 100):
        assert t.percentile(q) == float(np.percentile(a, q))
    assert t.maximum() == float(a.max())
    assert t.summary_us() == {"p50": float(np.percentile(a, 50)) * 1e6,
                              "p99": float(np.percentile(a, 99)) * 1e6,
                              "max": float(a.max()) * 1e6, "samples": 5000}
    assert np.array_equal(t.kept(), a)


@pytest.mark.parametrize("n", [5001, 40_000])
def test_a_longer_run_reports_p50_and_p99_within_the_stated_precision(n):
    a = _durations(n, seed=n)
    t = _fed(a, exact=5000)
    assert not t.exact and len(t) == n
    for q in (1, 10, 50, 90, 99, 99.9):
        want = float(np.percentile(a, q))
        assert abs(t.percentile(q) - want) <= RELATIVE_PRECISION * want, q
    assert t.maximum() == float(a.max())  # exact
    assert t.percentile(100) == float(a.max()) and t.percentile(0) == float(a.min())
    assert len(t.kept()) == 5000 and np.array_equal(t.kept(), a[:5000])


def test_every_value_of_a_bucket_is_within_the_precision_of_its_middle():
    edges = LOWEST_S * BUCKET_RATIO ** np.arange(0, BUCKETS - 2)
    inside = np.concatenate([edges, edges * (1 + 1e-9), edges * BUCKET_RATIO * (1 - 1e-9)])
    k = bucket_of(inside)
    mid = LOWEST_S * BUCKET_RATIO ** (k - 0.5)
    keep = inside < HIGHEST_S
    assert np.all(np.abs(mid[keep] - inside[keep]) <= RELATIVE_PRECISION * inside[keep] * 1.000001)
    assert bucket_of(np.array([0.0, -1.0, LOWEST_S / 2, np.nan])).tolist() == [0, 0, 0, 0]
    assert bucket_of(np.array([HIGHEST_S * 2, np.inf])).tolist() == [BUCKETS - 1] * 2


def test_memory_stays_fixed_and_the_sink_gets_every_sample_in_order():
    got: list[np.ndarray] = []
    t = CycleTimes(sink=got.append, exact=1000)
    a = _durations(3 * FOLD_AT + 17)
    for x in a.tolist():
        t.append(x)
        if t.due():
            t.fold()
    assert len(t.block) < FOLD_AT  # the block never grows past a fold
    t.fold()
    assert np.array_equal(np.concatenate(got), a)
    assert t._exact.size == 1000 and t._counts.size == BUCKETS  # noqa: SLF001


def test_a_fold_beside_a_thread_that_appends_loses_and_doubles_nothing():
    t = CycleTimes(exact=100)
    n = 200_000
    done = threading.Event()

    def appender():
        for k in range(n):
            t.append(1e-4 + k * 1e-12)
        done.set()

    th = threading.Thread(target=appender)
    th.start()
    while not done.is_set():
        t.fold()
    th.join()
    t.fold()
    assert len(t) == n and int(t._counts.sum()) == n  # noqa: SLF001
    assert t.maximum() == 1e-4 + (n - 1) * 1e-12


def test_no_sample_has_no_figures():
    t = CycleTimes()
    assert not t and len(t) == 0
    assert t.summary_us() == {"p50": None, "p99": None, "max": None, "samples": 0}
    with pytest.raises(ValueError):
        t.percentile(50)


def test_an_event_log_keeps_the_first_records_and_counts_them_all():
    log = EventLog(keep=3, key="late_s")
    for c in range(10):
        log.append({"cycle": c, "late_s": 0.001 * (c % 7)})
    assert [r["cycle"] for r in log] == [0, 1, 2] and len(log) == 3
    assert log.total == 10 and log.worst == 0.006
    plain = EventLog(keep=2)
    for c in range(5):
        plain.append(c)
    assert list(plain) == [0, 1] and plain.total == 5 and plain.worst == 0.0
