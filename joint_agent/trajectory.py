"""Desired trajectories of one joint: ``sample(t) -> (q_d, q_d', q_d'')``.

Every reference is local to its joint (the agent of joint k holds only its own).
"""

from __future__ import annotations

import math

from contract.errors import InputError


class TrajectoryError(InputError):
    """Invalid trajectory parameters (one-line message)."""


class CosineReference:
    """The paper's reference ``q_d = offset + A (1 - cos(2 pi f t + phase))``.

    Parameters
    ----------
    amplitude_rad : float
        ``A`` (the paper: 30 deg and 45 deg for the two-link arm).
    frequency_hz : float
        ``f`` (the paper: 1 Hz).
    offset_rad : float
        Constant offset.
    phase_rad : float
        Phase of the cosine (0 gives ``q_d(0) = offset`` at rest).
    """

    kind = "cosine"

    def __init__(self, amplitude_rad: float, frequency_hz: float = 1.0, offset_rad: float = 0.0,
                 phase_rad: float = 0.0):
        if not frequency_hz > 0:
            raise TrajectoryError(f"frequency_hz = {frequency_hz}: must be > 0")
        self.amplitude_rad = float(amplitude_rad)
        self.frequency_hz = float(frequency_hz)
        self.offset_rad = float(offset_rad)
        self.phase_rad = float(phase_rad)
        self.period_s = 1.0 / self.frequency_hz
        # the products of sample() that do not depend on t, evaluated once in its order
        w = 2.0 * math.pi * self.frequency_hz
        self._w, self._Aw, self._Aww = w, self.amplitude_rad * w, self.amplitude_rad * w * w

    def sample(self, t: float) -> tuple[float, float, float]:
        """Desired position, velocity and acceleration at time ``t``:
        ``offset + A (1 - cos a)``, ``A w sin a``, ``A w^2 cos a`` with ``a = w t + phase``."""
        a = self._w * t + self.phase_rad
        c = math.cos(a)
        return (self.offset_rad + self.amplitude_rad * (1.0 - c), self._Aw * math.sin(a),
                self._Aww * c)


class QuinticReference:
    """Point-to-point quintic from ``start_rad`` to ``end_rad`` over ``[t0, t0 + duration]``,
    at rest (zero velocity and acceleration) at both ends, then held."""

    kind = "quintic"

    def __init__(self, start_rad: float, end_rad: float, duration_s: float,
                 start_time_s: float = 0.0):
        if not duration_s > 0:
            raise TrajectoryError(f"duration_s = {duration_s}: must be > 0")
        self.start_rad = float(start_rad)
        self.end_rad = float(end_rad)
        self.duration_s = float(duration_s)
        self.start_time_s = float(start_time_s)
        self.period_s = None

    def sample(self, t: float) -> tuple[float, float, float]:
        """Desired position, velocity and acceleration at time ``t``."""
        T = self.duration_s
        r = (t - self.start_time_s) / T
        if r <= 0.0:
            return self.start_rad, 0.0, 0.0
        if r >= 1.0:
            return self.end_rad, 0.0, 0.0
        d = self.end_rad - self.start_rad
        p = r * r * r * (10.0 - 15.0 * r + 6.0 * r * r)
        dp = 30.0 * r * r * (1.0 - r) * (1.0 - r) / T
        ddp = 60.0 * r * (1.0 - r) * (1.0 - 2.0 * r) / (T * T)
        return self.start_rad + d * p, d * dp, d * ddp


class PeriodicSplineReference:
    """Periodic cubic spline through ``points_rad`` equally spaced over ``period_s`` (C2,
    closed: the curve returns to the first point). Built once; sampled by Horner."""

    kind = "periodic_spline"

    def __init__(self, points_rad, period_s: float, start_time_s: float = 0.0):
        pts = [float(p) for p in points_rad]
        if len(pts) < 3:
            raise TrajectoryError("points_deg: need at least 3 points")
        if not period_s > 0:
            raise TrajectoryError(f"period_s = {period_s}: must be > 0")
        self.points_rad = pts
        self.period_s = float(period_s)
        self.start_time_s = float(start_time_s)
        n = len(pts)
        h = self.period_s / n
        self._h = h
        # second derivatives M of a periodic cubic spline: cyclic tridiagonal system
        # M_{j-1} + 4 M_j + M_{j+1} = 6 (y_{j+1} - 2 y_j + y_{j-1}) / h^2
        import numpy as np

        A = np.zeros((n, n))
        rhs = np.zeros(n)
        for j in range(n):
            A[j, j] = 4.0
            A[j, (j - 1) % n] += 1.0
            A[j, (j + 1) % n] += 1.0
            rhs[j] = 6.0 * (pts[(j + 1) % n] - 2.0 * pts[j] + pts[(j - 1) % n]) / (h * h)
        self._M = [float(m) for m in np.linalg.solve(A, rhs)]
        # segment j's cubic y0 + x (c + x (b + x a)), its coefficients computed once each
        self._segments = []
        for j in range(n):
            y0, y1 = pts[j], pts[(j + 1) % n]
            m0, m1 = self._M[j], self._M[(j + 1) % n]
            a = (m1 - m0) / (6.0 * h)
            b = m0 / 2.0
            c = (y1 - y0) / h - h * (2.0 * m0 + m1) / 6.0
            self._segments.append((y0, a, b, c, 2.0 * b, 3.0 * a, 6.0 * a))

    def sample(self, t: float) -> tuple[float, float, float]:
        """Desired position, velocity and acceleration at time ``t``."""
        h = self._h
        tau = (t - self.start_time_s) % self.period_s
        j = min(int(tau / h), len(self._segments) - 1)
        x = tau - j * h
        y0, a, b, c, b2, a3, a6 = self._segments[j]
        return y0 + x * (c + x * (b + x * a)), c + x * (b2 + a3 * x), b2 + a6 * x
