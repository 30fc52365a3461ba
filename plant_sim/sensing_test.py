"""The drives' non-idealities, each measured: encoder step, PLL bandwidth, current-sensor
noise and ADC step, supply-voltage and current limits, measurement latency."""

import math
from pathlib import Path

import numpy as np
import pytest

from plant_sim.drive import PROFILES, Drive, DriveConfig
from plant_sim.model import ActuatorParams, RobotModel
from plant_sim.simulator import PlantSimulator, SimulatorError

URDF = Path(__file__).resolve().parents[1] / "configs" / "two_link.urdf"
ACT = ActuatorParams(gear_ratio=4.0, torque_constant=0.25, back_emf_constant=0.25,
                     resistance=1.0, inductance=0.001, rotor_inertia=0.001)


def _plant(cfgs, act=ACT, Tc=0.001, substeps=4, q0=(0.3, -0.2)):
    model = RobotModel.from_urdf(URDF, {"joint1": act, "joint2": act},
                                 gravity=(0.0, -9.81, 0.0))
    drives = [Drive(j, c, act) for j, c in zip(("joint1", "joint2"), cfgs)]
    return PlantSimulator(model, drives, Tc, substeps, q0=list(q0))


def test_encoder_quantises_to_counts_times_gear_ratio():
    d = Drive("j", DriveConfig(encoder_cpr=1024), ACT)
    step = 2 * math.pi / (1024 * 4.0)
    assert d.position_step == pytest.approx(step, rel=1e-15)
    q = np.linspace(-1.0, 1.0, 20001)
    m = np.array([d.encoder(float(x)) for x in q])
    assert np.max(np.abs(m - q)) <= 0.5 * step * (1 + 1e-9)
    steps = np.diff(np.unique(m))
    assert np.allclose(steps, step, rtol=1e-9)  # the reported position moves by one count
    assert Drive("j", DriveConfig(), ACT).encoder(0.123456789) == 0.123456789  # off: exact


def test_pll_bandwidth_measured_from_a_velocity_step():
    # position ramp v0 t from rest: the estimate is v0 (1 - (1 + w t) exp(-w t)) (critically
    # damped at w): it reaches v0 (1 - 2/e) at t = 1/w, which measures w
    w = 400.0
    d = Drive("j", DriveConfig(velocity_bandwidth_rad_s=w), ACT)
    d.reset_estimator(0.0, 0.0)
    dt, v0 = 1e-5, 2.0
    t_cross = None
    for i in range(1, 2000):
        v = d.track(v0 * i * dt, dt)
        if v >= v0 * (1.0 - 2.0 / math.e):
            t_cross = i * dt
            break
    assert t_cross is not None
    assert 1.0 / t_cross == pytest.approx(w, rel=0.02)
    for _ in range(20000):  # then it tracks the ramp exactly (type-2 loop)
        i += 1
        v = d.track(v0 * i * dt, dt)
    assert v == pytest.approx(v0, rel=1e-6)


def test_current_sensor_noise_rms_and_adc_step():
    d = Drive("j", DriveConfig(current_noise_a=0.2), ACT)
    x = np.array([d.sense_current(1.0) for _ in range(20000)])
    assert x.mean() == pytest.approx(1.0, abs=0.01)
    assert x.std() == pytest.approx(0.2, rel=0.03)
    q = Drive("j", DriveConfig(current_noise_a=0.2, current_adc_step_a=0.05), ACT)
    y = np.array([q.sense_current(1.0) for _ in range(2000)])
    assert np.allclose(y / 0.05, np.round(y / 0.05), atol=1e-9)
    # one generator per drive: same seed and joint, same draws; another seed, others
    a = [Drive("j", DriveConfig(current_noise_a=0.2), ACT).sense_current(0.0) for _ in "ab"]
    b = Drive("j", DriveConfig(current_noise_a=0.2, noise_seed=7), ACT).sense_current(0.0)
    assert a[0] == a[1] != b


def test_the_servo_acts_on_the_measured_current():
    # zero current reference, noisy sensor: the reported current has the sensor's rms, the
    # true current is the servo's response to minus the noise (low-passed, smaller)
    cfg = DriveConfig(current_noise_a=0.1, current_bandwidth_hz=200.0)
    p = _plant([cfg, cfg])
    measured, true = [], []
    for _ in range(3000):
        p.apply_command(0, "current", 0.0)
        p.apply_command(1, "current", 0.0)
        p.advance()
        measured.append(p.measure()[2][0])
        true.append(p.current[0])
    m, t = np.array(measured), np.array(true)
    assert np.sqrt(np.mean((m - t) ** 2)) == pytest.approx(0.1, rel=0.05)
    assert 0.005 < np.sqrt(np.mean(t ** 2)) < 0.05


