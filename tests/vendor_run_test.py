"""``apac run --transport can`` over the vendor protocols (ODrive CANSimple, moteus) in
lockstep, against ``--transport inproc``; and the refusals of the protocol settings at load.

Tolerance: the vendors' frames carry float32 (ODrive: turns, turns/s, N m; moteus: float32
registers), so a lockstep run over a vendor protocol equals the in-process run within float32
quantisation: every joint's rms and max error within ``REL_TOLERANCE`` = 1e-4 relative of the
in-process run's (measured: <= 3e-7 ODrive, <= 1.5e-6 moteus, see docs/hil.md).
"""

from __future__ import annotations

import json

import pytest

from apac.cli import main
from apac.config import load_config
from apac.runtime.inproc import run_inproc

from .conftest import CONFIGS

REL_TOLERANCE = 1e-4


def _run(run_apac, config, out, duration):
    p = run_apac("run", str(config), "--transport", "can", "--duration", duration, "--out",
                 out, "--no-plots", out_dir=out)
    _, stderr = p.communicate(timeout=240)
    assert p.returncode == 0, stderr
    return json.loads((out / "metrics.json").read_text())


@pytest.mark.timeout(300)
@pytest.mark.parametrize("config, duration, protocol, fd", [
    ("two_link_odrive.toml", "0.5", "odrive", False),
    ("biped6_moteus.toml", "0.1", "moteus", True),
])
def test_vendor_lockstep_equals_inproc_within_float32(run_apac, tmp_path, config, duration,
                                                      protocol, fd):
    m = _run(run_apac, CONFIGS / config, tmp_path / "out", duration)
    cfg = load_config(CONFIGS / config, duration_s=float(duration))
    ref = run_inproc(cfg, "apac", None, progress=False, warn=lambda line: None).metrics
    assert m["completed"] and m["cycles"] == cfg.cycles
    for key in ("rms_error_rad", "max_error_rad"):
        for got, want in zip(m[key], ref[key]):
            assert abs(got - want) <= REL_TOLERANCE * want, (key, got, want)
    assert m["dropped_messages"] == 0 and m["can"]["dropped"] == {}
    assert m["can"]["protocol"] == protocol and m["can"]["fd"] == fd
    assert m["can"]["cycles"] == cfg.cycles
    load = m["bus_load"]
    assert load["profile"] == protocol and load["fits"] and 0.4 < load["utilisation"] < 0.8
    assert m["cycle_latency_us"]["samples"] == cfg.cycles


@pytest.mark.parametrize("args, text", [
    (["--drive", "current"], "joints.joint1.drive.kind = 'current': an odrive drive emulates "
                             "only torque drives"),
    (["--drive", "voltage"], "an odrive drive emulates only torque"),
    (["--mode", "current"], "joints.joint1.mode = 'current': refused, an odrive drive serves "
                            "only torque mode"),
])
def test_odrive_refuses_other_kinds_and_modes_at_load(capsys, args, text):
    assert main(["run", str(CONFIGS / "two_link_odrive.toml"), "--transport", "inproc",
                 *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and text in err[0]


def test_protocol_settings_refused_at_load(tmp_path, capsys):
    cases = [
        ('protocol = "odrive"', 'protocol = "canopen"', "drive.protocol = 'canopen'"),
        ("drive = { node_id = 2 }", "drive = { node_id = 1 }", "node_id = 1: already"),
        ("drive = { node_id = 1 }", 'drive = { node_id = 1, protocol = "moteus" }', "mixed"),
    ]
    for i, (old, new, text) in enumerate(cases):
        src = (CONFIGS / "two_link_odrive.toml").read_text()
        assert old in src
        p = tmp_path / f"v{i}.toml"
        p.write_text(src.replace(old, new, 1).replace('urdf = "two_link.urdf"',
                                                       f'urdf = "{CONFIGS / "two_link.urdf"}"'))
        assert main(["run", str(p), "--transport", "inproc"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and text in err[0], err


def test_moteus_needs_can_fd(tmp_path, capsys):
    src = (CONFIGS / "biped6_moteus.toml").read_text().replace("fd = true", "fd = false")
    src = src.replace("data_bitrate = 5_000_000", "").replace(
        'urdf = "biped6.urdf"', f'urdf = "{CONFIGS / "biped6.urdf"}"')
    p = tmp_path / "nofd.toml"
    p.write_text(src)
    assert main(["run", str(p), "--transport", "can", "--duration", "0.01"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "needs CAN-FD" in err[0]
