"""High-DOF: a 24-joint serial chain (``apac.chain``) runs with 24 agent processes over Zenoh
in lockstep and equals the in-process run to the last bit."""

from __future__ import annotations

import json

import pytest

from apac.chain import chain_urdf, write_chain
from apac.config import load_config
from apac.runtime.inproc import run_inproc

from .conftest import alive


def test_chain_urdf_has_n_revolute_joints_in_order(tmp_path):
    cfg = load_config(write_chain(5, tmp_path))
    assert cfg.joint_names == ["j1", "j2", "j3", "j4", "j5"]
    assert chain_urdf(3).count('type="revolute"') == 3
    with pytest.raises(ValueError, match=r"n = 0: must be in \[1, 128\]"):
        chain_urdf(0)


@pytest.mark.timeout(600)
def test_24_joint_chain_lockstep_over_zenoh_equals_inproc(run_apac, tmp_path):
    config = write_chain(24, tmp_path / "chain", duration_s=0.02)  # 20 cycles at 1 kHz
    out = tmp_path / "z"
    p = run_apac("run", config, "--transport", "zenoh", "--out", out, "--no-plots",
                 "--no-progress", out_dir=out)
    _, stderr = p.communicate(timeout=540)
    assert p.returncode == 0, stderr
    pids = json.loads((out / "processes.json").read_text())
    assert len(pids) == 25 and not any(alive(pid) for pid in pids.values())
    m = json.loads((out / "metrics.json").read_text())
    ref = run_inproc(load_config(config), "apac", None, progress=False,
                     warn=lambda line: None).metrics
    assert m["cycles"] == ref["cycles"] == 20
    assert m["rms_error_rad"] == ref["rms_error_rad"]
    assert m["max_error_rad"] == ref["max_error_rad"]
    assert m["max_abs_command"] == ref["max_abs_command"]
