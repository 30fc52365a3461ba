"""The supervisor's CPU layout (``transport.pin_cpus``)."""

import os

from apac.runtime.supervisor import cpu_split


def test_the_agent_of_the_last_state_shares_the_plants_cpu(monkeypatch):
    monkeypatch.setattr(os, "sched_getaffinity", lambda _pid: {0, 1})
    assert cpu_split(True, 2) == ({0}, [{1}, {0}])  # joint1's state goes out first
    assert cpu_split(True, 6) == ({0}, [{1}, {0}, {1}, {0}, {1}, {0}])
    monkeypatch.setattr(os, "sched_getaffinity", lambda _pid: {2, 3, 5})
    assert cpu_split(True, 4) == ({2}, [{3}, {5}, {2}, {3}])


def test_no_pinning_when_off_or_on_one_cpu(monkeypatch):
    monkeypatch.setattr(os, "sched_getaffinity", lambda _pid: {0, 1})
    assert cpu_split(False, 2) == (None, [None, None])
    monkeypatch.setattr(os, "sched_getaffinity", lambda _pid: {0})
    assert cpu_split(True, 3) == (None, [None, None, None])
