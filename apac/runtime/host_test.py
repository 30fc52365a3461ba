"""Tests of the host helpers of the loops: the CPU wake-up latency request, the interrupt
latch."""

import os
import signal
import sys

import pytest

from apac.runtime.host import InterruptLatch, cpu_wake_latency


def test_wake_latency_bound_is_written_and_held(tmp_path):
    f = tmp_path / "cpu_dma_latency"
    f.write_bytes(b"")
    warnings: list[str] = []
    with cpu_wake_latency(0, warnings.append, path=str(f)) as held:
        assert held
        assert f.read_bytes() == (0).to_bytes(4, sys.byteorder)  # the kernel's format
    with cpu_wake_latency(25, warnings.append, path=str(f)) as held:
        assert held
        assert int.from_bytes(f.read_bytes()[-4:], sys.byteorder) == 25
    assert warnings == []


def test_no_request_opens_nothing(tmp_path):
    warnings: list[str] = []
    with cpu_wake_latency(None, warnings.append, path=str(tmp_path / "absent")) as held:
        assert not held
    assert warnings == []


def test_unwritable_device_warns_once_and_runs(tmp_path):
    warnings: list[str] = []
    with cpu_wake_latency(0, warnings.append, path=str(tmp_path / "absent")) as held:
        assert not held
    assert len(warnings) == 1
    assert warnings[0].startswith("warning: transport.cpu_dma_latency_us = 0: cannot open ")
    assert "the CPUs may sleep between cycles" in warnings[0]


# -- this host's bus cycle figure ------------------------------------------------------------

def test_saved_bus_cycle_is_read_back_on_this_host_and_merged(tmp_path):
    from apac.runtime.host import read_bus_cycle, save_bus_cycle

    path = tmp_path / "apac" / "bus.json"
    assert read_bus_cycle(path) is None  # nothing recorded
    assert save_bus_cycle({2: 310.0, 6: 650.0}, path) == path
    save_bus_cycle({6: 700.0}, path)  # measured again: replaces 6, keeps 2
    fig = read_bus_cycle(path)
    assert fig is not None and fig.path == str(path)
    assert fig.p50_s == {2: 310e-6, 6: 700e-6}
    assert fig.source == "benchmarks/lockstep_latency.py --save-host"
    assert fig.estimate_s(6) == 700e-6
    assert fig.load_average is None or fig.load_average >= 0.0
    assert abs(fig.estimate_s(4) - 505e-6) < 1e-12  # on the line through 2 and 6
    assert not list(path.parent.glob("*.tmp"))


def test_another_hosts_or_a_damaged_figure_is_no_figure(tmp_path):
    import json

    from apac.runtime.host import host_identity, read_bus_cycle, save_bus_cycle

    path = save_bus_cycle({6: 650.0}, tmp_path / "bus.json")
    record = json.loads(path.read_text())
    assert record["host"] == host_identity() and record["cycle_latency_p50_us"] == {"6": 650.0}
    other = dict(host_identity(), cpu_model="another CPU")
    assert read_bus_cycle(path, other) is None
    assert read_bus_cycle(path).estimate_s(2) is None  # one count: no line to read off
    for damaged in ("{", "[]", json.dumps({**record, "cycle_latency_p50_us": {"6": -1}}),
                    json.dumps({**record, "cycle_latency_p50_us": {"x": 1}}),
                    json.dumps({**record, "schema": 2})):
        path.write_text(damaged)
        assert read_bus_cycle(path) is None


def test_the_figure_lives_in_the_users_cache(monkeypatch, tmp_path):
    from apac.runtime.host import bus_cycle_path

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert bus_cycle_path() == tmp_path / "apac" / "bus_cycle_latency.json"


def test_an_interrupt_a_library_swallows_is_still_latched_and_raised_by_check():
    def library_callback():  # what numba's or a finaliser's callback does with an exception
        try:
            os.kill(os.getpid(), signal.SIGINT)
            for _ in range(1000):  # the handler runs between bytecodes
                pass
        except KeyboardInterrupt:
            return "swallowed"
        return "not interrupted"

    # Python's own handler, as a process starts with (an earlier test may have left another)
    before = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with InterruptLatch() as latch:
            assert not latch()
            assert library_callback() == "swallowed"
            assert latch()
            with pytest.raises(KeyboardInterrupt):
                latch.check()
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    finally:
        signal.signal(signal.SIGINT, before)


def test_the_latch_leaves_an_embedding_programs_own_handler_alone():
    def own(_signum, _frame):
        own.calls += 1
    own.calls = 0
    before = signal.signal(signal.SIGINT, own)
    try:
        with InterruptLatch() as latch:
            assert signal.getsignal(signal.SIGINT) is own
            os.kill(os.getpid(), signal.SIGINT)
            for _ in range(1000):
                pass
            assert own.calls == 1 and not latch()
        assert signal.getsignal(signal.SIGINT) is own
    finally:
        signal.signal(signal.SIGINT, before)
