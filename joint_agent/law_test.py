"""The law of one joint on a scalar plant (no Pinocchio): convergence, modes, state."""

import math

import numpy as np
import pytest

from joint_agent.basis import TimeBasis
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
    with pytest.raises(ControllerError, match=r"^K = -1: must be a number > 0$"):
        APACGains(K=-1)
    with pytest.raises(ControllerError, match="mode"):
        APACJointController(GAINS, "speed", TC)
    with pytest.raises(ControllerError, match="torque_constant_initial"):
        APACJointController(GAINS, "current", TC)


# -- the command against a hand computation of Eq. 15, 24, 31 (no simulation) ------------------

# a measured state and a desired state with e = 0.01 rad, e' = 0.15 rad/s: with Lambda = 75,
# s = e' + Lambda e = 0.15 + 0.75 = 0.9
HAND = {"q": 0.51, "qdot": 0.25, "q_d": 0.5, "qdot_d": 0.1, "qddot_d": -2.0}
HAND_GAINS = APACGains(Lambda=75.0, K=100.0, K_v=50.0, horizon_s=3.0, beta=5)


def hand_command(ctrl, t=0.0, current=None):
    h = HAND
    return ctrl.command(t, h["q"], h["qdot"], h["q_d"], h["qdot_d"], h["qddot_d"],
                        current=current)


def test_first_torque_command_is_minus_K_s():
    """Zero weights and Gamma^ = 0 at the start: Eq. 15 reduces to ``tau = -K s`` =
    -100 * 0.9 = -90 N m (and the PD baseline gives the same)."""
    ctrl = APACJointController(HAND_GAINS, "torque", TC)
    assert hand_command(ctrl) == pytest.approx(-90.0, abs=1e-12)
    assert ctrl.last_sliding_variable == pytest.approx(0.9, abs=1e-12)
    pd = PDJointController(PDGains(K=100.0, Lambda=75.0), "torque", TC)
    assert hand_command(pd) == pytest.approx(-90.0, abs=1e-12)


def test_first_current_command_divides_minus_K_s_by_the_estimate():
    """Current mode (Eq. 24), h^(0) = 0.5 N m/A: ``i_d = -K s / h^`` = -90 / 0.5 = -180 A."""
    ctrl = APACJointController(HAND_GAINS, "current", TC, torque_constant_initial=0.5)
    assert hand_command(ctrl) == pytest.approx(-180.0, abs=1e-12)


def test_first_voltage_command_is_eq31_with_the_K_s_current():
    """Voltage mode (Eq. 31) with a known h = 2 N m/A and zero voltage weights:
    ``i_d = -K s / h`` = -45 A; with i = 1 A, ``z = i - i_d`` = 46 A and
    ``u = -h s - K_v z`` = -1.8 - 50 * 46 = -2301.8 V."""
    ctrl = APACJointController(HAND_GAINS, "voltage", TC, torque_constant=2.0)
    assert hand_command(ctrl, current=1.0) == pytest.approx(-2301.8, abs=1e-9)
    assert ctrl.last_desired_torque == pytest.approx(-90.0, abs=1e-12)


