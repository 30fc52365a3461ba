"""Prismatic joints: trajectories in metres (``*_m`` keys), errors reported in
metres, a one-line error (exit 2) for a position key in the other joint kind's unit. A small
generated robot: a vertical lift (prismatic, against gravity) carrying a wrist (revolute)."""

from __future__ import annotations

import json

import pytest

from apac.config import ConfigError, load_config

from .conftest import CONFIGS, apac_cmd

URDF = """<?xml version="1.0"?>
<robot name="lift">
  <link name="base"/>
  <link name="carriage">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="1.0"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial>
  </link>
  <link name="arm">
    <inertial><origin xyz="0.2 0 0" rpy="0 0 0"/><mass value="0.3"/>
      <inertia ixx="0.0001" ixy="0" ixz="0" iyy="0.004" iyz="0" izz="0.004"/></inertial>
  </link>
  <joint name="lift" type="prismatic">
    <parent link="base"/><child link="carriage"/><axis xyz="0 1 0"/>
    <limit lower="-1.0" upper="1.0" effort="1000" velocity="10"/>
  </joint>
  <joint name="wrist" type="revolute">
    <parent link="carriage"/><child link="arm"/><axis xyz="0 0 1"/>
    <limit lower="-6.3" upper="6.3" effort="1000" velocity="100"/>
  </joint>
</robot>
"""

LIFT = 'trajectory = { kind = "cosine", amplitude_m = 0.05, frequency_hz = 1.0 }'
WRIST = 'trajectory = { kind = "cosine", amplitude_deg = 30.0, frequency_hz = 1.0 }'


def _robot(tmp_path, lift=LIFT, wrist=WRIST):
    """two_link.toml's gains and actuators on the lift robot (gravity along -y, the lift's
    axis)."""
    (tmp_path / "lift.urdf").write_text(URDF)
    text = (CONFIGS / "two_link.toml").read_text()
    text = text.replace('name = "two_link"', 'name = "lift"').replace(
        'urdf = "two_link.urdf"', 'urdf = "lift.urdf"')
    text = text[:text.index("[joints.joint1]")]
    p = tmp_path / "lift.toml"
    p.write_text(text + f"[joints.lift]\n{lift}\n\n[joints.wrist]\n{wrist}\n")
    return p


@pytest.mark.timeout(120)
def test_a_prismatic_joint_tracks_in_metres_in_process(run_apac, tmp_path):
    cfg = _robot(tmp_path)
    out = tmp_path / "out"
    p = run_apac.run(apac_cmd("run", cfg, "--transport", "inproc", "--duration", "2",
                                "--out", out, "--no-plots"), timeout=100)
    assert p.returncode == 0, p.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["outcome"] == "ok" and m["error_unit"] == ["m", "deg"]
    # the lift moves 0 .. 0.1 m (A (1 - cos)) and follows it to a few millimetres
    assert m["max_error"][0] < 0.005 and m["rms_error"][0] < 0.002
    assert m["acceptance_max_error"][0] == 0.05  # [acceptance] max_error_m
    assert m["max_error"][1] < 0.1  # the wrist, in degrees
    assert "lift " in p.stdout and " m, wrist " in p.stdout and " deg;" in p.stdout
    ref = load_config(cfg).joints[0].make_reference()
    assert ref.sample(0.5)[0] == pytest.approx(0.1)  # metres, not radians of degrees
    print(f"prismatic lift: max error {1e3 * m['max_error'][0]:.2f} mm, rms (2nd half) "
          f"{1e3 * m['rms_error'][0]:.2f} mm; wrist max {m['max_error'][1]:.4f} deg")


@pytest.mark.parametrize("lift, wrist, message", [
    ('trajectory = { kind = "cosine", amplitude_deg = 3.0 }', WRIST,
     "joints.lift.trajectory.amplitude_deg: the joint is prismatic: its positions are in "
     "metres; give amplitude_m"),
    (LIFT, 'trajectory = { kind = "quintic", end_m = 0.3, duration_s = 1.0 }',
     "joints.wrist.trajectory.end_m: the joint is revolute: its positions are in degrees; "
     "give end_deg"),
    ('trajectory = { kind = "periodic_spline", points_m = [0.0, 0.1], period_s = 1.0 }', WRIST,
     "joints.lift.trajectory.points_m: must have at least 3 numbers"),
])
def test_a_position_in_the_wrong_unit_is_one_line(tmp_path, lift, wrist, message):
    cfg = _robot(tmp_path, lift, wrist)
    with pytest.raises(ConfigError) as e:
        load_config(cfg)
    assert str(e.value) == message


@pytest.mark.timeout(60)
def test_the_wrong_unit_exits_2_with_one_line(run_apac, tmp_path):
    cfg = _robot(tmp_path, lift='trajectory = { kind = "cosine", amplitude_deg = 3.0 }')
    p = run_apac.run(apac_cmd("run", cfg, "--transport", "inproc", "--out", tmp_path / "o"),
                       timeout=50)
    assert p.returncode == 2
    assert p.stderr.strip().count("\n") == 0 and "give amplitude_m" in p.stderr
