"""A user's tests of their own robot configuration (``my_robot.toml`` beside this file), with
APAC-bus's Python API and its pytest plugin (installed with ``apac-bus``: nothing to import
for the fixture).

    pytest docs/examples/test_my_robot.py

``apac.run`` runs in this process; the ``apac_runner`` fixture starts ``apac run`` as a
separate program (a plant and one process per joint agent over Zenoh: a free loopback port and
fresh credentials per run, its files under the test's ``tmp_path``), ends every process it
started when the test is over, and fails the test if one was still running. Its tests carry
the ``apac_system`` marker (``-m "not apac_system"`` leaves them out).
"""

from pathlib import Path

import numpy as np
import pytest

import apac

CONFIG = Path(__file__).with_name("my_robot.toml")


def test_my_config_meets_its_bound_in_process(tmp_path):
    result = apac.run(CONFIG, transport="inproc", out=tmp_path, plots=False)
    assert result.outcome == "ok", result.reasons
    assert result.exit_code == 0
    # the second half of the run: well inside the 1 deg bound of my_robot.toml
    assert result.metrics.rms("joint1") < 0.5
    assert result.metrics.rms("joint2") < 0.2
    tel = result.telemetry()["joint1"]
    assert len(tel.t) == result.metrics.cycles == 2000
    assert np.max(np.abs(np.degrees(tel.error))) < 1.0


def test_pd_does_not_meet_my_bound(tmp_path):
    """A failed run is a result, not an exception: outcome, reasons, exit code 1."""
    result = apac.run(CONFIG, transport="inproc", controller="pd", out=tmp_path, plots=False)
    assert result.outcome == "tracking_lost"
    assert result.exit_code == 1
    assert result.reasons[0].startswith("joint1: tracking error")


def test_a_bad_override_is_one_line(tmp_path):
    with pytest.raises(apac.ConfigError, match=r"--duration = -1.0: must be a number > 0"):
        apac.load_config(CONFIG, duration=-1.0)


def test_over_zenoh_equals_in_process_to_the_bit(apac_runner, tmp_path):
    bus = apac_runner.run(CONFIG, transport="zenoh", duration=1.0, plots=False, timeout=300)
    assert bus.returncode == 0, bus.stderr
    assert bus.stdout.splitlines()[-1] == "outcome: ok"
    ref = apac.run(CONFIG, transport="inproc", duration=1.0, out=tmp_path / "ref", plots=False)
    over_zenoh, in_process = bus.result.telemetry(), ref.telemetry()
    assert len(over_zenoh) == len(in_process) == 1000
    for name in ("q", "qdot", "command"):
        np.testing.assert_array_equal(getattr(over_zenoh, name), getattr(in_process, name))
    assert bus.result.metrics.rms_error == ref.metrics.rms_error
