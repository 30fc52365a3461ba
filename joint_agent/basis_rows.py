"""The arguments of a block of :class:`joint_agent.basis.TimeBasis` rows in one compiled call:
for cycles ``first .. first + m - 1`` at ``t = cycle * step``, ``math.acos(argument(t))``
(Chebyshev) or ``argument(t)`` (Fourier), the values ``TimeBasis._fill`` otherwise computes
with a Python call of ``argument`` per row (512 a block and joint).

The arithmetic is ``TimeBasis.argument``'s, expression by expression and in the same order
(numba neither reorders nor fuses floating-point operations without ``fastmath``, off here);
``math.acos`` is the C library's, as for CPython's ``math`` module, and a float's ``%`` is
Python's (numba's is CPython's ``float_rem``). The rows' cosines stay numpy's (its own
vectorised ``cos``). A vectorised loop could call a vector library's ``acos`` instead (numba
uses Intel's SVML where it is installed), so with SVML on, :func:`block_arguments` offers
nothing and the basis computes them in Python. ``basis_test`` checks every kind to the bit.
"""

from __future__ import annotations

import math

import numba
import numpy as np

CHEBYSHEV, CHEBYSHEV_PERIODIC, FOURIER = range(3)
"""The argument's kinds (``TimeBasis.argument``'s three branches)."""


@numba.njit(cache=True)
def _arguments(out, first, step, kind, horizon, period):
    """``out[i]``: the argument of cycle ``first + i`` (see module doc)."""
    for i in range(out.shape[0]):
        t = (first + i) * step
        if kind == FOURIER:
            out[i] = 2.0 * math.pi * ((t / period) % 1.0)
        elif kind == CHEBYSHEV_PERIODIC:
            phase = (t / period) % 1.0
            out[i] = math.acos(2.0 * phase - 1.0)
        else:
            x = 2.0 * t / horizon - 1.0
            out[i] = math.acos(-1.0 if x < -1.0 else (1.0 if x > 1.0 else x))


def block_arguments(first: int, m: int, step: float, kind: int, horizon: float,
                    period: float) -> np.ndarray | None:
    """The ``m`` arguments from cycle ``first`` (module doc), or None with SVML on."""
    if numba.config.USING_SVML:  # type: ignore[attr-defined]
        return None
    out = np.empty(m)
    _arguments(out, first, step, kind, horizon, period)
    return out
