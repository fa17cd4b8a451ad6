"""Legendre-Gauss-Lobatto (LGL) nodes, quadrature weights, differentiation matrix and interpolation.

Paper Section III (b)-(d), eqs. (18), (19) and (22). ``n_points`` is the number of collocation points of a
phase, N + 1 in the paper's notation (the paper uses 15 per phase).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from numpy.polynomial import legendre


@lru_cache(maxsize=64)
def _lgl(n_points: int):
    if n_points < 2:
        raise ValueError('an LGL grid needs at least 2 points')
    n = n_points - 1  # polynomial degree N
    coeffs = np.zeros(n + 1)
    coeffs[n] = 1.0
    interior = legendre.legroots(legendre.legder(coeffs)) if n > 1 else np.array([])
    # Newton polish of the interior roots of P_N'
    for _ in range(3):
        if interior.size:
            d1 = legendre.legval(interior, legendre.legder(coeffs))
            d2 = legendre.legval(interior, legendre.legder(coeffs, 2))
            interior = interior - d1 / d2
    tau = np.concatenate(([-1.0], np.sort(interior), [1.0]))
    pn = legendre.legval(tau, coeffs)
    weights = 2.0 / (n * (n + 1) * pn ** 2)          # eq. (22)
    # Standard LGL differentiation matrix (eq. 19)
    diff = np.zeros((n_points, n_points))
    for k in range(n_points):
        for i in range(n_points):
            if k != i:
                diff[k, i] = pn[k] / (pn[i] * (tau[k] - tau[i]))
    # Diagonal: -N(N+1)/4 at tau = -1, N(N+1)/4 at tau = 1 and 0 inside in exact arithmetic; taken as the
    # negative row sum ("negative sum trick"), which equals those values and makes D 1 = 0 to rounding.
    np.fill_diagonal(diff, -diff.sum(axis=1))
    for arr in (tau, weights, diff):
        arr.setflags(write=False)
    return tau, weights, diff


def lgl_nodes(n_points: int) -> np.ndarray:
    """LGL points on [-1, 1]: -1, 1 and the roots of P_N'(tau), ascending."""
    return _lgl(n_points)[0]


def lgl_weights(n_points: int) -> np.ndarray:
    """Quadrature weights w_k = 2 / (N (N + 1) P_N(tau_k)^2), eq. (22); exact to degree 2N - 1."""
    return _lgl(n_points)[1]


def lgl_diff_matrix(n_points: int) -> np.ndarray:
    """D with (D f)(tau_k) = f'(tau_k) for every polynomial f of degree <= N, eq. (19)."""
    return _lgl(n_points)[2]


def barycentric_weights(nodes: np.ndarray) -> np.ndarray:
    diff = nodes[:, None] - nodes[None, :]
    np.fill_diagonal(diff, 1.0)
    return 1.0 / diff.prod(axis=1)


_WEIGHTS: dict = {}          # the nodes' bytes -> their barycentric weights (a few node sets are ever used)


def _weights_of(nodes: np.ndarray) -> np.ndarray:
    key = nodes.tobytes()
    weights = _WEIGHTS.get(key)
    if weights is None:
        if len(_WEIGHTS) >= 64:
            _WEIGHTS.clear()
        weights = _WEIGHTS[key] = barycentric_weights(nodes)
        weights.setflags(write=False)
    return weights


def lagrange_basis(nodes: np.ndarray, tau) -> np.ndarray:
    """The Lagrange basis polynomials of ``nodes`` at tau, one row per tau (barycentric formula): the
    interpolant through (nodes, values) at tau is ``lagrange_basis(nodes, tau) @ values``, eq. (18)."""
    tau = np.atleast_1d(np.asarray(tau, dtype=float))
    nodes = np.asarray(nodes, dtype=float)
    bw = _weights_of(nodes)
    delta = tau[:, None] - nodes[None, :]
    exact = np.abs(delta) <= 1e-15           # a tau on a node: that node's value
    on_node = exact.any()
    if on_node:
        delta[exact] = 1.0
    terms = bw[None, :] / delta
    basis = terms / terms.sum(axis=1, keepdims=True)
    if on_node:
        rows, cols = np.nonzero(exact)
        basis[rows] = 0.0
        basis[rows, cols] = 1.0
    return basis


def lagrange_interpolate(nodes: np.ndarray, values: np.ndarray, tau) -> np.ndarray:
    """Evaluate the Lagrange interpolant through (nodes, values) at tau, eq. (18).

    ``values`` may have shape (n,) or (n, m); the barycentric formula is used for stability. The nodes'
    weights are computed once per set of nodes (the closed loop interpolates a dozen times a re-plan).
    """
    return lagrange_basis(nodes, tau) @ np.asarray(values, dtype=float)
