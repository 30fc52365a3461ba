"""The two-link model from the URDF: Property 2, energy balance, friction."""

from pathlib import Path

import numpy as np
import pytest

from plant_sim.drive import Drive, DriveConfig
from plant_sim.model import ActuatorParams, ModelError, RobotModel
from plant_sim.simulator import PlantSimulator

URDF = Path(__file__).resolve().parents[1] / "configs" / "two_link.urdf"


def two_link(friction=True):
    act = ActuatorParams(rotor_inertia=0.005, coulomb_friction=0.5 if friction else 0.0,
                         viscous_friction=0.5 if friction else 0.0)
    return RobotModel.from_urdf(URDF, {"joint1": act, "joint2": act}, gravity=(0, -9.81, 0))


def test_property_2_skew_symmetry_on_random_states():
    m = two_link()
    data = m.create_data()
    rng = np.random.default_rng(1)
    for _ in range(50):
        q = rng.uniform(-np.pi, np.pi, 2)
        v = rng.uniform(-5, 5, 2)
        eps = 1e-6
        Mdot = (m.mass_matrix(data, q + eps * v) - m.mass_matrix(data, q - eps * v)) / (2 * eps)
        N = Mdot - 2 * m.coriolis_matrix(data, q, v)
        assert np.max(np.abs(N + N.T)) < 1e-6
        assert np.max(np.abs(np.diag(N))) < 1e-6  # what the decentralized proof uses
        s = rng.normal(size=2)
        assert abs(s @ N @ s) < 1e-6


def test_mass_matrix_matches_the_textbook_two_link():
    m = two_link()
    data = m.create_data()
    q = np.array([0.3, 0.8])
    D = m.mass_matrix(data, q)
    m1 = m2 = 0.5
    l1, lc, I = 0.75, 0.375, 0.0234
    d11 = m1 * lc**2 + m2 * (l1**2 + lc**2 + 2 * l1 * lc * np.cos(q[1])) + 2 * I + 0.005
    d12 = m2 * (lc**2 + l1 * lc * np.cos(q[1])) + I
    d22 = m2 * lc**2 + I + 0.005
    assert D == pytest.approx(np.array([[d11, d12], [d12, d22]]), abs=1e-12)


@pytest.mark.parametrize("integrator,bound", [("rk4", 1e-6), ("semi_implicit_euler", 5e-3)])
def test_energy_balance_without_friction_or_input(integrator, bound):
    """No friction, drives at zero current: mechanical energy drift over 1 s below ``bound``
    (relative to the energy scale m g l ~ 3.7 J)."""
    m = two_link(friction=False)
    drives = [Drive(j, DriveConfig("torque"), a) for j, a in zip(m.joint_names, m.actuators)]
    sim = PlantSimulator(m, drives, 0.00025, substeps=1, integrator=integrator,
                         q0=[0.4, -0.7], qdot0=[1.0, -2.0])
    data = m.create_data()
    e0 = m.mechanical_energy(data, sim.q, sim.qdot)
    drift = 0.0
    for _ in range(4000):
        for d in drives:  # keep the watchdog happy with a zero command
            d.accept("torque", 0.0, sim.t)
        sim.advance()
        drift = max(drift, abs(m.mechanical_energy(data, sim.q, sim.qdot) - e0))
    assert drift / 3.7 < bound


def test_friction_is_explicit_and_odd():
    m = two_link()
    v = np.array([0.5, -0.5])
    f = m.friction_torque(v)
    assert f == pytest.approx([0.5 * np.tanh(500) + 0.25, -(0.5 * np.tanh(500) + 0.25)])


def test_missing_actuator_and_missing_urdf():
    with pytest.raises(ModelError, match="joint2"):
        RobotModel.from_urdf(URDF, {"joint1": ActuatorParams()})
    with pytest.raises(ModelError, match="file not found"):
        RobotModel.from_urdf("/nonexistent.urdf", {})