def test_torque_command_is_eq15_with_weights_and_sliding_gain():
    """Eq. 15 in full, ``tau = d^ v' + c^ v + Delta^ - K s - Gamma^ sgn(s)`` with restored
    weights and Gamma^ = 3, the basis computed here with numpy's Chebyshev series at
    ``x = 2 t / T_h - 1`` (t = 0.9 s, T_h = 3 s: x = -0.4)."""
    g = HAND_GAINS
    ctrl = APACJointController(g, "torque", TC)
    wD = [0.2, -0.1, 0.05, 0.0, 0.01]
    wC = [1.0, 0.5, 0.0, -0.25, 0.0]
    wDelta = [3.0, 0.0, -1.0, 0.0, 0.5]
    state = ctrl.export_state()
    state.update(weights_D=wD, weights_C=wC, weights_Delta=wDelta, sliding_gain=3.0)
    ctrl.restore_state(state)
    t = 0.9
    x = 2.0 * t / g.horizon_s - 1.0
    d_hat, c_hat, delta_hat = (np.polynomial.chebyshev.chebval(x, w) for w in (wD, wC, wDelta))
    e, e_dot = HAND["q"] - HAND["q_d"], HAND["qdot"] - HAND["qdot_d"]
    s = e_dot + g.Lambda * e
    v = HAND["qdot_d"] - g.Lambda * e
    v_dot = HAND["qddot_d"] - g.Lambda * e_dot
    expected = d_hat * v_dot + c_hat * v + delta_hat - g.K * s - 3.0 * 1.0
    assert s > 0 and v == pytest.approx(-0.65) and v_dot == pytest.approx(-13.25)
    assert hand_command(ctrl, t=t) == pytest.approx(expected, rel=1e-12)
    # the same state with e and e' of the other sign: s < 0, sgn(s) = -1
    ctrl.restore_state(state)
    mirrored = ctrl.command(t, 0.49, -0.05, 0.5, 0.1, -2.0)
    e, e_dot = -0.01, -0.15
    s, v, v_dot = e_dot + g.Lambda * e, 0.1 - g.Lambda * e, -2.0 - g.Lambda * e_dot
    assert s < 0
    assert mirrored == pytest.approx(d_hat * v_dot + c_hat * v + delta_hat - g.K * s + 3.0,
                                     rel=1e-12)


def test_first_adaptation_step_is_forward_euler_of_eq18():
    """After the first command: ``Gamma^ = Tc |s| / rho``, ``w^_D = -Tc Q_D phi v' s``,
    ``w^_C = -Tc Q_C phi v s``, ``w^_Delta = -Tc Q_Delta phi s`` (phi at t = 0: x = -1,
    T_j(-1) = (-1)^j)."""
    g = HAND_GAINS
    ctrl = APACJointController(g, "torque", TC)
    hand_command(ctrl)
    s, v, v_dot = 0.9, -0.65, -13.25
    phi = np.array([(-1.0) ** j for j in range(g.beta)])
    assert ctrl.sliding_gain == pytest.approx(TC * s / g.rho, rel=1e-12)
    assert ctrl.weights[0] == pytest.approx(-TC * g.Q_D * v_dot * s * phi, rel=1e-12)
    assert ctrl.weights[1] == pytest.approx(-TC * g.Q_C * v * s * phi, rel=1e-12)
    assert ctrl.weights[2] == pytest.approx(-TC * g.Q_Delta * s * phi, rel=1e-12)


# -- opt-in robustness options ----------------------------------------------------
def _noisy_run(gains, steps=4000, limit=None, mode="torque", seed=3, vel_noise=5.0):
    from joint_agent.law import APACJointController

    rng = np.random.default_rng(seed)
    law = APACJointController(gains, mode, 0.001, torque_constant_initial=0.5,
                              command_limit=limit)
    out = []
    for k in range(steps):
        t = k * 0.001
        out.append(law.command(t, 0.01 * rng.standard_normal(),
                               vel_noise * rng.standard_normal(),
                               0.0, 0.0, 0.0))
    return law, out


def test_d_hat_projection_keeps_the_inertia_estimate_in_its_interval():
    from joint_agent.law import APACGains

    free, _ = _noisy_run(APACGains(Q_D=50.0, horizon_s=4.0))
    d_free = [float(free.weights[0] @ free.basis(t)) for t in np.linspace(0, 3.9, 40)]
    proj, _ = _noisy_run(APACGains(Q_D=50.0, horizon_s=4.0, d_hat_min=0.05, d_hat_max=0.5))
    d = float(proj.weights[0] @ proj.basis(3.999))
    assert min(d_free) < 0.05 or max(d_free) > 0.5  # noise alone drives it out
    assert 0.05 - 1e-12 <= d <= 0.5 + 1e-12


