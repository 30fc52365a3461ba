"""The compiled step of one joint's APAC law (numba): the arithmetic of
:meth:`joint_agent.law.APACJointController.command`, scalar by scalar.

Why compiled: for one joint the law is a handful of scalars and a 4 x beta weight matrix
(beta = 15); with numpy, each of its dozen array operations costs a dispatch larger than the
arithmetic (3.6 us a step on a 2-vCPU host), and a Python loop over 60 products is slower still. The
kernel does the whole step, products and adaptation, in one call (about 1 us).

Arithmetic: every scalar expression is the one written in ``law.py`` (same operations, same
order; numba does not reorder or fuse them without ``fastmath``, which is off). The four
products ``w^.phi`` are sequential sums ``((w_0 phi_0 + w_1 phi_1) + w_2 phi_2) + ...``: the
same bits on every machine, where numpy's ``W @ phi`` went to the BLAS, whose summation order
depends on the CPU's kernel. ``law_test.py`` checks the kernel to the bit against a Python
transcription of that arithmetic, and against the numpy law of before (relative 1e-9).

The kernel is I/O-free: it reads the gains from ``params`` and updates ``W`` and ``state`` in
place, at the indices ``joint_agent.kernel_layout`` defines.
"""

from __future__ import annotations

from typing import Any

import numba

from .kernel_layout import (  # noqa: F401 - the layout the kernel reads
    MODE_CODES,
    N_PARAMS,
    N_STATE,
    P_BOUNDARY,
    P_D_MAX,
    P_D_MIN,
    P_EQ32,
    P_FREEZE,
    P_FREEZE_LIMIT,
    P_H0,
    P_H_KNOWN,
    P_H_LEAK,
    P_H_MAX,
    P_H_MIN,
    P_K,
    P_K_V,
    P_LAMBDA,
    P_LEAK,
    P_MODE,
    P_Q_H,
    P_RHO,
    P_SIGMA,
    P_STEP_C,
    P_STEP_D,
    P_STEP_DELTA,
    P_STEP_U,
    P_TC,
    P_WEIGHT_BOUND,
    S_DESIRED_TORQUE,
    S_FROZEN,
    S_SLIDING_GAIN,
    S_SLIDING_VARIABLE,
    S_TORQUE_CONSTANT,
)

_f8 = numba.float64
_vector = numba.types.Array(_f8, 1, "C")
# phi typed read-only: a precomputed block's row is; a fresh basis vector passes as well
_SIGNATURE = _f8(numba.types.Array(_f8, 2, "C"), numba.types.Array(_f8, 1, "C", readonly=True),
                 _vector, _vector, _f8, _f8, _f8, _f8, _f8, _f8, numba.types.boolean)


# The step's parts, inlined by numba into ``apac_step`` and ``joint_agent.hot.hot_step`` (their
# IR, before LLVM): one function as before, with the same operations in the same order. The
# arrays are read flat, each from an offset (``W`` row-major, 4 rows of ``beta``; ``phi``;
# ``params``; ``state``): the usual cycle (``hot_step``) indexes the law's one vector and its
# prepared block where they lie, with no view or slice made per call (each costs the call some
# 25 ns). The parts that branch take scalars; only the weight loops take arrays (an array
# passed to an inlined part costs a reference count that LLVM does not always remove).
_part = numba.njit(cache=True, nogil=True, inline="always")


@_part
def _products(W, w0, beta, phi, f0):
    """``w^.phi`` for the four rows: sequential sums ``(w_0 phi_0 + w_1 phi_1) + ...``."""
    d_hat = 0.0  # d^_kk, c^_kk, Delta^_k, w^_u.phi
    c_hat = 0.0
    delta_hat = 0.0
    u_hat = 0.0
    for j in range(beta):
        p = phi[f0 + j]
        d_hat += W[w0 + j] * p
        c_hat += W[w0 + beta + j] * p
        delta_hat += W[w0 + 2 * beta + j] * p
        u_hat += W[w0 + 3 * beta + j] * p
    return d_hat, c_hat, delta_hat, u_hat


@_part
def _switching(s, b):
    """sat(s / b) (Remark 5) for a boundary layer ``b > 0``, else sgn(s) (Eq. 16)."""
    if b > 0.0:
        r = s / b
        return 1.0 if r > 1.0 else (-1.0 if r < -1.0 else r)
    return 1.0 if s > 0.0 else (-1.0 if s < 0.0 else 0.0)


