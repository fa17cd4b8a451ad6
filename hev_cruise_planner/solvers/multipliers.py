"""The multipliers of linearly dependent active constraints, which are not unique: any of lam + N c (N: a basis
of the null directions, the multiplier changes that leave stationarity unchanged) is as good. Two choices of c
for :mod:`.kkt_newton`: the least-norm one that keeps every sign of a minimum with a margin (the linearisation's,
the same whatever representative it is given), and one with all signs right (a point's, where the nearest to a
reference has a wrong sign); and how far multipliers are from complementarity. Pure NumPy/SciPy, no ROS."""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg
import scipy.optimize

from .options import MULTIPLIER_SIGN_TOL, SIGN_MARGINS

_max, _min = np.maximum.reduce, np.minimum.reduce


def complementarity(lam: np.ndarray, value: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """max |multiplier| x the distance to its bound (CasADi's signs: > 0 at the upper bound, < 0 at the lower);
    inf for a multiplier of an infinite bound."""
    upper, lower = lam > 0, lam < 0
    return max(_max(np.abs(lam) * np.where(upper, hi - value, 0.0), initial=0.0),
               _max(np.abs(lam) * np.where(lower, value - lo, 0.0), initial=0.0))


def sign_feasible_shift(signed: np.ndarray, change: np.ndarray, sense: np.ndarray) -> np.ndarray | None:
    """c with sense * (signed + change c) >= 0 everywhere, the largest margin (up to 1), or None.

    Linear programme: maximise t subject to sense_i (signed_i + change_i c) >= t, t <= 1. Solved by HiGHS
    through SciPy's ``milp`` (no integer variables): the same solution to the last bit as through ``linprog``,
    whose input handling makes it cost 1.5-2.1 ms against 1.0-1.4 ms on these programmes (about 30 x 6)."""
    k = change.shape[1]
    if k == 0:
        return None
    res = scipy.optimize.milp(np.r_[np.zeros(k), -1.0],
                              constraints=scipy.optimize.LinearConstraint(
                                  np.hstack([-(sense[:, None] * change), np.ones((sense.size, 1))]),
                                  -np.inf, sense * signed),
                              bounds=scipy.optimize.Bounds(np.full(k + 1, -np.inf), np.r_[np.full(k, np.inf), 1.0]))
    if res.status != 0 or -res.fun < -MULTIPLIER_SIGN_TOL:
        return None
    return res.x[:k]


def least_norm_shift(values: np.ndarray, change: np.ndarray, signed: np.ndarray, sense: np.ndarray) -> np.ndarray:
    """The c that minimises |values + change c| (2-norm) where every signed multiplier, sense * (values + change
    c) over the ``signed`` rows, keeps a margin: the first of SIGN_MARGINS that some c meets, the same for every
    representative ``values`` of the affine set (the minimiser is then unique); where none is met, the signs as
    given (a sign right at c = 0 stays right, one wrong by rounding gets no worse). A margin, not 0: the least-norm
    point alone sets the non-unique multipliers of held bounds to 0 (free 60 km/h: two of them), and a later
    solve's signs would then turn on rounding. Each is a least-distance programme, solved as Lawson and Hanson's
    dual non-negative least squares on the QR factors of ``change`` (full column rank), and its margins checked
    to MULTIPLIER_SIGN_TOL (IPOPT's multipliers up to 1.4e5 round the margins by 3e-12 there); c = 0 if all
    fail."""
    try:
        return _least_norm_shift(values, change, signed, sense)
    except (np.linalg.LinAlgError, ValueError, RuntimeError):   # a failed factorisation: the signs as given
        return np.zeros(change.shape[1])


def _least_norm_shift(values, change, signed, sense):
    k = change.shape[1]
    q, r = np.linalg.qr(change)
    qv = q.T @ values
    at_c0 = sense * values[signed]
    g = sense[:, None] * q[signed]                 # rows: the signed multipliers' change in z = Q^T v + R c

    def margin_ok(c, floor):
        return _min(sense * (values + change @ c)[signed] - floor, initial=np.inf) >= -MULTIPLIER_SIGN_TOL

    unconstrained = -scipy.linalg.solve_triangular(r, qv)
    for floor in (*(np.full(at_c0.size, m) for m in SIGN_MARGINS), np.minimum(at_c0, 0.0)):
        if margin_ok(unconstrained, floor):
            return unconstrained
        h = floor - at_c0 + g @ qv
        e = np.vstack([g.T, h[None, :]])
        try:
            u = scipy.optimize.nnls(e, np.r_[np.zeros(k), 1.0], maxiter=50 * e.shape[1])[0]
        except RuntimeError:                        # SciPy's iteration limit (seen at free 10-12 km/h)
            continue
        res = e @ u
        res[k] -= 1.0
        if not math.isfinite(res[k]) or abs(res[k]) < 1e-12:
            continue                                # no c meets this margin
        c = scipy.linalg.solve_triangular(r, -res[:k] / res[k] - qv)
        if margin_ok(c, floor):
            return c
    return np.zeros(k)
