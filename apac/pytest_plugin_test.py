"""The pytest plugin (``apac.pytest_plugin``, loaded by its ``pytest11`` entry point) seen from
a user's test suite, run by pytester in a pytest of its own: the fixture fails a test that
leaves a process running (and still ends that process), passes one that waits for or stops
what it started, and its markers are registered (``--strict-markers``)."""

from __future__ import annotations

import sys

import pytest

from .pytest_plugin import alive, wait_for

pytest_plugins = ["pytester"]
pytestmark = pytest.mark.system  # each test starts a pytest, which starts processes

SLEEPER = f"[{sys.executable!r}, '-c', 'import time; time.sleep(120)']"

USER_TESTS = f"""
import os
import pytest

SLEEPER = {SLEEPER}


def test_leaves_a_process_running(apac_runner):
    p = apac_runner.spawn(SLEEPER)
    with open(os.environ["APAC_TEST_PIDFILE"], "w") as f:
        f.write(str(p.pid))


def test_stops_what_it_started(apac_runner):
    p = apac_runner.spawn(SLEEPER)
    apac_runner.stop(p)
    assert p.poll() is not None


def test_waits_for_what_it_started(apac_runner):
    p = apac_runner.spawn(["{sys.executable}", "-c", "print(6 * 7)"])
    assert p.communicate(timeout=60)[0] == "42\\n"


@pytest.mark.apac_realtime
def test_without_the_fixture():
    pass
"""


def test_the_fixture_fails_a_test_that_leaves_a_process_running(pytester, monkeypatch,
                                                                 tmp_path):
    pidfile = tmp_path / "pid"
    monkeypatch.setenv("APAC_TEST_PIDFILE", str(pidfile))
    pytester.makepyfile(test_user=USER_TESTS)
    result = pytester.runpytest_subprocess("--strict-markers", "-p", "no:cacheprovider",
                                           timeout=240)
    result.assert_outcomes(passed=3, failed=1)
    pid = int(pidfile.read_text())
    result.stdout.fnmatch_lines([
        "*_ test_leaves_a_process_running _*",
        f"apac_runner: processes left after the test: pid {pid} (*sleep(120)*) was still "
        "running at the end of the test (stopped by its PID)",
        "FAILED test_user.py::test_leaves_a_process_running*",
    ])
    wait_for(lambda: not alive(pid), 10, "the process left running to be ended")


def test_the_fixture_marks_its_tests_apac_system(pytester):
    pytester.makepyfile(test_user=USER_TESTS)
    result = pytester.runpytest_subprocess("--strict-markers", "-p", "no:cacheprovider",
                                           "-m", "not apac_system", timeout=240)
    result.assert_outcomes(passed=1, deselected=3)
    result = pytester.runpytest_subprocess("--markers", timeout=240)
    result.stdout.fnmatch_lines(["@pytest.mark.apac_system: *", "@pytest.mark.apac_realtime: *"])