@_part
def _drive_command(mode, tau_d, h_hat, u_hat, s, current, k_v, eq32_step_u_sign, step_u):
    """The command of the drive mode (0 torque, 1 current, 2 voltage) for the desired torque
    ``tau_d``; the rate of Eq. 32 (voltage mode; 0 otherwise); the current of Eq. 25."""
    if mode == 0.0:
        return tau_d, 0.0, 0.0
    i_d = tau_d / h_hat  # desired current                                              (Eq. 24)
    if mode == 1.0:
        return i_d, 0.0, i_d  # Eq. 25
    z = current - i_d
    out = u_hat - h_hat * s - k_v * z  # armature voltage                                (Eq. 31)
    # Eq. 32 with the sign derived from Eq. 35: w^_u' = -Q_u phi (i - i_d); Eq. 25 with the
    # measured current (law.py's doc)
    return out, eq32_step_u_sign * step_u * z, current


@_part
def _torque_constant_step(h_hat, h_rate_current, s, Tc, Q_h, h_leak, h0, h_min, h_max):
    """h^ after one step of Eq. 25 (with leakage toward h^(0)), projected onto
    [h_min, h_max]."""
    h_new = h_hat + Tc * Q_h * h_rate_current * s  # Eq. 25
    if h_leak > 0.0:  # leakage toward h^(0): no drift under noise
        h_new -= Tc * h_leak * (h_hat - h0)
    # projection onto [h_min, h_max] keeps the division of Eq. 24 safe (Python's
    # min(max(h, lo), hi), NaN included)
    if h_min > h_new:
        h_new = h_min
    if h_max < h_new:
        h_new = h_max
    return h_new


@_part
def _weight_step(W, w0, beta, phi, f0, leaky, leak, r0, r1, r2, r3, bound, d_min, d_max):
    """The weights' adaptation step, in place: the sigma-modification's leak (if ``leaky``;
    Remark 5: w' = ... - sigma w), Eq. 18 / 32's ``w += r phi`` per row, the projection onto
    [-bound, bound] (``bound`` 0: off; Remark 5, as np.clip, NaN kept), and that of w^_D
    onto d_min <= w^_D.phi <= d_max (both 0: off; ``d_max`` 0: no upper bound)."""
    w1, w2, w3 = w0 + beta, w0 + 2 * beta, w0 + 3 * beta  # the rows' starts
    if leaky:
        for j in range(beta):
            W[w0 + j] *= leak
            W[w1 + j] *= leak
            W[w2 + j] *= leak
            W[w3 + j] *= leak
    for j in range(beta):
        p = phi[f0 + j]
        W[w0 + j] += r0 * p
        W[w1 + j] += r1 * p
        W[w2 + j] += r2 * p
        W[w3 + j] += r3 * p
    if bound > 0.0:
        for i in range(w0, w0 + 4 * beta):  # row by row, as W[i, j]
            w = W[i]
            if w < -bound:
                W[i] = -bound
            elif w > bound:
                W[i] = bound
    if d_min > 0.0 or d_max > 0.0:
        d_new = 0.0
        for j in range(beta):
            d_new += W[w0 + j] * phi[f0 + j]
        target = d_min if d_new < d_min else (d_max if 0.0 < d_max < d_new else d_new)
        if target != d_new:
            norm2 = 0.0
            for j in range(beta):
                norm2 += phi[f0 + j] * phi[f0 + j]
            coef = (target - d_new) / norm2
            for j in range(beta):
                W[w0 + j] += coef * phi[f0 + j]


