"""Chebyshev basis: orthogonality, Definition 1 (Eq. 2), time mapping."""

import math

import numpy as np
import pytest

from joint_agent.basis import TimeBasis, chebyshev_basis, chebyshev_weights


def test_orthogonality_under_chebyshev_weight():
    # Gauss-Chebyshev quadrature is exact for polynomials of degree < 2m
    m = 64
    theta = (np.arange(m) + 0.5) * math.pi / m
    x = np.cos(theta)
    Phi = np.array([chebyshev_basis(xi, 15) for xi in x])  # m x 15
    gram = (math.pi / m) * Phi.T @ Phi  # int T_i T_j / sqrt(1 - x^2) dx
    expected = np.diag([math.pi] + [math.pi / 2] * 14)
    assert np.max(np.abs(gram - expected)) < 1e-12


def test_recurrence_and_end_points():
    for x in (-1.0, -0.3, 0.0, 0.7, 1.0):
        phi = chebyshev_basis(x, 15)
        rec = [1.0, x]
        for _ in range(13):
            rec.append(2 * x * rec[-1] - rec[-2])
        assert np.allclose(phi, rec, atol=1e-13)
    assert np.allclose(chebyshev_basis(1.0, 6), 1.0)
    assert np.allclose(chebyshev_basis(-1.0, 6), [1, -1, 1, -1, 1, -1])


def test_definition_1_approximates_a_smooth_function():
    # Eq. 2 weights of f(x) = exp(x) sin(3x) with beta = 15: max error below 1e-8 on [-1, 1]
    def f(x):
        return np.exp(x) * np.sin(3 * x)

    w = chebyshev_weights(f, 15)
    xs = np.linspace(-1, 1, 1001)
    approx = np.array([w @ chebyshev_basis(x, 15) for x in xs])
    assert np.max(np.abs(approx - f(xs))) < 1e-8
    # fewer functions, larger (but still converging) error: the series is complete
    w5 = chebyshev_weights(f, 5)
    err5 = np.max(np.abs([w5 @ chebyshev_basis(x, 5) - f(x) for x in xs]))
    assert 1e-4 < err5 < 1.0


def test_gravity_torque_of_the_reference_is_representable_in_time():
    # the time-basis Delta term must represent e.g. cos(q_d(t)) over a 4 s horizon
    T_h = 4.0

    def g_of_t(x):
        t = (x + 1) * T_h / 2
        return 3.0 * np.cos(np.radians(30) * (1 - np.cos(2 * np.pi * t)))

    w = chebyshev_weights(g_of_t, 15)
    xs = np.linspace(-1, 1, 801)
    err = np.max(np.abs([w @ chebyshev_basis(x, 15) - g_of_t(x) for x in xs]))
    # 4 periods in 15 functions: a coarse fit; the sliding and feedback terms absorb the rest
    assert err < 0.5


def test_time_basis_mapping_and_periodic_option():
    b = TimeBasis(4, horizon_s=2.0)
    assert b.argument(0.0) == -1.0
    assert b.argument(1.0) == 0.0
    assert b.argument(2.0) == 1.0
    assert b.argument(5.0) == 1.0  # clipped past the horizon
    p = TimeBasis(4, horizon_s=2.0, period_s=0.5)
    assert p.argument(0.125) == pytest.approx(-0.5)
    assert p.argument(0.625) == pytest.approx(-0.5)
    with pytest.raises(ValueError, match="beta"):
        TimeBasis(0, 1.0)


def test_fourier_basis_is_periodic_continuous_and_orthogonal():
    P = 0.5
    b = TimeBasis(7, horizon_s=2.0, period_s=P, kind="fourier")
    assert b(0.0) == pytest.approx([1, 1, 0, 1, 0, 1, 0], abs=1e-12)
    assert b(0.125) == pytest.approx([1, 0, 1, -1, 0, 0, -1], abs=1e-12)  # theta = pi / 2
    # no step at the wrap (the Chebyshev phase option steps from T_j(1) to T_j(-1) there)
    eps = 1e-6
    assert np.max(np.abs(b(P - eps) - b(P + eps))) < 1e-4
    cheb = TimeBasis(7, horizon_s=2.0, period_s=P)
    assert np.max(np.abs(cheb(P - eps) - cheb(P + eps))) > 1.9
    # orthogonal over one period: mean of phi_i phi_j is diag(1, 1/2, ..., 1/2)
    ts = np.arange(1000) * P / 1000
    G = np.mean([np.outer(b(t), b(t)) for t in ts], axis=0)
    assert G == pytest.approx(np.diag([1.0] + [0.5] * 6), abs=1e-12)
    with pytest.raises(ValueError, match="period_s"):
        TimeBasis(7, 1.0, kind="fourier")
    with pytest.raises(ValueError, match="kind"):
        TimeBasis(7, 1.0, period_s=P, kind="legendre")


