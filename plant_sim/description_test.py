"""The URDF front end: published files load, ill-posed ones are refused in one line, mimic
joints follow their leader, locked joints are rigid."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from plant_sim.description import ModelError, describe
from plant_sim.drive import Drive, DriveConfig
from plant_sim.model import ActuatorParams, RobotModel
from plant_sim.simulator import PlantSimulator

ROBOTS = Path(__file__).resolve().parents[1] / "configs" / "robots"
INERTIA = '<inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/>'


def link(name: str, mass: str | None = "1", inertia: str = INERTIA, geometry: bool = False) -> str:
    inertial = "" if mass is None else (f'<inertial><origin xyz="0.1 0 0"/><mass value="{mass}"/>'
                                        f'{inertia}</inertial>')
    geom = '<visual><geometry><mesh filename="package://x/m.stl"/></geometry></visual>' \
        if geometry else ""
    return f'<link name="{name}">{inertial}{geom}</link>'


def joint(name: str, parent: str, child: str, kind: str = "revolute", axis: str = "0 0 1",
          extra: str = "") -> str:
    limit = '<limit lower="-2" upper="2" effort="10" velocity="5"/>' if kind != "fixed" else ""
    return (f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
            f'<origin xyz="0.2 0 0"/><axis xyz="{axis}"/>{limit}{extra}</joint>')


def write(tmp_path: Path, *parts: str) -> Path:
    p = tmp_path / "r.urdf"
    p.write_text('<robot name="r">' + "".join(parts) + "</robot>")
    return p


def refused(path: Path, **kw) -> str:
    with pytest.raises(ModelError) as e:
        describe(path, **kw)
    msg = str(e.value)
    assert "\n" not in msg and len(msg) < 400
    return msg


def test_massless_frames_on_fixed_joints_merge_into_their_parent(tmp_path):
    p = write(tmp_path, link("base"), link("arm"), link("flange", "0", ""), link("tcp", None),
              joint("j1", "base", "arm"), joint("f", "arm", "flange", "fixed"),
              joint("t", "flange", "tcp", "fixed"))
    d = describe(p)
    assert list(d.kinds) == ["j1"] and d.model.nv == 1
    assert d.model.inertias[1].mass == pytest.approx(1.0)  # nothing added, nothing lost


def test_a_movable_joint_with_no_mass_behind_it_is_one_line_naming_the_link(tmp_path):
    p = write(tmp_path, link("base"), link("arm"), link("tip", "0", ""),
              joint("j1", "base", "arm"), joint("j2", "arm", "tip"))
    assert "joint 'j2' moves no mass: link 'tip'" in refused(p)
    # locked, it moves nothing: accepted
    assert list(describe(p, locked={"j2": 0.5}).kinds) == ["j1"]


def test_a_moving_link_with_geometry_and_no_inertial_is_refused(tmp_path):
    p = write(tmp_path, link("base"), link("arm"), link("forearm", None, geometry=True),
              joint("j1", "base", "arm"), joint("f", "arm", "forearm", "fixed"))
    msg = refused(p)
    assert "link 'forearm' has geometry but no <inertial>" in msg and "joint 'j1'" in msg
    # the same link on the fixed base is a static part: fine
    p = write(tmp_path, link("world", None, geometry=True), link("base"), link("arm"),
              joint("w", "world", "base", "fixed"), joint("j1", "base", "arm"))
    assert list(describe(p).kinds) == ["j1"]


@pytest.mark.parametrize("mass, inertia, words", [
    ("1e300", INERTIA, "mass = 1e+300: must be in [0, 100000] kg"),
    ("-1", INERTIA, "mass = -1: must be in"),
    ("1", '<inertia ixx="1" iyy="0.1" izz="0.1" ixy="0" ixz="0" iyz="0"/>',
     "breaks the triangle inequality"),
    ("1", '<inertia ixx="1" iyy="1" izz="-1" ixy="0" ixz="0" iyz="0"/>',
     "must be positive definite"),
    ("1", '<inertia ixx="1e300" iyy="1" izz="1" ixy="0" ixz="0" iyz="0"/>', "at most 100000"),
    ("0", INERTIA, "mass = 0 with a non-zero inertia: a massless link has none"),
])
def test_physically_impossible_inertials_are_refused(tmp_path, mass, inertia, words):
    p = write(tmp_path, link("base"), link("arm", mass, inertia), joint("j1", "base", "arm"))
    assert words in refused(p)


def test_a_zero_axis_is_refused_and_long_values_are_cut(tmp_path):
    p = write(tmp_path, link("base"), link("arm"), joint("j1", "base", "arm", axis="0 0 0"))
    assert "joint 'j1' axis xyz = '0 0 0': must be a non-zero vector" in refused(p)
    huge = "9" * 50_000
    p = write(tmp_path, link("base"), link("arm", huge), joint("j1", "base", "arm"))
    msg = refused(p)
    assert len(msg) < 300 and "link 'arm' mass" in msg and "..." in msg
    p = write(tmp_path, link("base"), link("arm"), joint("j1", "base", "arm", axis="x" * 9000))
    msg = refused(p)
    assert "..." in msg and len(msg) < 300


def test_joint_values_beyond_a_physical_range_are_refused(tmp_path):
    p = write(tmp_path, link("base"), link("arm"),
              joint("j1", "base", "arm").replace('xyz="0.2 0 0"', 'xyz="1e300 0 0"'))
    assert "origin xyz has 1e+300: must be within +-10000" in refused(p)
    p = write(tmp_path, link("base"), link("arm"),
              joint("j1", "base", "arm").replace('effort="10"', 'effort="1e300"'))
    assert "limit effort = 1e+300: must be in [0, 1e+09]" in refused(p)


def test_urdfdom_prints_are_captured_not_leaked(tmp_path, capfd):
    p = write(tmp_path, link("a"), link("a"))  # urdfdom: "Error: link 'a' is not unique."
    msg = refused(p)
    assert "cannot be parsed" in msg and "not unique" in msg
    out, err = capfd.readouterr()
    assert err == "" and out == ""


def test_transmission_gazebo_and_package_meshes_load(tmp_path):
    tags = ('<transmission name="t"><type>x</type><joint name="j1"><hardwareInterface>E'
            '</hardwareInterface></joint></transmission><gazebo><plugin name="p" '
            'filename="libp.so"/></gazebo>')
    p = write(tmp_path, link("base", geometry=True), link("arm", geometry=True),
              joint("j1", "base", "arm"), tags)
    assert list(describe(p).kinds) == ["j1"]


def _mimic_pair(tmp_path: Path, multiplier: float, offset: float) -> Path:
    mimic = f'<mimic joint="a" multiplier="{multiplier}" offset="{offset}"/>'
    return write(tmp_path, link("base"), link("l1"), link("l2"),
                 joint("a", "base", "l1", axis="0 1 0"),
                 joint("b", "l1", "l2", axis="0 1 0", extra=mimic))


def test_a_mimic_joint_follows_its_leader_and_is_not_actuated(tmp_path):
    p = _mimic_pair(tmp_path, 2.0, 0.1)
    d = describe(p)
    assert list(d.kinds) == ["a"] and d.model.nq == 1 and set(d.mimics) == {"b"}
    full = pin.buildModelFromXML(p.read_text())  # b independent
    fd, md = full.createData(), d.model.createData()
    for qa in (-0.7, 0.0, 0.4, 1.3):
        pin.framesForwardKinematics(d.model, md, np.array([qa]))
        pin.framesForwardKinematics(full, fd, np.array([qa, 2.0 * qa + 0.1]))
        k, kf = d.model.getFrameId("l2"), full.getFrameId("l2")
        assert np.allclose(md.oMf[k].homogeneous, fd.oMf[kf].homogeneous, atol=1e-12)


def test_the_mimic_model_s_dynamics_are_the_constrained_full_model_s(tmp_path):
    """``S^T M S q'' + S^T h(q, S q') = tau`` with ``S = [1, m]^T`` (the mimic's constraint)."""
    p = _mimic_pair(tmp_path, -1.5, 0.2)
    act = ActuatorParams(rotor_inertia=0.0)
    model = RobotModel.from_urdf(p, {"a": act})
    full = pin.buildModelFromXML(p.read_text())
    full.gravity = model.pin_model.gravity
    fd = full.createData()
    S = np.array([[1.0], [-1.5]])
    for qa, va, tau in ((0.3, 1.0, 0.5), (-1.0, -2.0, 3.0)):
        qf, vf = np.array([qa, -1.5 * qa + 0.2]), (S @ [va])
        M = S.T @ pin.crba(full, fd, qf) @ S
        M = 0.5 * (M + M.T)
        h = S.T @ pin.nonLinearEffects(full, fd, qf, vf)
        expect = np.linalg.solve(M, np.array([tau]) - h)
        got = model.forward_dynamics(model.pin_model, model.create_data(), np.array([qa]),
                                     np.array([va]), np.array([tau]))
        assert got == pytest.approx(expect, rel=1e-10)
    # and the plant runs it: a hanging pair swings without blowing up
    sim = PlantSimulator(model, [Drive("a", DriveConfig(), act)], 1e-3, 4, "rk4",
                         q0=np.array([0.5]), qdot0=np.zeros(1))
    for _ in range(200):
        sim.apply_command(0, "torque", 0.0)
        sim.advance()
    assert np.all(np.isfinite(sim.q)) and abs(sim.q[0]) < 10 and sim.q[0] != 0.5


def test_a_locked_leader_locks_its_mimics_at_their_position():
    d = describe(ROBOTS / "panda.urdf", locked={"panda_finger_joint1": 0.02})
    assert d.locked == {"panda_finger_joint1": 0.02, "panda_finger_joint2": 0.02}
    assert d.model.nq == 7 and "panda_finger_joint2" not in d.kinds
    full = pin.buildModelFromXML((ROBOTS / "panda.urdf").read_text())
    q = np.zeros(7)
    md, fd = d.model.createData(), full.createData()
    pin.framesForwardKinematics(d.model, md, q)
    pin.framesForwardKinematics(full, fd, np.r_[q, 0.02, 0.02])
    for frame in ("panda_leftfinger", "panda_rightfinger"):
        a, b = md.oMf[d.model.getFrameId(frame)], fd.oMf[full.getFrameId(frame)]
        assert np.allclose(a.translation, b.translation, atol=1e-12)
    # the fingers' 30 g stay on the arm: the reduced model's total mass is the file's
    assert sum(i.mass for i in d.model.inertias) == pytest.approx(
        sum(i.mass for i in full.inertias))


def test_a_mimic_locked_alone_or_past_its_limit_is_refused():
    with pytest.raises(ModelError, match="a mimic of 'panda_finger_joint1': lock"):
        describe(ROBOTS / "panda.urdf", locked={"panda_finger_joint2": 0.01})
    with pytest.raises(ModelError, match=r"panda_finger_joint1 = 0.5: must lie within"):
        describe(ROBOTS / "panda.urdf", locked={"panda_finger_joint1": 0.5})


@pytest.mark.parametrize("urdf, n", [("panda.urdf", 8), ("ur5_robot.urdf", 6),
                                     ("xarm7.urdf", 7)])
def test_the_gallery_loads_as_published(urdf, n):
    d = describe(ROBOTS / urdf)
    assert len(d.kinds) == n
    assert all(lim.effort and lim.velocity for lim in d.limits.values())
