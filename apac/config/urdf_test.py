"""A run configuration over a published URDF: locked joints, every movable joint accounted
for, the reference checked against the URDF's limits, the effort limit as the drive's bound."""

from __future__ import annotations

from pathlib import Path

import pytest

from apac.config import ConfigError, load_config
from apac.runtime.inproc import run_inproc

ROOT = Path(__file__).resolve().parents[2]
ROBOTS = ROOT / "configs" / "robots"
INERTIA = '<inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/>'
ACT = ("actuator = { gear_ratio = 50.0, rotor_inertia = 2e-5, torque_constant = 0.1, "
       "back_emf_constant = 0.1, resistance = 0.5, inductance = 0.001 }")


def pendulum_urdf(effort: float = 50.0, velocity: float = 3.0, massless_l1: bool = False,
                  j2_origin: str = "0.4 0 0") -> str:
    def link(n, m="1", ine=INERTIA):
        return (f'<link name="{n}"><inertial><origin xyz="0.2 0 0"/><mass value="{m}"/>{ine}'
                f'</inertial></link>')
    lim = f'<limit lower="-1.5" upper="1.5" effort="{effort}" velocity="{velocity}"/>'
    zero = '<inertia ixx="0" iyy="0" izz="0" ixy="0" ixz="0" iyz="0"/>'
    l1 = link("l1", "0", zero) if massless_l1 else link("l1")
    return ('<robot name="p">' + link("base") + l1 + link("l2") +
            '<joint name="j1" type="revolute"><parent link="base"/><child link="l1"/>'
            f'<axis xyz="0 1 0"/>{lim}</joint>'
            '<joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/>'
            f'<origin xyz="{j2_origin}"/><axis xyz="0 1 0"/>{lim}</joint></robot>')


def config(tmp_path: Path, urdf: str, joints: str, robot: str = "", **_kw) -> Path:
    (tmp_path / "p.urdf").write_text(urdf)
    p = tmp_path / "p.toml"
    p.write_text(f'schema = 1\n[robot]\nurdf = "p.urdf"\n{robot}\n[simulation]\n'
                 f'duration_s = 1.0\n{joints}')
    return p


def cosine(j: str, amplitude: float = 10.0, f: float = 0.5, offset: float = 0.0) -> str:
    return (f'[joints.{j}]\ntrajectory = {{ kind = "cosine", amplitude_deg = {amplitude}, '
            f'frequency_hz = {f}, offset_deg = {offset} }}\n{ACT}\n')


def refused(path: Path) -> str:
    with pytest.raises(ConfigError) as e:
        load_config(path)
    msg = str(e.value)
    assert "\n" not in msg
    return msg


def test_a_movable_joint_without_trajectory_or_lock_is_refused_with_the_lock_to_write(tmp_path):
    p = config(tmp_path, pendulum_urdf(), cosine("j1"))
    assert refused(p) == ("joints.j2: missing (every movable joint needs a trajectory); or lock "
                          "it: [robot.locked_joints] j2 = { position_deg = ... }")
    p = config(tmp_path, pendulum_urdf(), cosine("j1"),
               "[robot.locked_joints]\nj2 = { position_deg = 30.0 }")
    cfg = load_config(p)
    assert cfg.joint_names == ["j1"] and cfg.locked_joints == {"j2": pytest.approx(0.5235987756)}


@pytest.mark.parametrize("entry, words", [
    ("j2 = { position_m = 0.1 }", "must be { position_deg = <number> } (a revolute joint)"),
    ("j2 = 3", "must be { position_deg = <number> }"),
    ("nope = { position_deg = 1 }", "robot.locked_joints.nope: no such joint"),
    ("j2 = { position_deg = 100.0 }", "must lie within the URDF's limits"),
])
def test_bad_locked_joint_entries_are_one_line(tmp_path, entry, words):
    p = config(tmp_path, pendulum_urdf(), cosine("j1"), f"[robot.locked_joints]\n{entry}")
    assert words in refused(p)


def test_a_trajectory_for_a_locked_joint_is_refused(tmp_path):
    p = config(tmp_path, pendulum_urdf(), cosine("j1") + cosine("j2"),
               "[robot.locked_joints]\nj2 = { position_deg = 0.0 }")
    assert "joints.j2: the joint is locked" in refused(p)


def test_a_reference_past_a_position_limit_names_the_joint_the_time_and_the_value(tmp_path):
    # 0 -> 100 deg: past the upper limit 1.5 rad = 85.94 deg
    p = config(tmp_path, pendulum_urdf(), cosine("j1", 50.0) + cosine("j2"))
    assert refused(p) == ("joints.j1.trajectory: q_d = 86.02 deg at t = 0.756 s is past the "
                          "URDF's upper limit 85.94 deg (robot.check_limits = false runs it "
                          "anyway)")
    p.write_text(p.read_text().replace('urdf = "p.urdf"', 'urdf = "p.urdf"\ncheck_limits = false'))
    assert load_config(p).check_limits is False


def test_a_reference_past_the_velocity_limit_is_refused(tmp_path):
    # peak velocity A w = 20 deg * 2 pi 2 Hz = 251 deg/s > 1 rad/s = 57.3 deg/s
    p = config(tmp_path, pendulum_urdf(velocity=1.0), cosine("j1", 20.0, 2.0) + cosine("j2"))
    msg = refused(p)
    assert msg.startswith("joints.j1.trajectory: q_d' = ") and \
        "past the URDF's velocity limit 57.3 deg/s" in msg