@pytest.mark.parametrize("beta,horizon", [(7, 2.5), (15, 4.0)])
def test_time_basis_values_are_chebyshev_polynomials_of_mapped_time(beta, horizon):
    """``TimeBasis(beta, T_h)(t)[n] = T_n(x)`` with ``x = 2 t / T_h - 1`` (clipped to [-1, 1]
    past the horizon), T_n from numpy's Chebyshev series ``chebval(x, e_n)``."""
    basis = TimeBasis(beta, horizon_s=horizon)
    unit = np.eye(beta)
    ts = [0.0, 0.1 * horizon, 0.3 * horizon, 0.5 * horizon, 0.77 * horizon, horizon,
          1.6 * horizon]
    for t in ts:
        x = min(2.0 * t / horizon - 1.0, 1.0)
        expected = np.array([np.polynomial.chebyshev.chebval(x, unit[n]) for n in range(beta)])
        phi = basis(t)
        assert phi.shape == (beta,)
        assert np.max(np.abs(phi - expected)) < 1e-12, (t, x, phi, expected)
    # a point where every T_n, n >= 1, differs from its neighbours: a shifted order fails
    t = 0.3 * horizon  # x = -0.4
    assert basis(t)[:3] == pytest.approx([1.0, -0.4, 2 * 0.16 - 1], abs=1e-15)


def test_periodic_chebyshev_basis_values_use_the_phase():
    """The periodic option: ``x = 2 ((t / P) mod 1) - 1``, the same T_n of numpy."""
    beta, P = 6, 0.8
    basis = TimeBasis(beta, horizon_s=4.0, period_s=P)
    unit = np.eye(beta)
    for t in (0.05, 0.3, 0.7, 1.1, 2.65):
        x = 2.0 * ((t / P) % 1.0) - 1.0
        expected = [np.polynomial.chebyshev.chebval(x, unit[n]) for n in range(beta)]
        assert basis(t) == pytest.approx(expected, abs=1e-12), (t, x)


@pytest.mark.parametrize("period, kind", [(None, "chebyshev"), (0.7, "chebyshev"),
                                          (0.7, "fourier")])
def test_precomputed_rows_equal_the_direct_evaluation_to_the_bit(period, kind):
    """``step_s``: on the grid ``t = c * step_s`` the rows of the precomputed blocks (over
    several blocks and past the horizon) equal a direct evaluation to the bit; off the grid
    the basis is evaluated directly; the rows are read-only."""
    Tc = 0.00025
    direct = TimeBasis(15, 2.0, period, kind)
    rows = TimeBasis(15, 2.0, period, kind, step_s=Tc, block=100)
    for c in list(range(0, 1000)) + list(range(9000, 9400)) + [3, 2, 1]:  # past T_h = 2 s too
        assert np.array_equal(rows(c * Tc), direct(c * Tc)), c
    t = 0.3 * Tc + 0.1  # off the grid
    assert np.array_equal(rows(t), direct(t))
    with pytest.raises(ValueError):
        rows(5 * Tc)[0] = 1.0


@pytest.mark.parametrize("kind, period", [("chebyshev", None), ("chebyshev", 0.7),
                                          ("fourier", 0.7)])
def test_rows_from_a_cycle_are_the_basis_at_each_cycle_to_the_bit(kind, period):
    step = 1e-3
    a, b = TimeBasis(9, 3.0, period, kind, step_s=step, block=100), \
        TimeBasis(9, 3.0, period, kind, step_s=step, block=100)
    for start in (0, 37, 99, 100, 250, 180):  # in the held block, at its end, past it, back
        rows = a.rows_from(start)
        assert 1 <= len(rows) <= 100 and not rows.flags.writeable
        for r in range(len(rows)):
            assert np.array_equal(rows[r], b((start + r) * step))


@pytest.mark.parametrize("kind, period", [("chebyshev", None), ("chebyshev", 0.7),
                                          ("chebyshev", 0.0123), ("fourier", 0.7),
                                          ("fourier", 0.0123)])
def test_compiled_block_arguments_are_the_python_ones_to_the_bit(kind, period):
    """The block's arguments in one compiled call (``basis_rows``) are ``math.acos`` of
    ``argument`` (Fourier: ``argument``) at each cycle's time, to the bit: before, across and
    past the horizon, blocks far out, several periods and steps."""
    for step, horizon in ((0.00025, 4.0), (0.0002, 4.0), (1e-3, 0.37)):
        b = TimeBasis(15, horizon, period, kind, step_s=step, block=512)
        for first in (0, 1, 511, 7000, 15999, 16000, 123457, 2**40):
            got = b._compiled_arguments(first)
            assert got is not None and len(got) == 512
            ts = [c * step for c in range(first, first + 512)]
            want = [b.argument(t) if kind == "fourier" else math.acos(b.argument(t))
                    for t in ts]
            assert got.tobytes() == np.array(want).tobytes(), (step, first)
