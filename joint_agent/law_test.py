"""The law of one joint on a scalar plant (no Pinocchio): convergence, modes, state."""

import math

import numpy as np
import pytest

from joint_agent.law import (
    APACGains,
    APACJointController,
    ControllerError,
    PDGains,
    PDJointController,
)
from joint_agent.trajectory import CosineReference

TC = 0.00025


def simulate_joint(ctrl, duration=3.0, h_true=1.0, electrical=False, substeps=4):
    """One joint ``d q'' + c q' + g sin q + b q' = h i``: torque, current servo or armature
    ``L i' + R i + B q' = u``. Returns the position errors of every cycle."""
    d, g, b = 0.2, 2.0, 0.3
    L, R, B = 0.025, 1.0, 1.0
    ref = CosineReference(math.radians(40), 1.0)
    q = qd = i = 0.0
    errs = []
    h = TC / substeps
    for c in range(int(duration / TC)):
        t = c * TC
        r = ref.sample(t)
        errs.append(q - r[0])
        u = ctrl.command(t, q, qd, *r, current=i)
        for _ in range(substeps):
            if ctrl.mode == "voltage":
                i += h * (u - R * i - B * qd) / L
            elif ctrl.mode == "current":
                i = u
            else:
                i = u / h_true
            qdd = (h_true * i - g * math.sin(q) - b * qd) / d
            qd += h * qdd
            q += h * qd
        if not math.isfinite(q) or abs(q) > 100:
            errs.append(math.inf)
            break
    return np.array(errs)


def rms_second_half(e):
    return float(np.sqrt(np.mean(e[len(e) // 2:] ** 2)))


GAINS = APACGains(horizon_s=3.0)


def test_torque_mode_beats_pd_by_far():
    apac = simulate_joint(APACJointController(GAINS, "torque", TC))
    pd = simulate_joint(PDJointController(PDGains(), "torque", TC))
    assert rms_second_half(apac) < 2e-4
    assert rms_second_half(pd) > 10 * rms_second_half(apac)


def test_current_mode_with_half_torque_constant():
    ctrl = APACJointController(GAINS, "current", TC, torque_constant_initial=0.5)
    e = simulate_joint(ctrl, h_true=1.0)
    assert rms_second_half(e) < 2e-4
    assert GAINS.h_min <= ctrl.torque_constant_estimate <= GAINS.h_max


def test_torque_constant_projection_holds():
    g = APACGains(horizon_s=3.0, Q_h=1e6, h_min=0.4, h_max=0.6)
    ctrl = APACJointController(g, "current", TC, torque_constant_initial=0.5)
    seen = []
    ref = CosineReference(1.0)
    for c in range(400):
        ctrl.command(c * TC, 0.3, -2.0, *ref.sample(c * TC))
        seen.append(ctrl.torque_constant_estimate)
    assert min(seen) >= 0.4 and max(seen) <= 0.6
    assert max(seen) == 0.6 or min(seen) == 0.4  # the projection was active


def test_eq32_printed_sign_diverges_derived_sign_converges():
    derived = APACJointController(GAINS, "voltage", TC, torque_constant=1.0)
    printed = APACJointController(
        APACGains(horizon_s=3.0, eq32_sign="printed"), "voltage", TC, torque_constant=1.0)
    e_ok = simulate_joint(derived, electrical=True)
    e_bad = simulate_joint(printed, electrical=True)
    assert rms_second_half(e_ok) < 5e-4
    assert not np.all(np.isfinite(e_bad)) or rms_second_half(e_bad) > 100 * rms_second_half(e_ok)
    # the printed sign makes the voltage weights grow without bound
    assert (not np.all(np.isfinite(printed.voltage_weights))
            or np.max(np.abs(printed.voltage_weights)) > 10 * np.max(
                np.abs(derived.voltage_weights)))


def test_export_restore_is_exact():
    a = APACJointController(GAINS, "current", TC, torque_constant_initial=0.5)
    ref = CosineReference(0.5)
    for c in range(500):
        a.command(c * TC, 0.01 * math.sin(c), 0.1 * math.cos(c), *ref.sample(c * TC))
    state = a.export_state()
    b = APACJointController(GAINS, "current", TC, torque_constant_initial=0.5)
    b.restore_state(state)
    assert b.export_state() == state
    for c in range(500, 600):
        args = (c * TC, 0.02, 0.1, *ref.sample(c * TC))
        assert a.command(*args) == b.command(*args)  # bit for bit


def test_restore_rejects_bad_state():
    a = APACJointController(GAINS, "torque", TC)
    s = a.export_state()
    with pytest.raises(ControllerError, match="mode"):
        APACJointController(GAINS, "current", TC, torque_constant_initial=1).restore_state(s)
    bad = dict(s, weights_D=[math.nan] * 15)
    with pytest.raises(ControllerError, match="weights_D"):
        a.restore_state(bad)


def test_boundary_layer_and_robust_modification_keep_weights_bounded():
    g = APACGains(horizon_s=3.0, boundary_layer=0.05, sigma=0.5, weight_bound=50.0)
    ctrl = APACJointController(g, "torque", TC)
    e = simulate_joint(ctrl)
    assert rms_second_half(e) < 1e-3
    assert np.max(np.abs(ctrl.weights)) <= 50.0


def test_bad_gains_give_one_line_errors():
    with pytest.raises(ControllerError, match=r"^K = -1: must be > 0$"):
        APACGains(K=-1)
    with pytest.raises(ControllerError, match="mode"):
        APACJointController(GAINS, "speed", TC)
    with pytest.raises(ControllerError, match="torque_constant_initial"):
        APACJointController(GAINS, "current", TC)
