"""Orthogonal basis functions of time for the function approximation technique.

The paper (Section 2.1, Definition 1, Eq. 1-2) expands every time-varying unknown of joint k
(d_kk, c_kk, Delta_k and, in voltage mode, the armature voltage) as a weighted sum of the
first ``beta`` Chebyshev polynomials of the first kind. Following the function approximation
technique of the paper's ref. [27], the basis argument is *time*, mapped onto [-1, 1] over an
approximation horizon ``T_h``::

    x = clip(2 t / T_h - 1, -1, 1)          phi_j = T_j(x),  j = 0 .. beta-1

A periodic option maps the phase of a periodic reference instead, so that a periodic task can
run indefinitely: ``x = 2 * ((t / period) mod 1) - 1``. Its argument jumps from 1 to -1 at every
period, and so does the approximation unless the learned weights happen to agree at both ends:
the feedforward then steps at each wrap (5-18 N m on ``two_link_1khz`` with K = 25, against
0.1-0.4 N m between cycles), a disturbance a real-time loop with held commands may not survive.
The Fourier option is the orthogonal basis made for periodic tasks (Definition 1 allows any
orthogonal set): with ``theta = 2 pi ((t / period) mod 1)``::

    phi = [1, cos theta, sin theta, cos 2 theta, sin 2 theta, ...]      (beta functions)

continuous and periodic, so nothing steps at the wrap.
"""

from __future__ import annotations

import math

import numpy as np


def chebyshev_basis(x: float, beta: int, out: np.ndarray | None = None) -> np.ndarray:
    """Chebyshev polynomials of the first kind ``[T_0(x), ..., T_{beta-1}(x)]``.

    Parameters
    ----------
    x : float
        Argument in [-1, 1].
    beta : int
        Number of basis functions (>= 1).
    out : ndarray, optional
        Array of length ``beta`` to write into.

    Returns
    -------
    ndarray
        The basis vector ``T_j(x) = cos(j arccos x)`` (the closed form of the first kind; it
        agrees with the three-term recurrence to ~1e-15 and is cheaper in numpy).
    """
    k = np.arange(beta, dtype=float)
    phi = np.cos(k * math.acos(min(max(x, -1.0), 1.0)))
    if out is not None:
        out[:] = phi
        return out
    return phi


def chebyshev_weights(f, beta: int, quadrature_points: int = 256) -> np.ndarray:
    """Weights of Definition 1 (Eq. 2) for a function on [-1, 1].

    ``w_j = int f T_j dx / int T_j^2 dx`` with the Chebyshev weight ``1/sqrt(1-x^2)`` under
    which the T_j are orthogonal, evaluated by Gauss-Chebyshev quadrature.

    Parameters
    ----------
    f : callable
        Vectorised function of x in [-1, 1].
    beta : int
        Number of weights.
    quadrature_points : int
        Gauss-Chebyshev nodes.

    Returns
    -------
    ndarray
        ``beta`` weights such that ``sum_j w_j T_j(x)`` approximates ``f``.
    """
    m = quadrature_points
    theta = (np.arange(m) + 0.5) * math.pi / m
    fx = np.asarray(f(np.cos(theta)), dtype=float)
    j = np.arange(beta)[:, None]
    w = (2.0 / m) * (np.cos(j * theta[None, :]) @ fx)
    w[0] *= 0.5  # int T_0^2 w dx = pi, int T_j^2 w dx = pi/2
    return w


BASIS_KINDS = ("chebyshev", "fourier")
"""``TimeBasis`` kinds: Chebyshev polynomials (the paper's) or a Fourier series of the phase."""


