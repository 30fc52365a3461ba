"""Compiled kernels of the plant's control period with ideal drives and RK4 (numba).

``PlantSimulator.advance`` integrates a period in ``substeps`` Strang steps: an exact
electrical half step, a classical RK4 step of the links (Eq. 9a) at the motor torques
``tau_m = h i``, the second half step (``plant_sim.simulator``). Pinocchio's ``aba`` stays the
dynamics and ``np.tanh`` of the smoothed Coulomb friction stays numpy's (its last bit differs
from libm's, which a compiled kernel would call): both run in Python on rows of one work
matrix ``W`` between the kernels, which do every other operation of the period. So a step is

    tanh, torque, aba, stage(1), tanh, torque, aba, stage(2), ..., aba, stage(4) | finish

with ``begin`` before the first step and ``finish`` after the last. Where every joint's
``q'_s / v_eps`` of the next stage is at least :data:`SATURATED` in size (the usual case:
q' farther than 22 v_eps from 0), numpy's ``tanh`` of it is exactly +-1 (checked for this
host's numpy by ``simulator_test.py``): ``begin`` and ``stage`` then write those +-1 and the
stage's torque themselves and return 1, and the caller skips ``tanh`` and ``torque`` (two
calls of four a stage); they return 0 otherwise. The kernels make the
same IEEE operations on the same doubles in the same order as the numpy array form
(``PlantSimulator._electrical_half`` and ``_rk4_step``, the oracle of ``simulator_test.py``):
no algebraic rewriting, no fastmath (so no fused multiply-add), each element of a numpy
expression one scalar expression here.

``W`` has ``ROWS`` rows of ``n`` doubles (one column per joint); the scalars ``h``, ``h/2``,
``h/6``, ``1/v_eps`` and the electrical kind fill a row each. The kernels take ``W`` by its
address and ``n``, and the accelerations ``aba`` wrote by their address (ints, read through
:func:`numba.carray`): an array argument costs a call a MemInfo made and freed, some 400
instructions, an int a few tens. The caller holds both (the simulator, for its life:
``W``, and the vector Pinocchio's ``aba`` writes its result into) and writes the period's
commands into ``W``'s row ``REF`` before ``begin``. ``entry_points`` compiles the kernels
once per process (``cache=True``: later processes load them from numba's cache) and returns
their typed entry points, which skip the dispatcher's type matching (0.2 us a call instead
of 0.4 us).
"""

from __future__ import annotations

from collections.abc import Callable

import numba
import numpy as np
from numba import types

from contract.buffers import pointer_at

# rows of the work matrix W
Q, V, I = 0, 1, 2  # the state q, q', i: the period's start, then each step's end
REF = 3  # i_ref (current servo) or u (H-bridge) held over the period
DECAY = 4  # exp(-rate h / 2): the exact electrical half step
HT = 5  # h = N K_t
RES = 6  # R
B_OVER_R = 7  # B / R on the H-bridge joints (0 on the servo joints)
SERVO, BRIDGE = 8, 9  # 1.0 / 0.0 masks (the mixed kind)
COULOMB, VISCOUS = 10, 11  # B_c, B_v
TAU = 12  # tau_m = h i over the step
QS, VS, XS, SS, TS = 13, 14, 15, 16, 17  # a stage's q, q', q'/v_eps, tanh(q'/v_eps), torque
A1, A2, A3 = 18, 19, 20  # the stages' accelerations
V2, V3, V4 = 21, 22, 23  # the stages' velocities
SERVO_TARGET, U_OVER_R = 24, 25  # mixed: servo * i_ref; bridge * u / R (bridge: u / R)
H, H2, H6, INV_V, KIND = 26, 27, 28, 29, 30  # scalars: h, h/2, h/6, 1/v_eps, kind
ROWS = 31

SATURATED = 22.0
"""From this size of ``x`` on, numpy's ``tanh(x)`` is exactly ``+-1.0`` (the true value is
within 2e-19 of it, 500 times closer than the next double below 1; numpy returns +-1 from
about 19 on)."""

KIND_SERVO, KIND_BRIDGE, KIND_MIXED = 0.0, 1.0, 2.0
KINDS = {"servo": KIND_SERVO, "bridge": KIND_BRIDGE, "mixed": KIND_MIXED}


_pointer = pointer_at(types.float64)  # W's float64s at its address (contract.buffers)


@numba.njit(cache=True, inline="always")
def _matrix(at, n):  # pragma: no cover - compiled
    # the work matrix W (ROWS x n float64s) at address ``at``
    return numba.carray(_pointer(at), (ROWS, n))


@numba.njit(cache=True, inline="always")
def _vector(at, n):  # pragma: no cover - compiled
    # the n float64s at address ``at`` (the accelerations aba wrote)
    return numba.carray(_pointer(at), n)


