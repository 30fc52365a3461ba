"""The gallery of published robots (configs/robots): each tracked by APAC well ahead of PD in
process, one of them over Zenoh in lockstep equal to the in-process run to the bit; and the
URDF front end's refusals as the command line shows them (one line, exit 2)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from apac.config import load_config
from apac.runtime.inproc import run_inproc
from apac.telemetry import read_mcap_cycles

from .conftest import CONFIGS, alive, apac_cmd

ROBOTS = CONFIGS / "robots"


def inproc(config: Path, controller: str, duration: float):
    cfg = load_config(config, duration_s=duration)
    return run_inproc(cfg, controller, None, progress=False, warn=lambda line: None)


@pytest.mark.timeout(240)
@pytest.mark.parametrize("robot", ["panda", "ur5", "xarm7"])
def test_a_gallery_robot_is_tracked_at_least_5x_better_than_pd(robot):
    apac, pd = (inproc(ROBOTS / f"{robot}.toml", c, 1.0) for c in ("apac", "pd"))
    assert apac.metrics["outcome"] == "ok" and pd.metrics["outcome"] == "ok"
    ratios = [p / a for a, p in zip(apac.metrics["rms_error_rad"], pd.metrics["rms_error_rad"])]
    assert min(ratios) >= 5.0, ratios
    assert max(apac.metrics["rms_error_rad"]) < 1e-3  # rad, about 0.06 deg, after 0.5 s


@pytest.mark.timeout(300)
def test_ur5_over_zenoh_in_lockstep_equals_in_process_to_the_bit(run_apac, tmp_path):
    out = tmp_path / "z"
    p = run_apac("run", ROBOTS / "ur5.toml", "--transport", "zenoh", "--duration", "0.25",
                 "--out", out, "--no-plots", "--no-progress", out_dir=out)
    _, stderr = p.communicate(timeout=280)
    assert p.returncode == 0, stderr
    assert not any(alive(pid) for pid in json.loads((out / "processes.json").read_text())
                   .values())
    m = json.loads((out / "metrics.json").read_text())
    ref = inproc(ROBOTS / "ur5.toml", "apac", 0.25)
    assert m["outcome"] == "ok" and m["transport"] == "zenoh" and m["cycles"] == 1000
    assert m["rms_error_rad"] == ref.metrics["rms_error_rad"]
    assert m["max_error_rad"] == ref.metrics["max_error_rad"]
    cycles = read_mcap_cycles(out / "telemetry.mcap")
    for c in (0, 1, 500, 999):
        assert cycles[c]["q"] == ref.recorder.q[c].tolist()
        assert cycles[c]["command"] == ref.recorder.command[c].tolist()


def _ur5_variant(tmp_path: Path, urdf_edit=None, toml_edit=None) -> Path:
    urdf = (ROBOTS / "ur5_robot.urdf").read_text()
    toml = (ROBOTS / "ur5.toml").read_text()
    (tmp_path / "ur5_robot.urdf").write_text(urdf_edit(urdf) if urdf_edit else urdf)
    p = tmp_path / "ur5.toml"
    p.write_text(toml_edit(toml) if toml_edit else toml)
    return p


def _one_line(run_apac, cfg: Path, tmp_path: Path) -> str:
    r = run_apac.run(apac_cmd("run", cfg, "--transport", "inproc", "--no-plots",
                              "--out", tmp_path / "o"), timeout=100)
    assert r.returncode == 2, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    return lines[0]


MASSLESS = ('<inertial><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" '
            'izz="0"/></inertial>')


def _inertial_of(urdf: str, link: str) -> tuple[int, int]:
    """Where ``link``'s ``<inertial>`` element is in ``urdf``."""
    a = urdf.index("<inertial>", urdf.index(f'<link name="{link}">'))
    return a, urdf.index("</inertial>", a) + len("</inertial>")


@pytest.mark.timeout(120)
def test_the_front_end_s_refusals_are_one_line_exit_2(run_apac, tmp_path):
    urdf = (ROBOTS / "ur5_robot.urdf").read_text()
    # a massless movable link: the wrist's last link weighs nothing and nothing is behind it
    a, b = _inertial_of(urdf, "wrist_3_link")
    cfg = _ur5_variant(tmp_path, lambda u: u[:a] + MASSLESS + u[b:])
    line = _one_line(run_apac, cfg, tmp_path)
    assert "joint 'wrist_3_joint' moves no mass: link 'wrist_3_link'" in line, line
    # a missing inertial: the forearm (with its meshes) loses its <inertial>
    a, b = _inertial_of(urdf, "forearm_link")
    cfg = _ur5_variant(tmp_path, lambda u: u[:a] + u[b:])
    line = _one_line(run_apac, cfg, tmp_path)
    assert "link 'forearm_link' has geometry but no <inertial>, and it moves (joint " \
           "'elbow_joint')" in line, line
    # a reference past a limit: the elbow asked for 160 + 2 x 15 = 190 deg, past 180
    cfg = _ur5_variant(tmp_path, toml_edit=lambda t: t.replace(
        'offset_deg = 60.0, amplitude_deg = 15.0', 'offset_deg = 160.0, amplitude_deg = 15.0'))
    line = _one_line(run_apac, cfg, tmp_path)
    assert line.startswith("apac: error: joints.elbow_joint.trajectory: q_d = 180") and \
        "past the URDF's upper limit 180 deg" in line, line