class TimeBasis:
    """The basis ``phi(t)`` of one joint: Chebyshev polynomials of mapped time, or a Fourier
    series of the phase of a periodic reference.

    Parameters
    ----------
    beta : int
        Number of basis functions (paper: 15).
    horizon_s : float
        Approximation horizon ``T_h`` (default in configs: the run's duration).
    period_s : float, optional
        If given, the argument is the phase of a periodic reference of this period instead of
        time over the horizon (a periodic task can then run indefinitely).
    kind : {"chebyshev", "fourier"}
        ``fourier`` needs ``period_s`` (module doc).
    step_s : float, optional
        The sampling period of the caller (the law's ``Tc``): at ``t = c * step_s`` the basis
        is read from a block of ``block`` precomputed rows (cycles ``c0 .. c0 + block - 1``,
        computed by the same elementwise operations, so equal to the bit to a direct
        evaluation; ``basis_test.py``). Any other ``t`` is evaluated directly.
    block : int
        Rows per precomputed block.
    """

    def __init__(self, beta: int, horizon_s: float, period_s: float | None = None,
                 kind: str = "chebyshev", step_s: float | None = None, block: int = 512):
        if beta < 1:
            raise ValueError(f"beta = {beta}: must be an integer >= 1")
        if not horizon_s > 0:
            raise ValueError(f"horizon_s = {horizon_s}: must be > 0")
        if period_s is not None and not period_s > 0:
            raise ValueError(f"period_s = {period_s}: must be > 0")
        self.beta = int(beta)
        self.horizon_s = float(horizon_s)
        self.period_s = None if period_s is None else float(period_s)
        if kind not in BASIS_KINDS:
            raise ValueError(f"kind = {kind!r}: must be one of {', '.join(BASIS_KINDS)}")
        if kind == "fourier" and self.period_s is None:
            raise ValueError("period_s: the fourier basis needs the reference's period")
        self.kind = kind
        j = np.arange(self.beta)
        if kind == "fourier":  # phi_j = cos(k_j theta + shift_j): k = 0, 1, 1, 2, 2, ...
            self._orders = ((j + 1) // 2).astype(float)
            self._shift = np.where((j % 2 == 0) & (j > 0), -0.5 * math.pi, 0.0)  # sin = cos - pi/2
        else:
            self._orders = j.astype(float)
        if step_s is not None and not step_s > 0:
            raise ValueError(f"step_s = {step_s}: must be > 0")
        self.step_s = None if step_s is None else float(step_s)
        self._inv_step = 0.0 if step_s is None else 1.0 / float(step_s)
        self._block = max(1, int(block))
        self._rows = np.empty((0, self.beta))
        self._first = 0  # cycle of the block's first row

    def argument(self, t: float) -> float:
        """Map time ``t`` onto the Chebyshev interval [-1, 1] (fourier: the phase angle
        ``theta`` in [0, 2 pi))."""
        if self.kind == "fourier":
            # period_s is set whenever kind is fourier (checked in __init__); no assert on
            # this per-step path
            return 2.0 * math.pi * ((t / self.period_s) % 1.0)  # type: ignore[operator]
        if self.period_s is not None:
            phase = (t / self.period_s) % 1.0
            return 2.0 * phase - 1.0
        x = 2.0 * t / self.horizon_s - 1.0
        return -1.0 if x < -1.0 else (1.0 if x > 1.0 else x)

    def __call__(self, t: float) -> np.ndarray:
        """The basis vector at time ``t``: on the sampling grid of ``step_s``, a read-only row
        of the precomputed block; elsewhere a fresh array."""
        if self.step_s is not None:
            c = int(t * self._inv_step + 0.5)
            if c * self.step_s == t and c >= 0:
                r = c - self._first
                if not 0 <= r < len(self._rows):
                    self._fill(c)
                    r = 0
                return self._rows[r]
        if self.kind == "fourier":
            return np.cos(self._orders * self.argument(t) + self._shift)
        return np.cos(self._orders * math.acos(self.argument(t)))

    def rows_from(self, cycle: int) -> np.ndarray:
        """The rows of cycles ``cycle``, ``cycle + 1``, ... up to the end of the precomputed
        block that holds ``cycle`` (filled from it if none does): read-only, each row the
        one ``self(cycle * step_s)`` returns. Needs ``step_s``; ``cycle >= 0``."""
        r = cycle - self._first
        if not 0 <= r < len(self._rows):
            self._fill(cycle)
            r = 0
        return self._rows[r:]

    def _compiled_arguments(self, first: int) -> np.ndarray | None:
        """The block's arguments (``math.acos`` of them for Chebyshev) from cycle ``first``
        in one compiled call (``joint_agent.basis_rows``: the same values), None where it
        offers none."""
        from .basis_rows import CHEBYSHEV, CHEBYSHEV_PERIODIC, FOURIER, block_arguments

        kind = FOURIER if self.kind == "fourier" else \
            CHEBYSHEV if self.period_s is None else CHEBYSHEV_PERIODIC
        return block_arguments(first, self._block, float(self.step_s or 0.0), kind,
                               self.horizon_s, self.period_s or 1.0)

    def _fill(self, first: int) -> None:
        """Rows for cycles ``first .. first + block - 1``: every element by the operations of
        the direct path (``argument`` and ``math.acos`` per time, then ``orders * a`` and
        ``np.cos`` elementwise)."""
        step = self.step_s
        assert step is not None  # only called on the sampling grid
        a = self._compiled_arguments(first) if type(self) is TimeBasis else None
        if a is None:
            ts = [c * step for c in range(first, first + self._block)]
            if self.kind == "fourier":
                a = np.array([self.argument(t) for t in ts])
            else:
                a = np.array([math.acos(self.argument(t)) for t in ts])
        if self.kind == "fourier":
            rows = np.cos(np.multiply.outer(a, self._orders) + self._shift)
        else:
            rows = np.cos(np.multiply.outer(a, self._orders))
        rows.setflags(write=False)
        self._rows = rows
        self._first = first