@numba.njit(cache=True)
def _half(W):  # pragma: no cover - compiled
    # the exact electrical half step, i = i_inf + (i - i_inf) exp(-rate h/2), q' frozen:
    # servo i_inf = i_ref; H-bridge i_inf = u/R - (B/R) q'
    kind = W[KIND, 0]
    for j in range(W.shape[1]):
        if kind == KIND_SERVO:
            x = W[REF, j]
        elif kind == KIND_BRIDGE:
            x = W[U_OVER_R, j] - W[B_OVER_R, j] * W[V, j]
        else:
            x = (W[SERVO_TARGET, j] + W[U_OVER_R, j]) - W[B_OVER_R, j] * W[V, j]
        W[I, j] = x + (W[I, j] - x) * W[DECAY, j]


@numba.njit(cache=True)
def _step_begin(W):  # pragma: no cover - compiled
    # first electrical half step, then RK4 stage 1 at (q, q') with tau_m = h i
    _half(W)
    inv = W[INV_V, 0]
    for j in range(W.shape[1]):
        W[TAU, j] = W[HT, j] * W[I, j]
        W[QS, j] = W[Q, j]
        W[VS, j] = W[V, j]
        W[XS, j] = W[V, j] * inv


@numba.njit(cache=True, inline="always")
def _torque_row(W):  # pragma: no cover - compiled
    # a stage's torque tau_m - (B_c tanh(q'_s/v_eps) + B_v q'_s), tanh's values in row SS
    for j in range(W.shape[1]):
        W[TS, j] = W[TAU, j] - (W[COULOMB, j] * W[SS, j] + W[VISCOUS, j] * W[VS, j])


@numba.njit(cache=True)
def _saturated(W):  # pragma: no cover - compiled
    # every |q'_s / v_eps| >= SATURATED (not nan): tanh's +-1 into SS, the torque into TS, 1;
    # else 0 (the caller runs numpy's tanh and torque)
    for j in range(W.shape[1]):
        if not abs(W[XS, j]) >= SATURATED:
            return 0
    for j in range(W.shape[1]):
        W[SS, j] = 1.0 if W[XS, j] > 0.0 else -1.0
    _torque_row(W)
    return 1


@numba.njit(cache=True)
def begin(at, n, q, qdot, current):  # pragma: no cover - compiled
    """Load the state into ``W`` (the drives' commands are in its row ``REF``); the first
    step's first half step and its stage-1 arguments. 1: stage 1's torque is in (its
    ``tanh`` saturated); 0: the caller runs ``tanh`` and :func:`torque`."""
    W = _matrix(at, n)
    if q.shape[0] != n or qdot.shape[0] != n or current.shape[0] != n:
        raise ValueError("plant state: q, qdot and current need one value a joint")
    kind = W[KIND, 0]
    for j in range(n):
        W[Q, j] = q[j]
        W[V, j] = qdot[j]
        W[I, j] = current[j]
        r = W[REF, j]
        if kind == KIND_BRIDGE:  # i_ref / R
            W[U_OVER_R, j] = r / W[RES, j]
        elif kind == KIND_MIXED:  # servo i_ref; (bridge i_ref) / R
            W[SERVO_TARGET, j] = W[SERVO, j] * r
            W[U_OVER_R, j] = W[BRIDGE, j] * r / W[RES, j]
    _step_begin(W)
    return _saturated(W)


@numba.njit(cache=True)
def torque(at, n):  # pragma: no cover - compiled
    """A stage's torque ``tau_m - tau_f(q'_s)``, ``tau_f = B_c tanh(q'_s/v_eps) + B_v q'_s``
    (Eq. 9a), from the row ``SS`` numpy's ``tanh`` filled."""
    _torque_row(_matrix(at, n))


@numba.njit(cache=True)
def _next_stage(W, a, a_row, v_row, from_row, step):  # pragma: no cover - compiled
    # keep a_k; v_{k+1} = v + step a_k at q + step v_k (the next stage's q, q', q'/v_eps)
    inv = W[INV_V, 0]
    for j in range(W.shape[1]):
        W[a_row, j] = a[j]
        w = W[V, j] + step * a[j]
        W[v_row, j] = w
        W[QS, j] = W[Q, j] + step * W[from_row, j]
        W[VS, j] = w
        W[XS, j] = w * inv


