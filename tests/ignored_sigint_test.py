"""The tests that stop a child with SIGINT (``python -m can.logger``) pass however the suite
was started: here from a shell that runs pytest as a background job with SIGINT ignored (the
child inherits the ignored signal unless the test gives it back its default action,
``conftest.default_sigint``)."""

from __future__ import annotations

import shlex
import subprocess
import sys

import pytest

from .conftest import ROOT

# each case starts a pytest that runs a whole-system test (apac runs, loggers): system
pytestmark = pytest.mark.system

STOPPED_BY_SIGINT = [
    "bus/can/interfaces/zenoh_can_test.py::test_can_logger_captures_frames_decodable_with_the_dbc",
    "tests/can_run_test.py::test_can_fd_two_link_at_1khz_fits_and_matches_inproc",
    "tests/vendor_capture_test.py::test_can_logger_records_an_odrive_run_decodable_with_both_dbcs",
    "tests/out_folder_release_test.py::test_an_interrupted_run_leaves_no_lock",
]


@pytest.mark.timeout(240)
@pytest.mark.parametrize("test_id", STOPPED_BY_SIGINT)
def test_a_sigint_stopped_child_stops_when_the_suite_ignores_sigint(test_id):
    # one xdist worker (-n 1): the test runs in a worker, as in the suite, without a second
    # worker's start-up and collection for a single test
    pytest_cmd = shlex.join([sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider",
                             "-n", "1", test_id])
    # a non-interactive shell starts a background job with SIGINT ignored; trap makes it so
    # for every shell
    script = f'trap "" INT; {pytest_cmd} & wait $!'
    r = subprocess.run(["bash", "-c", script], cwd=ROOT, capture_output=True, text=True,
                       timeout=200)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert "1 passed" in r.stdout
