"""Settings of every test run (loaded whatever folder is tested): the depth of the
property-based fuzzing. The fuzz properties (``contract/messages_test.py``,
``tests/bad_input_test.py``) draw ``APAC_FUZZ_EXAMPLES`` cases each (10,000 by default, the
whole suite); the unit run, ``-m "not system"``, draws 1,000 unless the variable says otherwise,
so that it stays about a minute on two cores (drawing the cases is what takes the time)."""

from __future__ import annotations

import os

UNIT_FUZZ_EXAMPLES = "1000"


def pytest_configure(config) -> None:
    if "not system" in (config.getoption("markexpr", "") or ""):
        os.environ.setdefault("APAC_FUZZ_EXAMPLES", UNIT_FUZZ_EXAMPLES)