@numba.njit(cache=True)
def stage(at, n, acc, phase):  # pragma: no cover - compiled
    """After stage ``phase``'s ``aba`` (its accelerations ``a`` at address ``acc``): the next
    stage's arguments (phases 1-3), or (4, a step that is not the period's last) the end of
    the RK4 step, its second electrical half step, the next step's first half step and
    stage 1. Returns as :func:`begin` does, for that next stage."""
    W = _matrix(at, n)
    a = _vector(acc, n)
    if phase == 1:  # v2 = v + h/2 a1 at q + h/2 v
        _next_stage(W, a, A1, V2, V, W[H2, 0])
    elif phase == 2:  # v3 = v + h/2 a2 at q + h/2 v2
        _next_stage(W, a, A2, V3, V2, W[H2, 0])
    elif phase == 3:  # v4 = v + h a3 at q + h v3
        _next_stage(W, a, A3, V4, V3, W[H, 0])
    else:
        _step_end(W, a)
        _step_begin(W)
    return _saturated(W)


@numba.njit(cache=True, inline="always")
def _rk4_end(W, a4):  # pragma: no cover - compiled
    # q += h/6 (v + 2 (v2 + v3) + v4); q' += h/6 (a1 + 2 (a2 + a3) + a4)
    h6 = W[H6, 0]
    for j in range(W.shape[1]):
        q, v = W[Q, j], W[V, j]
        W[Q, j] = q + h6 * (v + 2.0 * (W[V2, j] + W[V3, j]) + W[V4, j])
        W[V, j] = v + h6 * (W[A1, j] + 2.0 * (W[A2, j] + W[A3, j]) + a4[j])


@numba.njit(cache=True)
def _step_end(W, a4):  # pragma: no cover - compiled
    # the end of the RK4 step; the second electrical half step at the new q'
    _rk4_end(W, a4)
    _half(W)


@numba.njit(cache=True)
def finish(at, n, acc, q, qdot, current):  # pragma: no cover - compiled
    """After the last step's stage-4 ``aba`` (accelerations at address ``acc``): the end of
    the step, its second half step, and the period's final state into the vectors ``q``,
    ``qdot``, ``current``."""
    W = _matrix(at, n)
    _step_end(W, _vector(acc, n))
    for j in range(W.shape[1]):
        q[j] = W[Q, j]
        qdot[j] = W[V, j]
        current[j] = W[I, j]


@numba.njit(cache=True)
def rk4_begin(at, n, q, qdot, tau_motor):  # pragma: no cover - compiled
    """One RK4 step of the links alone (the drives' sensing path, which steps the currents
    itself): ``q``, ``q'`` and the motor torques ``tau_m`` into ``W``, and stage 1's arguments;
    returns as :func:`begin` does. The stages follow as in a period (``stage`` 1-3), then
    :func:`rk4_end`."""
    W = _matrix(at, n)
    if q.shape[0] != n or qdot.shape[0] != n or tau_motor.shape[0] != n:
        raise ValueError("plant state: q, qdot and tau_motor need one value a joint")
    inv = W[INV_V, 0]
    for j in range(n):
        W[Q, j] = W[QS, j] = q[j]
        W[V, j] = W[VS, j] = qdot[j]
        W[TAU, j] = tau_motor[j]
        W[XS, j] = qdot[j] * inv
    return _saturated(W)


@numba.njit(cache=True)
def rk4_end(at, n, acc, q, qdot):  # pragma: no cover - compiled
    """After stage 4's ``aba`` (accelerations at address ``acc``): the step's ``q``, ``q'`` into
    the vectors ``q``, ``qdot``."""
    W = _matrix(at, n)
    _rk4_end(W, _vector(acc, n))
    for j in range(n):
        q[j] = W[Q, j]
        qdot[j] = W[V, j]


_SIGNATURES = {
    "begin": "int64(int64, int64, float64[::1], float64[::1], float64[::1])",
    "torque": "void(int64, int64)",
    "stage": "int64(int64, int64, int64, int64)",
    "finish": "void(int64, int64, int64, float64[:], float64[:], float64[:])",
    "rk4_begin": "int64(int64, int64, float64[::1], float64[::1], float64[::1])",
    "rk4_end": "void(int64, int64, int64, float64[:], float64[:])",
}
_entry_points: dict[str, Callable] = {}


def entry_points() -> dict[str, Callable]:
    """The typed entry points of the kernels of ``_SIGNATURES``, by name (compiled, or loaded
    from numba's cache, on the first call in the process). An entry point does not check its
    arguments' types: they must be those of ``_SIGNATURES`` (``W``'s address and ``n``, the
    accelerations' address, contiguous float64 vectors, an int phase), as the simulator's own
    arrays are; ``begin`` and ``rk4_begin`` themselves (the dispatchers) take vectors of any
    type (another type gets its own compilation)."""
    if not _entry_points:
        for name, sig in _SIGNATURES.items():
            _entry_points[name] = globals()[name].compile(sig)
    return _entry_points


def work_matrix(n: int) -> np.ndarray:
    """An empty (zero) work matrix for ``n`` joints."""
    return np.zeros((ROWS, n))