def _d_hat_trajectory(gains, steps=4000, seed=3, vel_noise=0.01):
    """d^ = w^_D.phi(t) after each cycle of a noisy open loop (as :func:`_noisy_run`)."""
    from joint_agent.law import APACJointController

    rng = np.random.default_rng(seed)
    law = APACJointController(gains, "torque", 0.001, torque_constant_initial=0.5)
    d = []
    for k in range(steps):
        t = k * 0.001
        law.command(t, 0.01 * rng.standard_normal(), vel_noise * rng.standard_normal(),
                    0.0, 0.0, 0.0)
        d.append(float(law.weights[0] @ law.basis(t)))
    return np.array(d)


def test_d_hat_min_alone_bounds_the_estimate_below_only():
    """``d_hat_max = 0`` is off: with only ``d_hat_min`` set, d^ never goes below it and
    otherwise follows its adaptation (far above it, exactly as with an upper bound that never
    binds)."""
    from joint_agent.law import APACGains

    free = _d_hat_trajectory(APACGains(Q_D=10.0, horizon_s=4.0))
    low = _d_hat_trajectory(APACGains(Q_D=10.0, horizon_s=4.0, d_hat_min=0.1))
    wide = _d_hat_trajectory(APACGains(Q_D=10.0, horizon_s=4.0, d_hat_min=0.1, d_hat_max=1e6))
    assert free.min() < 0.0 and free.max() > 1.0  # the noise drives it below and far above
    assert low.min() >= 0.1 - 1e-12
    assert low.max() > 1.0 and np.mean(low > 0.2) > 0.5  # not pinned at the bound
    np.testing.assert_array_equal(low, wide)


def test_adaptation_freezes_at_the_command_limit():
    from joint_agent.law import APACGains

    law, out = _noisy_run(APACGains(horizon_s=4.0, freeze_on_saturation=True), limit=5.0)
    assert law.frozen_cycles == sum(abs(u) >= 5.0 for u in out) > 0
    ref, _ = _noisy_run(APACGains(horizon_s=4.0), limit=5.0)  # the option off: limit unused
    assert ref.frozen_cycles == 0


def test_h_leak_pulls_the_torque_constant_estimate_back():
    from joint_agent.law import APACGains

    # noise alone (q' noise 0.5 rad/s rms) drives h^ from 0.5 to 58; a leak of 5/s holds it
    # to 11 (a bounded drift, not a cure: the noise must also be kept out of s)
    drift, _ = _noisy_run(APACGains(horizon_s=4.0), mode="current", vel_noise=0.5)
    leak, _ = _noisy_run(APACGains(horizon_s=4.0, h_leak=5.0), mode="current", vel_noise=0.5)
    assert drift.torque_constant_estimate > 50.0
    assert 1.0 < leak.torque_constant_estimate < 20.0


def test_noise_boundary_layer_rule():
    from joint_agent.law import noise_boundary_layer

    step = 2 * math.pi / (8192 * 10)
    assert noise_boundary_layer(40.0, step, 1000.0) == pytest.approx((2000.0 + 20.0) * step)
    assert noise_boundary_layer(40.0, 0.0, 1000.0) == 0.0


