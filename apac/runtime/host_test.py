"""Tests of the host helpers of the loops: the CPU wake-up latency request."""

import sys

from apac.runtime.host import cpu_wake_latency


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
