"""The references: their samples equal the formulas written out (to the bit), the spline is
periodic and C2."""

import math

import numpy as np
import pytest

from joint_agent.trajectory import CosineReference, PeriodicSplineReference, QuinticReference


def cosine_formula(A, f, offset, phase, t):
    """The paper's reference, every product in the order of the original expression."""
    w = 2.0 * math.pi * f
    a = w * t + phase
    c, s = math.cos(a), math.sin(a)
    return offset + A * (1.0 - c), A * w * s, A * w * w * c


def spline_formula(ref, t):
    """A periodic cubic spline's segment evaluated from its knots and second derivatives."""
    n, h = len(ref.points_rad), ref.period_s / len(ref.points_rad)
    tau = (t - ref.start_time_s) % ref.period_s
    j = min(int(tau / h), n - 1)
    x = tau - j * h
    y0, y1 = ref.points_rad[j], ref.points_rad[(j + 1) % n]
    m0, m1 = ref._M[j], ref._M[(j + 1) % n]
    a = (m1 - m0) / (6.0 * h)
    b = m0 / 2.0
    c = (y1 - y0) / h - h * (2.0 * m0 + m1) / 6.0
    return (y0 + x * (c + x * (b + x * a)), c + x * (2.0 * b + 3.0 * a * x),
            2.0 * b + 6.0 * a * x)


def test_cosine_samples_equal_the_formula_to_the_bit():
    rng = np.random.default_rng(3)
    for A, f, offset, phase in rng.uniform(-2.0, 2.0, (10, 4)):
        f = abs(f) + 0.1
        ref = CosineReference(A, f, offset, phase)
        for t in rng.uniform(0.0, 10.0, 500):
            assert ref.sample(t) == cosine_formula(A, f, offset, phase, t)


def test_spline_samples_equal_the_formula_to_the_bit_and_close_periodically():
    rng = np.random.default_rng(4)
    ref = PeriodicSplineReference(rng.uniform(-1.0, 1.0, 8), 1.3, start_time_s=0.2)
    for t in rng.uniform(0.0, 10.0, 2000):
        assert ref.sample(t) == spline_formula(ref, t)
    # C2 and closed: value, slope and curvature continuous across the period's end
    for k, (a, b) in enumerate(zip(ref.sample(0.2 - 1e-9), ref.sample(0.2 + 1e-9))):
        assert a == pytest.approx(b, abs=1e-6 * 10 ** k)


def test_quintic_rests_at_both_ends():
    ref = QuinticReference(0.1, 0.5, 2.0, start_time_s=1.0)
    assert ref.sample(0.5) == (0.1, 0.0, 0.0) and ref.sample(3.5) == (0.5, 0.0, 0.0)
    q, v, a = ref.sample(2.0)
    assert q == pytest.approx(0.3) and v > 0
