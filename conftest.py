"""Settings of every test run (loaded whatever folder is tested): the depth of the
property-based fuzzing. The fuzz properties (``contract/messages_test.py``,
``tests/bad_input_test.py``) draw ``APAC_FUZZ_EXAMPLES`` cases each (10,000 by default, the
whole suite); the unit run, ``-m "not system"``, draws 1,000 unless the variable says otherwise,
so that it stays about a minute on two cores (drawing the cases is what takes the time)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

from tests.realtime_room import RealtimeRoom

UNIT_FUZZ_EXAMPLES = "1000"

# Bytecode is written even under PYTHONDONTWRITEBYTECODE (set in some CI images), into the
# gitignored __pycache__ folders beside the sources (numba's cache of the kernels is there
# already): without it every pytest worker redoes the assertion rewriting of every test
# module at every run (about 6 s of CPU each) and every interpreter a test starts compiles
# the project's modules again (about 0.2 s of CPU each). The processes the tests start keep
# their environment (they read that bytecode, they write none).
sys.dont_write_bytecode = False


def pytest_configure(config) -> None:
    if "not system" in (config.getoption("markexpr", "") or ""):
        os.environ.setdefault("APAC_FUZZ_EXAMPLES", UNIT_FUZZ_EXAMPLES)
    if hasattr(config, "workerinput"):  # an xdist worker: its base temp is in the run's own
        config.stash[ROOM] = RealtimeRoom(Path(config.option.basetemp).parent)


def pytest_collection_modifyitems(config, items) -> None:
    """A test of the pytest plugin's kind (``apac_system``, ``apac_realtime``: the examples of
    ``docs/examples``) is one of this project's ``system`` / ``realtime`` tests too, so that
    ``-m "not system"`` leaves it out as it leaves out the others (the markers are added
    before ``-m`` selects, which is why the fixture's name is checked as well). Under xdist,
    the workers run the tests in the order of :func:`_order` (tests/conftest.py, which marks
    the ``system`` tests, has run by then)."""
    for item in items:
        if "apac_runner" in getattr(item, "fixturenames", ()) or \
                item.get_closest_marker("apac_system"):
            item.add_marker(pytest.mark.system)
        if item.get_closest_marker("apac_realtime"):
            item.add_marker(pytest.mark.realtime)
        if _is_realtime(item):
            item.add_marker(pytest.mark.xdist_group(REALTIME_GROUP))
        elif item.get_closest_marker("fuzz"):  # a minute of CPU on its own (10,000 cases):
            item.add_marker(pytest.mark.xdist_group(f"fuzz {item.nodeid}"))  # either worker
        elif not item.get_closest_marker("system"):  # a module's unit tests on one worker:
            # its imports, fixtures and compiled kernels paid once
            item.add_marker(pytest.mark.xdist_group(item.path.name))
    if hasattr(config, "workerinput"):  # the same order on every worker (xdist checks it)
        items.sort(key=_order)


def _order(item) -> int:
    """Under xdist: the realtime group first, and beside it the unit tests (one process each,
    which the realtime tests' margins allow: docs/DESIGN.md, the tests section), the fuzz
    tests first (the longest, each a group of its own), then the whole-system tests, which
    wait for the realtime group to end."""
    if _is_realtime(item):
        return 0
    if item.get_closest_marker("fuzz"):
        return 1
    return 3 if item.get_closest_marker("system") else 2


# --- parallel runs (pytest-xdist, ``-n`` in pyproject's addopts) -----------------------------
# A ``realtime`` test runs on the wall clock: its bounds hold with the machine's other load
# (two busy loops on 2 cores), not with a second whole-system test of this suite beside it
# (its processes, several each). So, under xdist, every realtime test is sent to one worker as
# one group (``--dist loadgroup``), and holds an exclusive lock for as long as realtime tests
# follow each other there; every whole-system test holds the lock shared
# (tests/realtime_room.py): the other workers finish the one they are in, then wait. A unit
# test takes no lock: in its worker's own process, it is at most one busy loop beside a
# realtime test, and the other workers run the unit tests while the realtime group runs.

REALTIME_GROUP = "realtime"


def _is_realtime(item) -> bool:
    return item is not None and item.get_closest_marker("realtime") is not None


@pytest.hookimpl(wrapper=True, tryfirst=True)
def pytest_runtest_protocol(item, nextitem):
    """Setup, call and teardown of each realtime and whole-system test inside the room (on an
    xdist worker only): a realtime test alone, exclusive until the next test of this worker is
    not realtime. The outermost wrapper: the wait for the room is not in the test's own
    timeout."""
    room = item.config.stash.get(ROOM, None)
    if room is None or not _in_the_room(item):
        return (yield)
    realtime = _is_realtime(item)
    if not realtime and not item.config.stash.get(FIRST_DONE, False):
        # this worker's first whole-system test: the realtime tests go in first, if the
        # session has any (another worker's)
        item.config.stash[FIRST_DONE] = True
        if any(map(_is_realtime, item.session.items)):
            room.wait_for_the_first_exclusive(FIRST_EXCLUSIVE_WAIT_S)
    room.enter(exclusive=realtime)
    try:
        return (yield)
    finally:
        if not (realtime and _is_realtime(nextitem)):
            room.leave()


def _in_the_room(item) -> bool:
    """A realtime test and a whole-system test go through the room; a unit test (in its
    worker's process, one CPU at most, as one busy loop) runs beside a realtime test."""
    return _is_realtime(item) or item.get_closest_marker("system") is not None


ROOM = pytest.StashKey[RealtimeRoom]()
FIRST_DONE = pytest.StashKey[bool]()  # this worker's first test has been let in
FIRST_EXCLUSIVE_WAIT_S = 60.0  # the realtime worker's start-up, at most (its collection is done)
