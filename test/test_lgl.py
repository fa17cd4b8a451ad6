"""LGL nodes, weights, differentiation matrix and interpolation (paper eqs. 18, 19, 22)."""

import numpy as np
import pytest
from numpy.polynomial import legendre

from hev_cruise_planner.ocp.lgl import lagrange_interpolate, lgl_diff_matrix, lgl_nodes, lgl_weights


def test_published_five_point_rule():
    # N = 4 (5 points): nodes 0, +-sqrt(3/7), +-1; weights 32/45, 49/90, 1/10 (Abramowitz & Stegun 25.4.32)
    tau, w = lgl_nodes(5), lgl_weights(5)
    np.testing.assert_allclose(tau, [-1, -np.sqrt(3 / 7), 0, np.sqrt(3 / 7), 1], atol=1e-15)
    np.testing.assert_allclose(w, [1 / 10, 49 / 90, 32 / 45, 49 / 90, 1 / 10], rtol=1e-14)


def test_published_six_point_rule():
    # N = 5: interior nodes +-sqrt(1/3 -+ 2 sqrt(7)/21), weights (14 -+ sqrt 7)/30 and 1/15 at the ends
    inner = np.sqrt(1 / 3 - 2 * np.sqrt(7) / 21)
    outer = np.sqrt(1 / 3 + 2 * np.sqrt(7) / 21)
    np.testing.assert_allclose(lgl_nodes(6), [-1, -outer, -inner, inner, outer, 1], atol=1e-15)
    np.testing.assert_allclose(lgl_weights(6), [1 / 15, (14 - np.sqrt(7)) / 30, (14 + np.sqrt(7)) / 30,
                                                (14 + np.sqrt(7)) / 30, (14 - np.sqrt(7)) / 30, 1 / 15],
                               rtol=1e-14)


@pytest.mark.parametrize('n_points', [3, 5, 8, 15, 16, 30])
def test_nodes_are_roots_of_legendre_derivative(n_points):
    tau = lgl_nodes(n_points)
    c = np.zeros(n_points)
    c[-1] = 1.0
    assert tau[0] == -1.0 and tau[-1] == 1.0 and np.all(np.diff(tau) > 0)
    np.testing.assert_allclose(legendre.legval(tau[1:-1], legendre.legder(c)), 0.0, atol=1e-10)


@pytest.mark.parametrize('n_points', [3, 5, 8, 15, 30])
def test_quadrature_exact_up_to_degree_2n_minus_1(n_points):
    n = n_points - 1
    tau, w = lgl_nodes(n_points), lgl_weights(n_points)
    for degree in range(0, 2 * n):
        exact = 0.0 if degree % 2 else 2.0 / (degree + 1)
        assert abs(np.dot(w, tau ** degree) - exact) < 1e-13, degree
    if n_points <= 8:  # and not exact at degree 2N (a Lobatto rule is exact to 2N - 1 only)
        assert abs(np.dot(w, tau ** (2 * n)) - 2.0 / (2 * n + 1)) > 1e-8


@pytest.mark.parametrize('n_points', [3, 5, 8, 15, 30])
def test_differentiation_exact_up_to_degree_n(n_points):
    n = n_points - 1
    tau, D = lgl_nodes(n_points), lgl_diff_matrix(n_points)
    rng = np.random.default_rng(n_points)
    coeffs = rng.normal(size=n + 1)               # a random polynomial of degree N
    f = np.polyval(coeffs, tau)
    df = np.polyval(np.polyder(coeffs), tau)
    np.testing.assert_allclose(D @ f, df, atol=1e-9 * max(1.0, np.abs(df).max()))
    np.testing.assert_allclose(D @ np.ones(n_points), 0.0, atol=1e-12)   # rows sum to zero
    np.testing.assert_allclose([D[0, 0], D[-1, -1]], [-n * (n + 1) / 4, n * (n + 1) / 4], rtol=1e-10)


def test_interpolation_reproduces_polynomials_and_nodes():
    tau = lgl_nodes(15)
    coeffs = np.arange(1.0, 16.0) / 10.0
    x = np.linspace(-1, 1, 101)
    np.testing.assert_allclose(lagrange_interpolate(tau, np.polyval(coeffs, tau), x), np.polyval(coeffs, x),
                               rtol=1e-11, atol=1e-11)
    values = np.column_stack([np.sin(tau), np.cos(tau)])
    np.testing.assert_allclose(lagrange_interpolate(tau, values, tau), values, atol=0)


def test_too_few_points_rejected():
    with pytest.raises(ValueError):
        lgl_nodes(1)
