"""The sampled-data loops of one joint, analysed exactly (``docs/DESIGN.md`` section 3,
"Sampled-data limit"): pure functions, no I/O.

The law is continuous-time; the agent computes it once per period ``Tc`` from sampled
measurements and the drive holds the command (zero-order hold). Linearised about the reference
with the adaptive terms frozen (their feedforward cancels the reference's part), one joint is
a small linear system, and the sampled closed loop is stable exactly when every eigenvalue of
its transition matrix lies inside the unit circle.

Voltage mode (Eq. 31) on the armature (9c): the states are ``x = [e, e', di]`` (position and
velocity errors, armature current about its feedforward) and::

    d e''  = h di - B_v e'                    (joint side, d = d_kk)
    L di'  = u - R di - B e'                  (9c)
    u      = -h^ s - K_v (di - di_d),  di_d = -(K s + d^ Lambda e') / h^,  s = e' + Lambda e

The electrical loop alone gives the pole ``a - (1 - a) K_v / R`` with ``a = exp(-R Tc / L)``:
unstable once ``K_v`` is too *large* for the period. But the armature current is also the
mechanical loop's actuator: with ``(R + K_v) / L`` too *small* against the velocity loop
``K / d + Lambda`` the current lags the torque the law asks for, and the ``-h^ s`` coupling of
Eq. 31 then drives the pair unstable. ``K_v Tc / L`` sees only the first side; the eigenvalues
of the sampled loop see both.
"""

from __future__ import annotations

import math

import numpy as np


def expm(A: np.ndarray) -> np.ndarray:
    """The matrix exponential of a small dense matrix (scaling and squaring of a Taylor
    series: exact to rounding for the 3 x 3 and 4 x 4 matrices used here)."""
    norm = float(np.max(np.sum(np.abs(A), axis=1))) if A.size else 0.0
    s = max(0, int(math.ceil(math.log2(norm / 0.25))) if norm > 0.25 else 0)
    X = A / (2.0 ** s)
    term = np.eye(A.shape[0])
    out = term.copy()
    for k in range(1, 20):
        term = term @ X / k
        out = out + term
    for _ in range(s):
        out = out @ out
    return out


def zoh(A: np.ndarray, b: np.ndarray, T: float) -> tuple[np.ndarray, np.ndarray]:
    """The exact discretisation of ``x' = A x + b u`` with ``u`` held over ``T``:
    ``x+ = Ad x + bd u``."""
    n = A.shape[0]
    aug = np.zeros((n + 1, n + 1))
    aug[:n, :n] = A * T
    aug[:n, n] = b * T
    E = expm(aug)
    return E[:n, :n], E[:n, n]


def voltage_loop_radius(*, d: float, h: float, B: float, B_v: float, R: float, L: float,
                        K: float, Lambda: float, K_v: float, Tc: float, d_hat: float,
                        Q_u: float = 0.0, Q_Delta: float = 0.0, phi2: float = 1.0) -> float:
    """The spectral radius of one joint's sampled voltage-mode loop (module docstring):
    < 1 stable, >= 1 unstable.

    The state is ``[e, e', di]`` and the two adaptive integrators that act within a period's
    reach: the armature feedforward ``w^_u.phi`` (Eq. 32: ``-Q_u |phi|^2 z``) and the residual
    ``Delta^`` (Eq. 18: ``-Q_Delta |phi|^2 s``), with ``|phi|^2 = phi2`` (``beta`` at the ends
    of the Chebyshev basis, its largest). The inertia and Coriolis weights multiply the
    reference's ``v'``, ``v`` and are left frozen at ``d_hat``.

    Parameters
    ----------
    d : float
        The joint's inertia ``d_kk`` [kg m^2] (rotor included).
    h, B : float
        Joint-side torque and back-EMF constants ``N K_t``, ``N K_b``.
    B_v, R, L : float
        Viscous friction, armature resistance and inductance.
    K, Lambda, K_v, Q_u, Q_Delta : float
        The law's gains.
    Tc : float
        Control period [s].
    d_hat : float
        The law's estimate of ``d_kk``.
    """
    A = np.array([[0.0, 1.0, 0.0],
                  [0.0, -B_v / d, h / d],
                  [0.0, -B / L, -R / L]])
    b = np.array([0.0, 0.0, 1.0 / L])
    Ad, bd = zoh(A, b, Tc)
    one = np.eye(5)
    s = Lambda * one[0] + one[1]
    i_d = (one[4] - K * s - d_hat * Lambda * one[1]) / h      # Eq. 15, 24 (deviations)
    z = one[2] - i_d
    u = one[3] - h * s - K_v * z                               # Eq. 31
    P = np.zeros((5, 5))
    P[:3, :3] = Ad
    P[:3, :] += np.outer(bd, u)
    P[3] = one[3] - Tc * Q_u * phi2 * z                        # Eq. 32, forward Euler
    P[4] = one[4] - Tc * Q_Delta * phi2 * s                    # Eq. 18
    return float(np.max(np.abs(np.linalg.eigvals(P))))