def test_set_gains_swaps_K_and_Lambda_and_keeps_the_adaptive_state():
    """s = 0.9 at the hand state with Lambda = 75; K = 200 doubles the first command
    (-180 N m); Lambda = 50 gives s = e' + 50 e, so -K s changes accordingly."""
    ctrl = APACJointController(HAND_GAINS, "torque", TC)
    fresh = APACJointController(HAND_GAINS, "torque", TC)
    assert ctrl.set_gains(K=200.0).K == 200.0
    assert ctrl.gains.Lambda == 75.0 and ctrl.gains.Q_D == HAND_GAINS.Q_D
    assert hand_command(ctrl) == pytest.approx(-180.0, abs=1e-12)
    hand_command(fresh)
    assert np.array_equal(ctrl.weights, fresh.weights)  # K is not in Eq. 18: same step
    ctrl.set_gains(Lambda=50.0)
    h = HAND
    s = (h["qdot"] - h["qdot_d"]) + 50.0 * (h["q"] - h["q_d"])
    hand_command(ctrl)
    assert ctrl.last_sliding_variable == pytest.approx(s, abs=1e-12)
    with pytest.raises(ControllerError, match="K = -1.0: must be a number > 0"):
        ctrl.set_gains(K=-1.0)
    with pytest.raises(ControllerError, match="rho: not a live gain"):
        ctrl.set_gains(rho=2.0)
    assert ctrl.gains.K == 200.0 and ctrl.gains.Lambda == 50.0  # a refused change keeps them


# -- the law equals its plain numpy arithmetic (precomputed basis rows, buffers) -----------

def sequential_dot(a, b):
    """``sum_j a_j b_j`` (rows of ``a``) as the kernel sums: left to right, in Python floats."""
    rows = np.atleast_2d(a).tolist()
    out = []
    for row in rows:
        acc = 0.0
        for x, y in zip(row, b.tolist()):
            acc += x * y
        out.append(acc)
    return np.array(out) if np.ndim(a) == 2 else out[0]


