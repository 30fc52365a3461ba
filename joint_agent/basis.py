"""Orthogonal basis functions of time for the function approximation technique.

The paper (Section 2.1, Definition 1, Eq. 1-2) expands every time-varying unknown of joint k
(d_kk, c_kk, Delta_k and, in voltage mode, the armature voltage) as a weighted sum of the
first ``beta`` Chebyshev polynomials of the first kind. Following the function approximation
technique of the paper's ref. [27], the basis argument is *time*, mapped onto [-1, 1] over an
approximation horizon ``T_h``::

    x = clip(2 t / T_h - 1, -1, 1)          phi_j = T_j(x),  j = 0 .. beta-1

A periodic option maps the phase of a periodic reference instead, so that a periodic task can
run indefinitely: ``x = 2 * ((t / period) mod 1) - 1``.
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


class TimeBasis:
    """The basis ``phi(t)`` of one joint: Chebyshev polynomials of mapped time.

    Parameters
    ----------
    beta : int
        Number of basis functions (paper: 15).
    horizon_s : float
        Approximation horizon ``T_h`` (default in configs: the run's duration).
    period_s : float, optional
        If given, the argument is the phase of a periodic reference of this period instead of
        time over the horizon (a periodic task can then run indefinitely).
    """

    def __init__(self, beta: int, horizon_s: float, period_s: float | None = None):
        if beta < 1:
            raise ValueError(f"beta = {beta}: must be an integer >= 1")
        if not horizon_s > 0:
            raise ValueError(f"horizon_s = {horizon_s}: must be > 0")
        if period_s is not None and not period_s > 0:
            raise ValueError(f"period_s = {period_s}: must be > 0")
        self.beta = int(beta)
        self.horizon_s = float(horizon_s)
        self.period_s = None if period_s is None else float(period_s)
        self._orders = np.arange(self.beta, dtype=float)

    def argument(self, t: float) -> float:
        """Map time ``t`` onto the Chebyshev interval [-1, 1]."""
        if self.period_s is not None:
            phase = (t / self.period_s) % 1.0
            return 2.0 * phase - 1.0
        x = 2.0 * t / self.horizon_s - 1.0
        return -1.0 if x < -1.0 else (1.0 if x > 1.0 else x)

    def __call__(self, t: float) -> np.ndarray:
        """The basis vector at time ``t`` (a fresh array)."""
        return np.cos(self._orders * math.acos(self.argument(t)))
