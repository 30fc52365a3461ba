"""Shared helpers for whole-system tests: configs in temp folders, the process harness
(:class:`Processes`, fixture ``run_apac``) and the ``system`` marker of every test that uses it.

The harness is the one the project's pytest plugin gives its users (``apac.pytest_plugin``,
fixture ``apac_runner``); ``run_apac`` takes it as it is, except that a process still running
at the end of a test is stopped without failing it (these tests leave runs to the teardown)."""

from __future__ import annotations

from pathlib import Path

import pytest

from apac.pytest_plugin import (  # noqa: F401 - the tests import them from here
    Processes,
    alive,
    apac_cmd,
    default_sigint,
    wait_for,
)

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"


def realtime_100hz_config(tmp_path: Path, max_error_deg: float = 60.0) -> Path:
    """``two_link_1khz.toml`` slowed to 100 Hz with PD gains for it: a real-time run that a
    loaded 2-core machine keeps up with (the clock rules, not the machine, under test). Those
    gains track loosely (PD max error about 39 deg), so the acceptance bound is
    ``max_error_deg`` (60 deg), not the default 5 deg."""
    return config_variant(tmp_path, "two_link_1khz.toml", replacements=[
        ("control_period_s = 0.001", "control_period_s = 0.01"), ("K = 25.0", "K = 4.0"),
        ("Lambda = 25.0", "Lambda = 5.0")],
        append=f"\n[acceptance]\nmax_error_deg = {max_error_deg}\n")


def config_variant(tmp_path: Path, name: str, replacements=(), append: str = "") -> Path:
    """Copy ``configs/<name>`` (and every URDF) into ``tmp_path`` with text replacements."""
    text = (CONFIGS / name).read_text()
    for old, new in replacements:
        assert old in text, old
        text = text.replace(old, new, 1)
    for urdf in CONFIGS.glob("*.urdf"):
        (tmp_path / urdf.name).write_text(urdf.read_text())
    p = tmp_path / name
    p.write_text(text + append)
    return p


@pytest.fixture
def run_apac():
    """The process harness of the whole-system tests (:class:`Processes`): every test that
    starts a process takes it, and is marked ``system`` for it."""
    procs = Processes()
    yield procs
    left = procs.stop_all()
    if left:
        pytest.fail("processes left after the test: " + "; ".join(left), pytrace=False)


def pytest_collection_modifyitems(config, items):
    """``system``: every test that starts processes (it takes ``run_apac``) and every test of
    a ``*_run_test.py`` module."""
    for item in items:
        if "run_apac" in getattr(item, "fixturenames", ()) or \
                item.path.name.endswith("_run_test.py"):
            item.add_marker(pytest.mark.system)