class ReferenceAPAC(APACJointController):
    """The law in plain numpy: ``command`` written out (a fresh basis vector
    per call, ``W @ phi``, a new rates array and ``np.multiply.outer``), numpy's products
    (``blas=True``: the BLAS's order of summation) or the sequential sums of the compiled
    kernel (``blas=False``: then the kernel must equal it to the bit)."""

    def __init__(self, *args, blas=False, **kwargs):
        super().__init__(*args, **kwargs)
        self._dot = (lambda a, b: a @ b) if blas else sequential_dot
        g = self.gains
        self._direct_basis = TimeBasis(g.beta, g.horizon_s, g.basis_period_s, g.basis_kind)

    def command(self, t: float, q: float, qdot: float, q_d: float, qdot_d: float,
                qddot_d: float, current: float | None = None, adapt: bool = True) -> float:
        """The command in plain numpy."""
        g = self.gains
        Tc = self.control_period_s
        e = q - q_d
        e_dot = qdot - qdot_d
        s = e_dot + g.Lambda * e  # sliding variable s = e' + Lambda e          (Eq. 15)
        v = qdot_d - g.Lambda * e  # reference velocity v = q_d' - Lambda e
        v_dot = qddot_d - g.Lambda * e_dot
        phi = self._direct_basis(t)
        W = self._W  # rows: w^_D, w^_C, w^_Delta, w^_u
        d_hat, c_hat, delta_hat, u_hat = self._dot(W, phi).tolist()  # d^, c^, Delta^, w^_u.phi
        switching = self._switching(s)
        tau_d = (d_hat * v_dot + c_hat * v + delta_hat - g.K * s
                 - self.sliding_gain * switching)  # desired torque                 (Eq. 15)

        if self.mode == "torque":
            out, u_rate = tau_d, 0.0
            adapt = self._adapts_at(out, adapt)
        else:
            out, u_rate, adapt = self._electrical_command(s, tau_d, u_hat, current, adapt)

        self.last_sliding_variable = s
        self.last_desired_torque = tau_d
        if not adapt:
            return float(out)
        self._adapt_weights(phi, s, v, v_dot, u_rate)
        self.sliding_gain += Tc * abs(s) / g.rho  # Gamma^' = |s| / rho         (Eq. 18)
        return float(out)

    def _switching(self, s: float) -> float:
        """The switching term: sat(s / b) (Remark 5) or sgn(s) (Eq. 16)."""
        g = self.gains
        if g.boundary_layer > 0.0:
            r = s / g.boundary_layer
            return 1.0 if r > 1.0 else (-1.0 if r < -1.0 else r)
        return 1.0 if s > 0.0 else (-1.0 if s < 0.0 else 0.0)

    def _adapts_at(self, out: float, adapt: bool) -> bool:
        """Whether the law adapts at the command ``out``: not where it saturates (the freeze)."""
        if self._freeze_limit is not None and adapt and abs(out) >= self._freeze_limit:
            adapt = False  # the command saturates: the loop is open, do not wind up
            self.frozen_cycles += 1
        return adapt

    def _electrical_command(self, s: float, tau_d: float, u_hat: float,
                            current: float | None, adapt: bool) -> tuple[float, float, bool]:
        """The current (Eq. 24) or armature voltage (Eq. 31) for the desired torque, with the
        step of h^ (Eq. 25); returns the command, the rate of w^_u and whether the law adapts."""
        g = self.gains
        sg = self._step_gains
        u_rate = 0.0
        h_hat = self.torque_constant_estimate
        i_d = tau_d / h_hat  # desired current                                 (Eq. 24)
        if self.mode == "current":
            out = i_d
            h_rate_current = i_d  # Eq. 25
        else:
            if current is None:
                raise ControllerError("current: voltage mode needs the measured current")
            z = current - i_d
            out = u_hat - h_hat * s - g.K_v * z  # armature voltage               (Eq. 31)
            # Eq. 32 with the sign derived from Eq. 35: w^_u' = -Q_u phi (i - i_d)
            u_rate = self._eq32 * sg[3] * z
            h_rate_current = current  # Eq. 25 with the measured current (module doc)
        adapt = self._adapts_at(out, adapt)
        if not self.torque_constant_known and adapt:
            self._adapt_torque_constant(h_hat, h_rate_current, s)
        return out, u_rate, adapt

    def _adapt_torque_constant(self, h_hat: float, h_rate_current: float, s: float) -> None:
        """One step of the torque constant's estimate h^ (Eq. 25), with leakage and projection."""
        g = self.gains
        Tc = self.control_period_s
        h_new = h_hat + Tc * g.Q_h * h_rate_current * s  # Eq. 25
        if g.h_leak > 0.0:  # leakage toward h^(0): no drift under noise
            h_new -= Tc * g.h_leak * (h_hat - self._h0)
        # projection onto [h_min, h_max] keeps the division of Eq. 24 safe
        self.torque_constant_estimate = min(max(h_new, g.h_min), g.h_max)

    def _adapt_weights(self, phi: np.ndarray, s: float, v: float, v_dot: float,
                       u_rate: float) -> None:
        """One step of the weights (Eq. 18 and Eq. 32) with the leakage and projections of
        Remark 5."""
        g = self.gains
        sg = self._step_gains
        W = self._W
        # Eq. 18: w^_D' = -Q_D phi v' s, w^_C' = -Q_C phi v s, w^_Delta' = -Q_Delta phi s
        rates = np.array([-sg[0] * v_dot * s, -sg[1] * v * s, -sg[2] * s, u_rate])
        if g.sigma > 0:  # sigma-modification (Remark 5): w' = ... - sigma w
            W *= self._leak
            self.sliding_gain *= self._leak
        W += np.multiply.outer(rates, phi)
        if g.weight_bound > 0:  # projection onto [-bound, bound] (Remark 5)
            np.clip(W, -g.weight_bound, g.weight_bound, out=W)
        if g.d_hat_min > 0.0 or g.d_hat_max > 0.0:  # projection of w^_D: d_min <= w.phi <= d_max
            d_new = float(self._dot(W[0], phi))
            bound = (g.d_hat_min if d_new < g.d_hat_min else
                     g.d_hat_max if 0.0 < g.d_hat_max < d_new else d_new)
            if bound != d_new:
                W[0] += ((bound - d_new) / float(self._dot(phi, phi))) * phi