@_part
def step_at(W, w0, beta, phi, f0, params, p0, state, s0, q, qdot, q_d, qdot_d, qddot_d,
            current, adapt):
    """:func:`apac_step` on arrays read flat from offsets: the weights ``W[w0:w0 + 4 beta]``
    (row-major), ``phi[f0:f0 + beta]``, the gains from ``params[p0]`` and the adaptive scalars
    from ``state[s0]`` (layouts ``P_*``, ``S_*``; ``W`` and ``state`` updated in place). The
    same operations in the same order as every caller's (inlined into it)."""
    Lambda = params[p0 + P_LAMBDA]
    e = q - q_d
    e_dot = qdot - qdot_d
    s = e_dot + Lambda * e  # sliding variable s = e' + Lambda e                      (Eq. 15)
    v = qdot_d - Lambda * e  # reference velocity v = q_d' - Lambda e
    v_dot = qddot_d - Lambda * e_dot
    d_hat, c_hat, delta_hat, u_hat = _products(W, w0, beta, phi, f0)
    switching = _switching(s, params[p0 + P_BOUNDARY])
    sliding_gain = state[s0 + S_SLIDING_GAIN]
    tau_d = (d_hat * v_dot + c_hat * v + delta_hat - params[p0 + P_K] * s
             - sliding_gain * switching)  # desired torque                                (Eq. 15)
    mode = params[p0 + P_MODE]
    h_hat = state[s0 + S_TORQUE_CONSTANT]
    out, u_rate, h_rate_current = _drive_command(mode, tau_d, h_hat, u_hat, s, current,
                                                 params[p0 + P_K_V], params[p0 + P_EQ32],
                                                 params[p0 + P_STEP_U])
    if params[p0 + P_FREEZE] != 0.0 and adapt and abs(out) >= params[p0 + P_FREEZE_LIMIT]:
        adapt = False  # the command saturates: the loop is open, do not wind up
        state[s0 + S_FROZEN] += 1.0
    if mode != 0.0 and params[p0 + P_H_KNOWN] == 0.0 and adapt:
        state[s0 + S_TORQUE_CONSTANT] = _torque_constant_step(
            h_hat, h_rate_current, s, params[p0 + P_TC], params[p0 + P_Q_H],
            params[p0 + P_H_LEAK], params[p0 + P_H0], params[p0 + P_H_MIN],
            params[p0 + P_H_MAX])
    state[s0 + S_SLIDING_VARIABLE] = s
    state[s0 + S_DESIRED_TORQUE] = tau_d
    if not adapt:
        return out
    leaky = params[p0 + P_SIGMA] > 0.0  # sigma-modification (Remark 5): w' = ... - sigma w
    leak = params[p0 + P_LEAK]
    # Eq. 18: w^_D' = -Q_D phi v' s, w^_C' = -Q_C phi v s, w^_Delta' = -Q_Delta phi s
    _weight_step(W, w0, beta, phi, f0, leaky, leak, -params[p0 + P_STEP_D] * v_dot * s,
                 -params[p0 + P_STEP_C] * v * s, -params[p0 + P_STEP_DELTA] * s, u_rate,
                 params[p0 + P_WEIGHT_BOUND], params[p0 + P_D_MIN], params[p0 + P_D_MAX])
    if leaky:
        sliding_gain *= leak
    # Gamma^' = |s| / rho                                                               (Eq. 18)
    state[s0 + S_SLIDING_GAIN] = sliding_gain + params[p0 + P_TC] * abs(s) / params[p0 + P_RHO]
    return out


# compiled (or loaded from numba's cache) when this module is imported, i.e. when the first
# controller is built: never inside a run's first cycle (the load makes some 50,000 objects)
@numba.njit([_SIGNATURE], cache=True, nogil=True)
def apac_step(W, phi, params, state, q, qdot, q_d, qdot_d, qddot_d, current, adapt):
    """One control period of APAC: the command, then the adaptation step (in place).

    Parameters
    ----------
    W : ndarray, shape (4, beta)
        Rows ``w^_D, w^_C, w^_Delta, w^_u`` (updated).
    phi : ndarray, shape (beta,)
        The basis at this cycle's time.
    params : ndarray, shape (N_PARAMS,)
        Gains and constants (layout ``P_*``).
    state : ndarray, shape (N_STATE,)
        Adaptive scalars and the step's report (layout ``S_*``; updated).
    q, qdot, q_d, qdot_d, qddot_d : float
        Measured and desired position, velocity (and desired acceleration).
    current : float
        Measured armature current (voltage mode; ignored otherwise).
    adapt : bool
        False: no adaptation this period.

    Returns
    -------
    float
        The command: torque, current or voltage by ``params[P_MODE]``.
    """
    beta = W.shape[1]
    return step_at(W.reshape(4 * beta), 0, beta, phi, 0, params, 0, state, 0, q, qdot, q_d,
                   qdot_d, qddot_d, current, adapt)


def step_entry_point() -> Any:
    """``apac_step`` compiled for a read-only basis row, called without the dispatcher's type
    matching (0.41 us a call instead of 0.71 us). It does not check its arguments' types: the
    arrays must be C-contiguous float64 (``W`` 4 x beta, ``phi`` of length beta, ``params``
    and ``state`` of ``N_PARAMS`` and ``N_STATE``), as :class:`~joint_agent.law.
    APACJointController` keeps them and ``TimeBasis`` gives them; the scalars are converted
    like Python floats (``float(x)``) and ``adapt`` like ``bool(x)``. (``overloads[...]
    .entry_point`` is numba's, stable in 0.5x-0.6x.)"""
    return apac_step.overloads[_SIGNATURE.args].entry_point  # type: ignore[attr-defined]
