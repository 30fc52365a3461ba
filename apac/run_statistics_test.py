"""The running statistics give the figures of the whole arrays, to the bit."""

from __future__ import annotations

import math

import numpy as np
import pytest

from apac.run_statistics import RunStatistics
from apac.verdict import judge


def _array_figures(err: np.ndarray, cmd: np.ndarray) -> dict:
    """The figures as computed from whole arrays before the statistics existed."""
    n = err.shape[0]
    second = err[n // 2:]
    return {"rms": np.sqrt(np.mean(second ** 2, axis=0)),
            "max": np.max(np.abs(err), axis=0),
            "cmd": np.max(np.abs(cmd), axis=0),
            "stable": bool(np.all(np.isfinite(err))) and bool(np.all(np.abs(err) < 10.0))}


def _run(rng: np.random.Generator, cycles: int, joints: int):
    err = rng.standard_normal((cycles, joints)) * 10.0 ** rng.uniform(-4, -1, joints)
    states = [rng.standard_normal((cycles, joints)) for _ in range(3)]
    return err, states


def _blocks(stats: RunStatistics, err, states, rng, sizes=(1, 7, 256, 2000)) -> None:
    c = 0
    while c < err.shape[0]:
        k = int(rng.choice(sizes))
        stats.add(c, err[c:c + k], [s[c:c + k] for s in states], states[2][c:c + k])
        c += k


@pytest.mark.parametrize("joints", [2, 3, 6])
def test_blocks_give_the_figures_of_the_whole_arrays_to_the_bit(joints):
    rng = np.random.default_rng(joints)
    cycles = 20001
    err, states = _run(rng, cycles, joints)
    bounds = list(np.quantile(np.abs(err), 0.999, axis=0))
    streamed = RunStatistics(joints, bounds, cycles // 2)
    _blocks(streamed, err, states, rng)
    whole = RunStatistics.of_arrays(err, states, bounds, states[2])
    ref = _array_figures(err, states[2])
    for s in (streamed, whole):
        summary = s.tracking_summary()
        assert summary["rms_error_rad"] == [float(x) for x in ref["rms"]]  # ==, not approx
        assert summary["max_error_rad"] == [float(x) for x in ref["max"]]
        assert s.max_abs_commands() == [float(x) for x in ref["cmd"]]
        assert s.stable == ref["stable"]
    assert vars(streamed).keys() == vars(whole).keys()
    for name, value in vars(whole).items():
        assert np.array_equal(getattr(streamed, name), value), name
    # the verdict of the statistics is the verdict of the arrays: the bounds are crossed
    v_arrays = judge(err, 1e-3, [f"j{k}" for k in range(joints)], bounds, states=states)
    v_stats = judge(streamed, 1e-3, [f"j{k}" for k in range(joints)], bounds)
    assert v_arrays == v_stats and v_stats.outcome == "tracking_lost"
    assert len(v_stats.reasons) == joints


def test_non_finite_values_and_their_first_cycles_are_kept():
    rng = np.random.default_rng(5)
    err, states = _run(rng, 3000, 2)
    err[2100, 1] = math.nan
    states[0][1500, 1] = math.inf  # a velocity: diverged from its first cycle
    states[1][2900, 0] = math.nan
    bounds = [1.0, 1.0]
    streamed = RunStatistics(2, bounds, 1500)
    _blocks(streamed, err, states, rng, sizes=(3, 500))
    assert list(streamed.first_nonfinite) == [2900, 1500]
    assert not streamed.stable
    assert math.isnan(streamed.tracking_summary()["max_error_rad"][1])
    ref = _array_figures(err, states[2])
    assert math.isnan(streamed.tracking_summary()["rms_error_rad"][1])
    assert streamed.tracking_summary()["rms_error_rad"][0] == float(ref["rms"][0])
    joints = ["a", "b"]
    assert judge(streamed, 1e-3, joints, bounds) == judge(err, 1e-3, joints, bounds,
                                                          states=states)
    assert judge(streamed, 1e-3, joints, bounds).outcome == "diverged"


def test_a_second_half_from_elsewhere_equals_that_of_a_shorter_run():
    rng = np.random.default_rng(9)
    err, states = _run(rng, 4000, 2)
    planned = RunStatistics(2, [1.0, 1.0], 5000)  # planned 10000 cycles, ended at 4000
    _blocks(planned, err, states, rng)
    short = planned.with_second_half([err[2000:2001], err[2001:3500], err[3500:]], 2000)
    assert short.tracking_summary() == RunStatistics.of_arrays(err, states, [1.0, 1.0]
                                                               ).tracking_summary()
    assert planned.half_rows == 0  # the copy's sums are its own


def test_no_cycle_gives_nan_errors_zero_commands_and_stable():
    s = RunStatistics(3, [1.0] * 3, 0)
    assert all(math.isnan(x) for x in s.tracking_summary()["rms_error_rad"])
    assert all(math.isnan(x) for x in s.tracking_summary()["max_error_rad"])
    assert s.max_abs_commands() == [0.0] * 3 and s.stable


def test_blocks_must_come_in_order_and_bounds_match_the_joints():
    s = RunStatistics(2, [1.0, 1.0], 0)
    with pytest.raises(ValueError, match="next cycle is 0"):
        s.add(5, np.zeros((3, 2)))
    with pytest.raises(ValueError, match="bounds"):
        RunStatistics(2, [1.0], 0)
    with pytest.raises(ValueError, match="bounds"):
        judge(s, 1e-3, ["a", "b"], [1.0, 2.0])


def _column_firsts(err: np.ndarray, states, bounds) -> tuple[list, list, list, list, list]:
    """The first cycles read column by column, one joint at a time (the reference)."""
    n = err.shape[1]
    nonfinite, over, at_over, worst, worst_e = [], [], [], [], []
    for j in range(n):
        rows = [int(np.flatnonzero(~np.isfinite(a[:, j]))[0]) for a in (err, *states)
                if a.shape[1] > j and (~np.isfinite(a[:, j])).any()]
        nonfinite.append(min(rows) if rows else -1)
        col = [abs(x) if math.isfinite(x) else -math.inf for x in err[:, j]]
        past = [i for i, x in enumerate(col) if x > bounds[j]]
        over.append(past[0] if past else -1)
        at_over.append(abs(err[past[0], j]) if past else 0.0)
        best = max(col)
        worst.append(col.index(best) if best > -math.inf else -1)
        worst_e.append(best)
    return nonfinite, over, at_over, worst, worst_e


@pytest.mark.parametrize("seed", range(6))
def test_first_cycles_are_those_of_each_column_read_alone(seed):
    """Non-finite values in the errors and in states of fewer columns, bounds crossed late
    and never, ties of the largest error: blocks of every size give each joint's first
    cycles as one column read alone does."""
    rng = np.random.default_rng(100 + seed)
    cycles, n = 600, 4
    err, states = _run(rng, cycles, n)
    states[1] = states[1][:, :2]  # a state of the first two joints only
    for a in (err, states[0], states[1]):
        for _ in range(int(rng.integers(0, 4))):
            a[int(rng.integers(0, cycles)), int(rng.integers(0, a.shape[1]))] = rng.choice(
                [math.nan, math.inf, -math.inf])
    err[int(rng.integers(0, cycles)), 1] = err[int(rng.integers(0, cycles)), 1] = 0.5  # a tie
    bounds = [float(np.nanquantile(np.abs(np.where(np.isfinite(err), err, 0.0))[:, j], q))
              for j, q in enumerate((0.5, 0.999, 1.0, 0.9))]
    bounds[2] = math.inf  # never crossed
    streamed = RunStatistics(n, bounds, cycles // 2)
    _blocks(streamed, err, states, rng, sizes=(1, 2, 5, 64))
    nonfinite, over, at_over, worst, worst_e = _column_firsts(err, states, bounds)
    assert list(streamed.first_nonfinite) == nonfinite
    assert list(streamed.first_over) == over
    assert list(streamed.error_at_first_over) == at_over
    assert [int(w) if e > -math.inf else -1 for w, e in zip(streamed.worst, streamed.worst_error)
            ] == worst
    assert list(streamed.worst_error) == worst_e