EQUALITY_CASES = {
    "plain": {},
    "boundary_layer": {"boundary_layer": 0.01},
    "sigma_bound": {"sigma": 0.5, "weight_bound": 2.0},
    "d_hat_projection": {"d_hat_min": 0.05, "d_hat_max": 0.4, "h_leak": 0.2},
    "periodic": {"basis_period_s": 1.0},
    "fourier": {"basis_period_s": 1.0, "basis_kind": "fourier"},
}


def closed_loop(mode, case, blas, n=12_000):
    """12,000 cycles (3 s) of a closed loop with measurement noise, cycles without adaptation
    (a drive fault) and the saturation freeze, run by the compiled law and by the reference
    (``ReferenceAPAC(blas=...)``) on the same measurements; returns both controllers and the
    pairs of commands."""
    gains = APACGains(horizon_s=3.0, freeze_on_saturation=True, **EQUALITY_CASES[case])
    kw = {"torque_constant_initial": 0.5} if mode != "torque" else {}
    new = APACJointController(gains, mode, TC, command_limit=25.0, **kw)
    ref = ReferenceAPAC(gains, mode, TC, command_limit=25.0, blas=blas, **kw)
    rng = np.random.default_rng(14)
    traj = CosineReference(math.radians(40), 1.0)
    q = qd = i = 0.0
    pairs = []
    for c in range(n):
        t = c * TC
        r = traj.sample(t)
        adapt = c % 997 > 3  # a few cycles without adaptation, as under a drive fault
        noise = rng.normal(0.0, 1e-4, 3)
        args = (t, q + noise[0], qd + noise[1], *r)
        u = new.command(*args, current=i + noise[2], adapt=adapt)
        pairs.append((u, ref.command(*args, current=i + noise[2], adapt=adapt)))
        if mode == "voltage":  # L i' = u - R i - B q' (L = 0.025, R = B = 1), h = 1
            i += TC * (u - i - qd) / 0.025
        else:
            i = u  # current servo (torque mode: h = 1)
        qd += TC * (i - 2.0 * math.sin(q) - 0.3 * qd) / 0.2
        q += TC * qd
    assert math.isfinite(q) and np.all(np.isfinite(new._W))
    return new, ref, np.array(pairs)


@pytest.mark.parametrize("case", sorted(EQUALITY_CASES))
@pytest.mark.parametrize("mode", ["torque", "current", "voltage"])
def test_the_compiled_law_equals_the_law_with_sequential_sums_to_the_bit(mode, case):
    """Every command, every weight, Gamma^ and h^ of the compiled kernel equal to the bit to
    the plain numpy law with its products summed left to right."""
    new, ref, pairs = closed_loop(mode, case, blas=False)
    assert np.array_equal(pairs[:, 0], pairs[:, 1])
    assert np.array_equal(new._W, ref._W) and new.sliding_gain == ref.sliding_gain
    assert new.torque_constant_estimate == ref.torque_constant_estimate
    assert new.frozen_cycles == ref.frozen_cycles


@pytest.mark.parametrize("case", sorted(EQUALITY_CASES))
@pytest.mark.parametrize("mode", ["torque", "current", "voltage"])
def test_the_compiled_law_equals_the_numpy_law_within_1e_9(mode, case):
    """Against the numpy law itself (``W @ phi`` by the BLAS, summed in another order): the
    commands of the 12,000 cycles agree to 1e-9 relative (the rounding of a reordered sum,
    not amplified by the loop), and so do the weights at the end."""
    new, ref, pairs = closed_loop(mode, case, blas=True)
    scale = np.max(np.abs(pairs[:, 1]))
    assert np.max(np.abs(pairs[:, 0] - pairs[:, 1])) <= 1e-9 * scale
    assert np.allclose(new._W, ref._W, rtol=1e-9, atol=1e-9 * np.max(np.abs(ref._W)))
    assert new.sliding_gain == pytest.approx(ref.sliding_gain, rel=1e-9)
    assert new.torque_constant_estimate == pytest.approx(ref.torque_constant_estimate, rel=1e-9)