def test_bus_voltage_bounds_the_servo_and_is_counted():
    act = ActuatorParams(gear_ratio=1.0, torque_constant=1.0, back_emf_constant=0.0,
                         resistance=1.0, inductance=0.001, rotor_inertia=10.0)
    cfg = DriveConfig(bus_voltage_v=2.0)
    p = _plant([cfg, cfg], act=act)
    for _ in range(200):
        p.apply_command(0, "current", 5.0)  # needs 5 V in steady state: only 2 V
        p.apply_command(1, "current", 1.0)  # needs 1 V: unsaturated
        p.advance()
    assert p.current[0] == pytest.approx(2.0, rel=1e-6)  # V_bus / R
    assert p.current[1] == pytest.approx(1.0, rel=1e-6)
    sat = p.saturation_counts()
    assert sat["bus_voltage"][0] == 200 * 4 and sat["bus_voltage"][1] < 10
    v = Drive("j", DriveConfig("voltage", bus_voltage_v=12.0), ACT)
    v.accept("voltage", -30.0, 0.0)
    assert v.voltage() == -12.0 and v.voltage_limited == 1
    assert v.capabilities.max_command == 12.0


def test_current_and_torque_limits_saturate_and_are_advertised():
    d = Drive("j", DriveConfig(current_limit_a=3.0), ACT)  # h = 1 N m/A
    d.accept("torque", 10.0, 0.0)
    assert d.current_reference() == 3.0 and d.current_limited == 1
    assert d.capabilities.max_command == 3.0  # N m: h * 3 A
    d.accept("torque", -2.0, 0.0)
    assert d.current_reference() == -2.0 and d.current_limited == 1
    t = Drive("j", DriveConfig(current_limit_a=3.0, torque_limit_nm=1.5), ACT)
    t.accept("torque", -4.0, 0.0)
    assert t.current_reference() == -1.5 and t.saturation_counts()["current_limit"] == 1


def test_latency_of_one_period_reports_the_previous_state():
    ideal = _plant([DriveConfig(), DriveConfig()])
    late = _plant([DriveConfig(latency_s=0.001), DriveConfig(latency_s=0.0005)])
    states = []
    for _ in range(50):
        states.append((ideal.q.copy(), ideal.qdot.copy()))
        q, qdot, _ = late.measure()
        if len(states) > 1:
            assert q[0] == states[-2][0][0] and qdot[0] == states[-2][1][0]  # a period old
        for p in (ideal, late):
            for k in (0, 1):
                p.apply_command(k, "torque", 0.1)
            p.advance()
        assert np.array_equal(ideal.q, late.q)  # latency changes what is seen, not physics
    with pytest.raises(SimulatorError, match="latency_s = 0.002: must be <= the control"):
        _plant([DriveConfig(latency_s=0.002), DriveConfig()])


def test_velocity_reported_is_the_estimate_and_the_pll_needs_a_fine_step():
    cfg = DriveConfig(encoder_cpr=4096, velocity_bandwidth_rad_s=500.0)
    p = _plant([cfg, cfg])
    for _ in range(300):
        for k in (0, 1):
            p.apply_command(k, "torque", 0.0)  # falls under gravity
        p.advance()
    q, v, _ = p.measure()
    assert v[0] != p.qdot[0] and v[0] == pytest.approx(p.qdot[0], abs=0.05 * abs(p.qdot[0]))
    assert abs(q[0] - p.q[0]) <= 0.5 * p.drives[0].position_step + 1e-15
    with pytest.raises(SimulatorError, match=r"2 w h <= 1 .*raise simulation.substeps"):
        _plant([DriveConfig(velocity_bandwidth_rad_s=3000.0), DriveConfig()], substeps=1)


def test_ideal_drives_report_the_exact_state_and_profiles_name_fields():
    p = _plant([DriveConfig(), DriveConfig()])
    assert p.measure() == (p.q.tolist(), p.qdot.tolist(), p.current.tolist())
    names = {f for f in DriveConfig.__dataclass_fields__}
    for prof in PROFILES.values():
        assert set(prof) <= names
        DriveConfig(**prof)  # valid values