def coupled_loop_radius(M: np.ndarray, K: np.ndarray, Lambda: np.ndarray, Tc: float,
                        late: int = 0) -> float:
    """The spectral radius of every joint's sampled torque-mode loop at once, coupled through
    the inertia matrix ``M`` (one configuration): linearised with ``d^ = d_kk`` and the
    adaptive terms frozen, the errors obey ``M e'' = u`` with ``u = -(K + Lambda d_kk) e' -
    K Lambda e`` (Eq. 15) held over ``Tc``. ``late``: every command is applied that many
    periods late (computed from an older state, as when the commands of a real-time bus are
    held). Below 1: stable. The loader's figure ``Tc rho(M^-1 K_eff) < 2`` is the first-order
    approximation of the loop with ``late = 0``."""
    n = len(K)
    A = np.zeros((3 * n, 3 * n))  # [e, e', u] with u held: the exact ZOH of the whole loop
    A[:n, n:2 * n] = np.eye(n)
    A[n:2 * n, 2 * n:] = np.linalg.inv(M)
    E = expm(A * Tc)
    Ad, Bd = E[:2 * n, :2 * n], E[:2 * n, 2 * n:]
    F = np.hstack([np.diag(K * Lambda), np.diag(K + Lambda * np.diag(M))])
    m = 2 * n  # the state now and the ``late`` states before it: x+ = Ad x - Bd F x_(k-late)
    P = np.zeros(((late + 1) * m, (late + 1) * m))
    P[:m, :m] = Ad
    P[:m, late * m:] -= Bd @ F
    for i in range(late):
        P[(i + 1) * m:(i + 2) * m, i * m:(i + 1) * m] = np.eye(m)
    return float(np.max(np.abs(np.linalg.eigvals(P))))


def current_loop_margin(*, R: float, L: float, K_v: float, K: float, Lambda: float,
                        d_min: float) -> float:
    """The ratio of the armature's closed current loop ``(R + K_v) / L`` (Eq. 31 with
    ``u = -K_v z`` on (9c)) to the velocity loop ``K / d_min + Lambda``: the lower side of
    voltage mode. Below 1 the current lags the torque the law asks for, the product ``v' s``
    of Eq. 18 is biased and ``d^`` drifts until the loop is lost (the paper's arm at Tc =
    0.25 ms: K_v = 10, ratio 0.40, lost). Just above 1 it depends on the adaptation: the same
    arm at K_v = 30 (1.14) lost, at 35 (1.33) tracks; the tuned biped tracks at 1.01."""
    return (R + K_v) / L / (K / d_min + Lambda)


VOLTAGE_MARGIN = 1.0
"""The current loop must be at least as fast as the velocity loop (apac tune keeps 2)."""


def inertia_range(model, references, duration_s: float, samples: int = 41) -> tuple:
    """Each joint's smallest and largest ``d_kk`` (rotor included, Pinocchio's CRBA) over
    ``samples`` configurations of the reference, evenly spaced in ``[0, duration_s]``:
    two arrays."""
    data = model.create_data()
    diag = []
    for t in np.linspace(0.0, duration_s, samples):
        q = np.array([r.sample(float(t))[0] for r in references])
        diag.append(np.diag(model.mass_matrix(data, q)))
    return np.min(diag, axis=0), np.max(diag, axis=0)


STEP_STIFFNESS = 2.0
"""``h w <= 2`` for the stiffest joint-side rate ``w`` at the plant step (RK4 is stable to
2.78 on the real axis), and for the current servo of a drive with sensing or a bus voltage."""


def needed_substeps(cfg, model) -> tuple[int, str, int]:
    """The fewest plant substeps a period ``Tc`` needs, what binds, and the fewest without
    which the plant cannot run at all (the PLL's bound: an explicit count below it is refused;
    the others are accuracy, which an explicit count may trade). ``simulation.substeps =
    "auto"`` takes the first; ``apac campaign`` raises a config's count to it. The plant step
    ``h = Tc / S`` must keep, for every joint:

    - the drive's velocity PLL stable: ``2 w_v h <= 1`` (the simulator refuses otherwise);
    - the current servo resolved where its bus voltage bounds it (the bound is taken once a
      half step): ``omega_c h <= 2``;
    - the link step inside RK4's region on the stiffest joint-side rate: the viscous
      ``B_v / d_min`` and, for an H-bridge (voltage drive, or a servo at its bus voltage),
      the back-EMF damping ``h_k B_k / (R_k d_min)`` (the electrical half steps freeze
      ``q'``): ``w h <= 2``. The Coulomb term's slope ``B_c / v_eps`` is left out: it holds
      only within ``|q'| < v_eps``, where an overshoot stays bounded by the smoothing band.
    """
    Tc = cfg.control_period_s
    d_min, _ = inertia_range(model, [j.make_reference() for j in cfg.joints], cfg.duration_s)
    need, why, hard = 1, "one step a period suffices", 1
    for k, j in enumerate(cfg.joints):
        a, dr = j.actuator, j.drive
        pll = math.ceil(2.0 * dr.velocity_bandwidth_rad_s * Tc - 1e-12)
        hard = max(hard, pll)
        rates = {"PLL 2 w_v h <= 1": 2.0 * dr.velocity_bandwidth_rad_s}
        bridge = dr.kind == "voltage" or dr.bus_voltage_v > 0.0
        if dr.kind != "voltage" and dr.bus_voltage_v > 0.0:
            rates["current servo omega_c h <= 2"] = 2.0 * math.pi * dr.current_bandwidth_hz / 2.0
        stiff = (a.viscous_friction + (a.joint_torque_constant * a.joint_back_emf_constant
                                       / a.resistance if bridge else 0.0)) / float(d_min[k])
        rates["link step w h <= 2 (viscous, back-EMF)"] = stiff / STEP_STIFFNESS
        for name, rate in rates.items():
            n = math.ceil(rate * Tc - 1e-12)
            if n > need:
                need, why = n, f"joint {j.name}: {name}"
    return need, why, hard
