"""Settings of every test run (loaded whatever folder is tested): the depth of the
property-based fuzzing. The fuzz properties (``contract/messages_test.py``,
``tests/bad_input_test.py``) draw ``APAC_FUZZ_EXAMPLES`` cases each (10,000 by default, the
whole suite); the unit run, ``-m "not system"``, draws 1,000 unless the variable says otherwise,
so that it stays about a minute on two cores (drawing the cases is what takes the time)."""

from __future__ import annotations

import os

import pytest

UNIT_FUZZ_EXAMPLES = "1000"


def pytest_configure(config) -> None:
    if "not system" in (config.getoption("markexpr", "") or ""):
        os.environ.setdefault("APAC_FUZZ_EXAMPLES", UNIT_FUZZ_EXAMPLES)


def pytest_collection_modifyitems(items) -> None:
    """A test of the pytest plugin's kind (``apac_system``, ``apac_realtime``: the examples of
    ``docs/examples``) is one of this project's ``system`` / ``realtime`` tests too, so that
    ``-m "not system"`` leaves it out as it leaves out the others (the markers are added
    before ``-m`` selects, which is why the fixture's name is checked as well)."""
    for item in items:
        if "apac_runner" in getattr(item, "fixturenames", ()) or \
                item.get_closest_marker("apac_system"):
            item.add_marker(pytest.mark.system)
        if item.get_closest_marker("apac_realtime"):
            item.add_marker(pytest.mark.realtime)
