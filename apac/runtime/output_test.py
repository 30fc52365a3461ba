"""The output folder's one free-space check, and the size it asks for."""

import shutil
from collections import namedtuple

from .output import CYCLE_BYTES, LOCK_ENV, prepare_out_dir, release_out_dir, telemetry_bytes

_Usage = namedtuple("_Usage", "total used free")


def test_the_plant_of_a_supervisor_does_not_check_again(tmp_path, monkeypatch):
    """The supervisor checked the free space, then wrote its reserve: its plant, whose folder
    the supervisor holds, does not check again (it failed the check by the reserve's
    size: exit 1, "plant did not come up within 60 s")."""
    need = telemetry_bytes(16000, 2)
    monkeypatch.setattr(shutil, "disk_usage", lambda p: _Usage(10 * need, 0, need - 1))
    out = tmp_path / "run"
    out.mkdir()
    monkeypatch.setenv(LOCK_ENV, str(out.resolve()))
    assert prepare_out_dir(out, need) == out
    monkeypatch.delenv(LOCK_ENV)
    try:
        prepare_out_dir(tmp_path / "other", need)
    except Exception as exc:  # noqa: BLE001 - the supervisor's own check still refuses
        assert "MB free; the run needs about" in str(exc)
    else:
        raise AssertionError("a folder without room was accepted")
    finally:
        release_out_dir(tmp_path / "other")


def test_the_estimate_follows_the_measured_size(tmp_path):
    """The estimate of a cycle is the measured zstd MCAP's, with a margin of 1.1x-2x (it was
    150 + 150 n bytes, 2.3x the two-link file): a 1 s two-link run in process."""
    from apac.config import load_config
    from apac.runtime.inproc import run_inproc
    from tests.conftest import CONFIGS

    cfg = load_config(CONFIGS / "two_link.toml", duration_s=1.0)
    run_inproc(cfg, "apac", tmp_path / "r", progress=False)
    real = (tmp_path / "r" / "telemetry.mcap").stat().st_size / cfg.cycles
    a, b = CYCLE_BYTES
    assert 1.1 * real < a + 2 * b < 2.0 * real, real
