"""The references of ``joint_agent.trajectory`` sampled for a block of cycles in one compiled
call: the rows ``q_d, q_d', q_d''`` at ``t = cycle * Tc`` for the cycles the agent's usual
cycle prepares (``joint_agent.hot.HotCycle.prepare``).

Why: prepared in Python, each cycle costs a ``sample`` call, its tuple and its share of the
block's conversion (about 0.6 us a joint and cycle on a 2-vCPU host, a tenth of the in-process
cycle of the two-link arm); compiled, a block of 64 costs one call.

The arithmetic is each class's ``sample``, expression by expression and in the same order
(numba neither reorders nor fuses floating-point operations without ``fastmath``, off here):
``math.cos`` and ``math.sin`` are the C library's, as for CPython's ``math`` module, and a
float's ``%`` is Python's (numba's is CPython's ``float_rem``). A vectorised loop could call
a vector library's ``cos`` instead (numba uses Intel's SVML where it is installed), so with
SVML on, no compiled rows are offered and the agent samples in Python. ``reference_rows_test``
checks every kind to the bit against its ``sample``.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import Any

import numba
import numpy as np

from .trajectory import CosineReference, PeriodicSplineReference, QuinticReference

_rows = numba.njit(cache=True, nogil=True)


@_rows
def cosine_rows(block, n, cycle, Tc, w, phase, offset, A, Aw, Aww):
    """``CosineReference.sample`` at cycles ``cycle .. cycle + n - 1`` into ``block[:n, :3]``."""
    for r in range(n):
        a = w * ((cycle + r) * Tc) + phase
        c = math.cos(a)
        block[r, 0] = offset + A * (1.0 - c)
        block[r, 1] = Aw * math.sin(a)
        block[r, 2] = Aww * c


@_rows
def quintic_rows(block, n, cycle, Tc, start, end, T, t0):
    """``QuinticReference.sample`` at cycles ``cycle .. cycle + n - 1`` into
    ``block[:n, :3]``."""
    for i in range(n):
        r = ((cycle + i) * Tc - t0) / T
        if r <= 0.0:
            block[i, 0], block[i, 1], block[i, 2] = start, 0.0, 0.0
        elif r >= 1.0:
            block[i, 0], block[i, 1], block[i, 2] = end, 0.0, 0.0
        else:
            d = end - start
            p = r * r * r * (10.0 - 15.0 * r + 6.0 * r * r)
            dp = 30.0 * r * r * (1.0 - r) * (1.0 - r) / T
            ddp = 60.0 * r * (1.0 - r) * (1.0 - 2.0 * r) / (T * T)
            block[i, 0], block[i, 1], block[i, 2] = start + d * p, d * dp, d * ddp


@_rows
def spline_rows(block, n, cycle, Tc, h, t0, period, segments):
    """``PeriodicSplineReference.sample`` at cycles ``cycle .. cycle + n - 1`` into
    ``block[:n, :3]`` (``segments``: its segments' 7 coefficients, one row each)."""
    last = segments.shape[0] - 1
    for i in range(n):
        tau = ((cycle + i) * Tc - t0) % period
        j = min(int(tau / h), last)
        x = tau - j * h
        y0, a, b, c = segments[j, 0], segments[j, 1], segments[j, 2], segments[j, 3]
        b2, a3, a6 = segments[j, 4], segments[j, 5], segments[j, 6]
        block[i, 0] = y0 + x * (c + x * (b + x * a))
        block[i, 1] = c + x * (b2 + a3 * x)
        block[i, 2] = b2 + a6 * x


def block_sampler(reference: Any, Tc: float) -> Callable[[np.ndarray, int, int], None] | None:
    """``fill(block, n, cycle)``: ``reference.sample(c * Tc)`` for the ``n`` cycles from
    ``cycle`` into ``block[:n, :3]``, compiled, for the references of ``trajectory`` (their
    exact classes); None for any other reference, or with SVML on (module doc)."""
    if numba.config.USING_SVML:  # type: ignore[attr-defined]
        return None
    ref = reference
    kind = type(ref)
    if kind is CosineReference:
        return functools.partial(_call, cosine_rows, (Tc, ref._w, ref.phase_rad, ref.offset_rad,
                                                      ref.amplitude_rad, ref._Aw, ref._Aww))
    if kind is QuinticReference:
        return functools.partial(_call, quintic_rows, (Tc, ref.start_rad, ref.end_rad,
                                                       ref.duration_s, ref.start_time_s))
    if kind is PeriodicSplineReference:
        segments = np.array(ref._segments, dtype=np.float64).reshape(-1, 7)
        return functools.partial(_call, spline_rows, (Tc, ref._h, ref.start_time_s,
                                                      ref.period_s, segments))
    return None


def _call(rows: Any, args: tuple, block: np.ndarray, n: int, cycle: int) -> None:
    rows(block, n, cycle, *args)