def test_a_reference_past_the_effort_limit_by_inverse_dynamics_is_refused(tmp_path):
    # holding the arm horizontal against gravity takes about 1 kg * 9.81 * 0.2 + 1 * 9.81 *
    # 0.6 = 7.8 N m at j1
    p = config(tmp_path, pendulum_urdf(effort=5.0), cosine("j1", 5.0) + cosine("j2", 5.0))
    msg = refused(p)
    assert msg.startswith("joints.j1.trajectory: needs ") and "at t = 0 s" in msg and \
        "past the URDF's effort limit 5 N m" in msg


def test_a_singular_mass_matrix_is_one_line_never_a_traceback(tmp_path):
    # j2 coincides with j1 and l1 is massless: both joints turn the same body
    urdf = pendulum_urdf(massless_l1=True, j2_origin="0 0 0")
    act0 = ACT.replace("rotor_inertia = 2e-5", "rotor_inertia = 0.0")
    joints = (cosine("j1").replace(ACT, act0) + cosine("j2").replace(ACT, act0))
    p = config(tmp_path, urdf, joints)
    msg = refused(p)
    assert msg.startswith("robot: the mass matrix is singular at the start pose (t = 0): "
                          "joints 'j")
    assert "rotor_inertia > 0" in msg


def test_the_urdf_effort_limit_bounds_the_drive_and_is_counted(tmp_path):
    p = config(tmp_path, pendulum_urdf(effort=5.0), cosine("j1", 5.0) + cosine("j2", 5.0),
               "check_limits = false")
    cfg = load_config(p, duration_s=0.2)
    assert [j.drive.torque_limit_nm for j in cfg.joints] == [5.0, 5.0]
    r = run_inproc(cfg, "apac", None, progress=False, warn=lambda line: None)
    assert r.metrics["saturation"]["current_limit"][0] > 0
    # a lower bound of the config stays
    p.write_text(p.read_text() + '[drive]\ntorque_limit_nm = 2.0\n')
    assert [j.drive.torque_limit_nm for j in load_config(p).joints] == [2.0, 2.0]


@pytest.mark.parametrize("robot", ["panda", "ur5", "xarm7"])
def test_the_gallery_configs_load_within_their_limits(robot):
    cfg = load_config(ROBOTS / f"{robot}.toml")
    assert cfg.check_limits and len(cfg.joints) in (6, 7)
    assert all(j.drive.torque_limit_nm > 0 for j in cfg.joints)  # the URDF's effort limits
    if robot == "panda":
        assert cfg.locked_joints == {"panda_finger_joint1": 0.02, "panda_finger_joint2": 0.02}


def test_a_long_urdf_name_is_one_short_line(tmp_path):
    p = tmp_path / "p.toml"
    p.write_text(f'schema = 1\n[robot]\nurdf = "{"x" * 300}.urdf"\n')
    msg = refused(p)
    assert msg.startswith("robot.urdf = 'xxx") and "...': file not found next to p.toml" in msg
    assert len(msg) < 120


def test_viewers_get_the_locked_gripper_where_the_plant_has_it():
    """The MCAP's frame tree of the Panda: every URDF joint's transform, the locked fingers at
    their lock (the plant's reduced model), the arm at the run's q."""
    import numpy as np
    import pinocchio as pin

    from apac.telemetry import Kinematics

    cfg = load_config(ROBOTS / "panda.toml")
    k = Kinematics(cfg.urdf, cfg.locked_joints)
    assert k.model.nq == 7
    q = np.linspace(0.1, 0.7, 7)
    moving = {(x["parent_frame_id"], x["child_frame_id"]): x for x in k.moving_transforms(q, 0)}
    finger = moving[("panda_hand", "panda_rightfinger")]["translation"]
    full = pin.buildModelFromXML((ROBOTS / "panda.urdf").read_text())
    d = full.createData()
    pin.framesForwardKinematics(full, d, np.r_[q, 0.02, 0.02])
    hand, right = (d.oMf[full.getFrameId(n, pin.FrameType.BODY)]
                   for n in ("panda_hand", "panda_rightfinger"))
    want = hand.actInv(right).translation
    assert [finger["x"], finger["y"], finger["z"]] == pytest.approx(want.tolist(), abs=1e-12)


def test_a_mimic_of_an_actuated_joint_runs_with_no_agent_and_follows_it(tmp_path):
    """j3 mimics j2 (multiplier 0.5): two agents, the plant moves j3 with j2, and the
    viewers' frame of j3 turns by half of q2."""
    import math

    from apac.telemetry import Kinematics

    mimic = pendulum_urdf().replace(
        "</robot>", '<link name="l3"><inertial><origin xyz="0.1 0 0"/><mass value="0.5"/>'
        f'{INERTIA}</inertial></link><joint name="j3" type="revolute"><parent link="l2"/>'
        '<child link="l3"/><origin xyz="0.4 0 0"/><axis xyz="0 1 0"/><limit lower="-1.5" '
        'upper="1.5" effort="50" velocity="3"/><mimic joint="j2" multiplier="0.5"/></joint>'
        "</robot>")
    p = config(tmp_path, mimic, cosine("j1") + cosine("j2", 20.0))
    cfg = load_config(p, duration_s=0.2)
    assert cfg.joint_names == ["j1", "j2"]
    r = run_inproc(cfg, "apac", None, progress=False, warn=lambda line: None)
    assert r.metrics["outcome"] == "ok" and max(r.metrics["rms_error_deg"]) < 0.5
    q = r.recorder.q[-1]
    assert abs(q[1]) > 0.05  # about 3.8 deg at 0.2 s
    k = Kinematics(cfg.urdf, cfg.locked_joints)
    edge = {x["child_frame_id"]: x for x in k.moving_transforms(q, 0)}["l3"]["rotation"]
    assert 2.0 * math.atan2(edge["y"], edge["w"]) == pytest.approx(0.5 * q[1], abs=1e-9)
