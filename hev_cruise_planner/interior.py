"""Warm re-plans by primal-dual Newton steps on an NLP's barrier problem, at a fixed barrier parameter.

The closed-loop re-plans (:mod:`.horizon`) start from the last plan shifted by the time elapsed, with its
multipliers: a point that is nearly the new optimum. IPOPT reaches it in 2-4 iterations, but a call costs
several milliseconds beyond its NLP evaluations (its set-up, MUMPS's analysis at every call). Newton's
method on the KKT system with the active set held (:mod:`.newton`) does not converge there: IPOPT leaves the
inactive constraints of this NLP with multipliers of about mu / slack, so no threshold tells the active
ones from the others, and on the active set the KKT matrices are nearly singular.

This module takes IPOPT's own path instead, without its overheads: the same primal-dual interior-point
Newton step, at a barrier parameter mu held at ``BARRIER_MU`` (no barrier updates: the start is already
near the central path's end), on the problem

    min f(x; p)   s.t.   g(x; p) - s = 0 (inequality rows),   g(x; p) = b (equality rows),
                         lbx <= x <= ubx,   lbg <= s <= ubg,

whose perturbed KKT conditions (complementarity products = mu) are smooth: no active set is guessed. The
slacks' and bounds' multipliers are eliminated (their Newton equations are diagonal), and so are the
inequality rows' multipliers, which leaves the symmetric indefinite matrix

    [ W + Sigma_x + J_I' Sigma_s J_I    J_E' ]
    [ J_E                               0    ]

over the free variables and the equality rows, scaled symmetrically (D K D, D = 1 / sqrt(max(1, |K_ii|)):
the same inertia) and factorised by LAPACK's Bunch-Kaufman ``dsytrf`` at every step (dense: 130-190 rows
here). Its inertia must be (free variables, equality rows, 0), the condition for the step to point to a
minimum; where it is singular or not, the equality rows get -delta on the diagonal (IPOPT's
regularisation of dependent constraints: 1e-10, then 1e-8), and if that does not help the caller falls
back to IPOPT, which shifts the Hessian too. A fraction-to-boundary rule (0.99) keeps slacks and bound
multipliers positive; there is no line search.

Measured on 343 re-plans captured from 120 s drives (``bench/bench_closed_loop.py``'s flat free drive at
60 km/h, its fixed-mode drive at 30 km/h, its hills drive) and re-solved from the same warm starts: Newton's
method converged in all 113 flat re-plans (median 3 steps, at most 7), 116 of 117 in fixed mode (2 steps)
and 63 of 113 on the hills, and every point it found costs at most 1.6e-9 more than IPOPT's (most cost 1e-8
to 4e-7 less: IPOPT stops at its tolerance a little earlier).

A point is accepted when the unscaled optimality error (stationarity in the free variables and the
slacks, equality and inequality residuals, and the complementarity products themselves, not their
distance to mu) is at most the transcription's IPOPT tolerance, within ``MAX_STEPS`` steps; anything else
(no convergence, a singular matrix, wrong inertia, non-finite values, a deadline) gives ``None`` and the
caller solves with IPOPT as before. The point is then checked like any other (forward simulation).

Parameters that are often all zero (the closed-loop grade preview on a flat road) may be named: when they
are all zero at a call, the NLP functions with those parameters substituted by zero are evaluated, which
gives the same values (CasADi drops the terms multiplied by an exact zero) at a fraction of the cost.

Pure CasADi/NumPy/SciPy, no ROS.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import casadi as ca
import numpy as np
from scipy.linalg import lapack

from .newton import _bind, _rows_cols

BARRIER_STATUS = 'Barrier_Newton_Converged'   # NLPSolution.status of a point found here
BARRIER_MU = 1e-9           # the barrier parameter held (IPOPT's warm solver starts at 1e-8, ends near 1e-9)
FRACTION_TO_BOUNDARY = 0.99
BOUND_PUSH = 1e-9           # a start on a bound is moved this far inside (x max(1, |bound|)), as IPOPT's
MAX_STEPS = 8               # IPOPT's warm start takes 2-4 iterations from these starts; more: a far start
# -delta on the equality rows' diagonal, in turn, until the matrix is nonsingular with the inertia of a
# minimum (IPOPT's regularisation of dependent constraints; it limits a step's accuracy on those rows to about
# delta times the multipliers' change, so none first)
JACOBIAN_REGULARISATIONS = (0.0, 1e-10, 1e-8)
MAX_GROWTH = 1e3            # give up when a step multiplies the optimality error by more than this

_sytrf, _sytrs = lapack.dsytrf, lapack.dsytrs
_max, _min = np.maximum.reduce, np.minimum.reduce


@dataclass
class BarrierResult:
    x: np.ndarray
    lam_x: np.ndarray         # CasADi's convention: upper-bound multipliers positive, lower negative
    lam_g: np.ndarray
    f: float
    steps: int


class _Structure:
    """Which variables are free, which rows are equalities, which bounds are finite."""

    def __init__(self, lbx, ubx, lbg, ubg):
        fixed = lbx == ubx
        eq = lbg == ubg
        self.free, self.fixed = np.flatnonzero(~fixed), np.flatnonzero(fixed)
        self.eq, self.ineq = np.flatnonzero(eq), np.flatnonzero(~eq)
        self.has_lx, self.has_ux = np.isfinite(lbx) & ~fixed, np.isfinite(ubx) & ~fixed
        self.has_lg, self.has_ug = np.isfinite(lbg) & ~eq, np.isfinite(ubg) & ~eq


class _Evaluation:
    """The NLP functions of one parameter set-up, evaluated into NumPy buffers: the residual (f, the
    gradient of the Lagrangian, g) and the step's matrix, the condensed KKT matrix of the module docstring
    (its lower triangle, scattered into a dense array), with the constraint Jacobian."""

    def __init__(self, w, lam, p, f, g, st: _Structure):
        n, m = int(w.numel()), int(g.numel())
        nf, ne = st.free.size, st.eq.size
        sigma_x, sigma_s = ca.SX.sym('sigma_x', nf), ca.SX.sym('sigma_s', st.ineq.size)
        lagrangian = f + ca.dot(lam, g)
        jac = ca.jacobian(g, w)
        free, eq, ineq = st.free.tolist(), st.eq.tolist(), st.ineq.tolist()
        hess = ca.hessian(lagrangian, w)[0][free, free]
        j_i, j_e = jac[ineq, free], jac[eq, free]
        condensed = hess + ca.diag(sigma_x) + ca.mtimes(j_i.T, ca.mtimes(ca.diag(sigma_s), j_i))
        kkt = ca.tril(ca.blockcat([[condensed, j_e.T], [j_e, ca.SX(ne, ne)]]))
        self.x, self.lam, self.p = np.zeros(n), np.zeros(m), np.zeros(int(p.numel()))
        self.sigma_x, self.sigma_s = np.zeros(nf), np.zeros(st.ineq.size)
        self.f, self.grad_l, self.g = np.zeros(1), np.zeros(n), np.zeros(m)
        self.kkt_nz, self.jac_nz = np.zeros(kkt.nnz()), np.zeros(jac.nnz())
        residual = ca.Function('barrier_residual', [w, lam, p], [f, ca.gradient(lagrangian, w), g])
        matrices = ca.Function('barrier_matrices', [w, lam, p, sigma_x, sigma_s], [kkt, jac])
        self.residual = _bind(residual, (self.x, self.lam, self.p), (self.f, self.grad_l, self.g))
        self.matrices = _bind(matrices, (self.x, self.lam, self.p, self.sigma_x, self.sigma_s),
                              (self.kkt_nz, self.jac_nz))
        self._keep = (residual, matrices)
        k = nf + ne
        rows, cols = _rows_cols(kkt.sparsity())
        self.kkt_flat = np.zeros(k * k)            # column-major (LAPACK's order): entry (r, c) at r + c k
        self.kkt = self.kkt_flat.reshape((k, k), order='F')
        self.kkt_index = rows + cols * k
        rows, cols = _rows_cols(jac.sparsity())
        self.jac_flat = np.zeros(m * n)
        self.jac = self.jac_flat.reshape((m, n))
        self.jac_index = rows * n + cols


class BarrierNewton:
    """Primal-dual Newton steps at a fixed barrier parameter on one NLP ``{'x', 'f', 'g', 'p'}`` (SX) with
    bounds. Built once per transcription (the Hessian of the Lagrangian and the condensed matrix,
    symbolically); one call at a time per object (the evaluation buffers are shared)."""

    def __init__(self, nlp: dict, lbx, ubx, lbg, ubg, often_zero=None):
        w, p, f, g = nlp['x'], nlp['p'], nlp['f'], nlp['g']
        self.n, self.m = int(w.numel()), int(g.numel())
        self.lbx, self.ubx = np.asarray(lbx, float), np.asarray(ubx, float)
        self.lbg, self.ubg = np.asarray(lbg, float), np.asarray(ubg, float)
        self.structure = st = _Structure(self.lbx, self.ubx, self.lbg, self.ubg)
        lam = ca.SX.sym('lam_g', self.m)
        self._full = _Evaluation(w, lam, p, f, g, st)
        self._often_zero = np.asarray([] if often_zero is None else often_zero, dtype=np.intp)
        self._reduced = None
        if self._often_zero.size:
            zeroed = ca.SX(p)
            for i in self._often_zero:
                zeroed[int(i)] = 0.0
            f0, g0 = ca.substitute([f, g], [p], [zeroed])
            self._reduced = _Evaluation(w, lam, p, f0, g0, st)
        self.last_failure = ''

    def _evaluation(self, p: np.ndarray) -> _Evaluation:
        if self._reduced is not None and not np.any(p[self._often_zero]):
            return self._reduced
        return self._full

    def solve(self, x0, lam_x0, lam_g0, p, tol: float, mu: float = BARRIER_MU,
              deadline: float = float('inf')) -> BarrierResult | None:
        """From the primal-dual point (x0, lam_x0, lam_g0) at parameters p: the KKT point found, or None
        (``last_failure`` says why). ``tol`` must exceed ``mu``: the complementarity products are mu at the
        barrier problem's solution, and the error measures them, not their distance to mu."""
        if not tol > mu:
            raise ValueError(f'tolerance {tol!r} not above the barrier parameter {mu!r}')
        p = np.asarray(p, float)
        ev = self._evaluation(p)
        ev.p[:] = p
        st = self.structure
        lbx, ubx, lbg, ubg = self.lbx, self.ubx, self.lbg, self.ubg
        has_lx, has_ux, has_lg, has_ug = st.has_lx, st.has_ux, st.has_lg, st.has_ug
        free, eq, ineq = st.free, st.eq, st.ineq
        nf, ne = free.size, eq.size
        with np.errstate(invalid='ignore'):           # inf - inf where there is no bound (masked out)
            push_lx, push_ux = lbx + _push(lbx), ubx - _push(ubx)
            push_lg, push_ug = lbg + _push(lbg), ubg - _push(ubg)
        x = np.array(x0, float)
        x[st.fixed] = lbx[st.fixed]
        x = np.where(has_lx, np.maximum(x, push_lx), x)
        x = np.where(has_ux, np.minimum(x, push_ux), x)
        lam = np.array(lam_g0, float)
        lam_x0 = np.asarray(lam_x0, float)
        ev.x[:] = x
        ev.lam[:] = lam
        ev.residual()
        s = np.where(has_lg, np.maximum(ev.g, push_lg), ev.g)
        s = np.where(has_ug, np.minimum(s, push_ug), s)
        s[eq] = lbg[eq]
        # the bounds' slacks (1 where there is no bound) and multipliers: the warm ones, at least mu / slack
        dl, du = np.where(has_lx, x - lbx, 1.0), np.where(has_ux, ubx - x, 1.0)
        sl, su = np.where(has_lg, s - lbg, 1.0), np.where(has_ug, ubg - s, 1.0)
        zl = np.where(has_lx, np.maximum(-lam_x0, mu / dl), 0.0)
        zu = np.where(has_ux, np.maximum(lam_x0, mu / du), 0.0)
        vl = np.where(has_lg, np.maximum(-lam, mu / sl), 0.0)
        vu = np.where(has_ug, np.maximum(lam, mu / su), 0.0)
        dx, dlam, ds = np.zeros(self.n), np.zeros(self.m), np.zeros(self.m)
        best = np.inf
        equality_diagonal = np.arange(nf, nf + ne)
        for step in range(MAX_STEPS + 1):
            if step:
                ev.x[:] = x
                ev.lam[:] = lam
                ev.residual()
            r_x = ev.grad_l - zl + zu
            r_g = ev.g - s                                 # s is b on the equality rows
            r_s = -lam - vl + vu
            r_s[eq] = 0.0
            error = max(_max(np.abs(r_x[free])), _max(np.abs(r_g)), _max(np.abs(r_s)),
                        _max(dl * zl), _max(du * zu), _max(sl * vl), _max(su * vu))
            if not np.isfinite(error):
                self.last_failure = 'non-finite values'
                return None
            if error <= tol:
                return BarrierResult(x, zu - zl, lam, float(ev.f[0]), step)
            if step == MAX_STEPS:
                self.last_failure = f'no convergence in {MAX_STEPS} steps (error {error:.1e})'
                return None
            if error > MAX_GROWTH * best:
                self.last_failure = f'divergence (error {error:.1e})'
                return None
            best = min(best, error)
            if time.perf_counter() > deadline:
                self.last_failure = 'deadline'
                return None
            # the condensed Newton system (module docstring)
            sigma_x = np.where(has_lx, zl / dl, 0.0) + np.where(has_ux, zu / du, 0.0)
            sigma_s = (np.where(has_lg, vl / sl, 0.0) + np.where(has_ug, vu / su, 0.0))[ineq]
            if not np.all(sigma_s > 0.0):
                self.last_failure = 'an inequality row without a bound'
                return None
            ev.sigma_x[:] = sigma_x[free]
            ev.sigma_s[:] = sigma_s
            ev.matrices()
            ev.kkt_flat[ev.kkt_index] = ev.kkt_nz
            ev.jac_flat[ev.jac_index] = ev.jac_nz
            j_i = ev.jac[ineq][:, free]
            # the bound multipliers' and the slacks' Newton equations eliminated
            b_x = r_x + np.where(has_lx, (dl * zl - mu) / dl, 0.0) - np.where(has_ux, (du * zu - mu) / du, 0.0)
            e = (-r_s - np.where(has_lg, (vl * sl - mu) / sl, 0.0)
                 + np.where(has_ug, (vu * su - mu) / su, 0.0))[ineq]
            b_g = r_g[ineq] - e / sigma_s                # inequality rows: J_I dx - dlam_I / sigma_s = -b_g
            rhs = np.concatenate((-(b_x[free] + j_i.T @ (sigma_s * b_g)), -r_g[eq]))
            # scaled symmetrically, D K D with D = 1 / sqrt(max(1, |K_ii|)), which has K's inertia (Sylvester's
            # law): the barrier terms of the bounds at which the point is (up to 1 / mu) otherwise make the
            # small eigenvalues of the rows they decouple smaller than the rounding, and their signs noise
            scale = 1.0 / np.sqrt(np.maximum(1.0, np.abs(np.diagonal(ev.kkt))))
            scaled = ev.kkt * scale[:, None] * scale[None, :]
            for delta in JACOBIAN_REGULARISATIONS:
                scaled[equality_diagonal, equality_diagonal] = -delta       # the equality rows' scale is 1
                lu, ipiv, info = _sytrf(scaled, lower=1)
                if info == 0 and _inertia(lu, ipiv) == (nf, ne):
                    break
            else:
                self.last_failure = 'singular KKT matrix' if info else 'KKT matrix of the wrong inertia'
                return None
            solution, info = _sytrs(lu, ipiv, scale * rhs, lower=1)
            if info != 0:
                self.last_failure = 'singular KKT matrix'
                return None
            solution *= scale
            dx[free] = solution[:nf]
            dlam[eq] = solution[nf:]
            dlam[ineq] = sigma_s * (j_i @ solution[:nf] + b_g)
            ds[ineq] = (dlam[ineq] + e) / sigma_s
            dzl = np.where(has_lx, (mu - dl * zl - zl * dx) / dl, 0.0)
            dzu = np.where(has_ux, (mu - du * zu + zu * dx) / du, 0.0)
            dvl = np.where(has_lg, (mu - sl * vl - vl * ds) / sl, 0.0)
            dvu = np.where(has_ug, (mu - su * vu + vu * ds) / su, 0.0)
            a_p = min(_step_to_boundary(dl, dx, has_lx), _step_to_boundary(du, -dx, has_ux),
                      _step_to_boundary(sl, ds, has_lg), _step_to_boundary(su, -ds, has_ug))
            a_d = min(_step_to_boundary(zl, dzl, has_lx), _step_to_boundary(zu, dzu, has_ux),
                      _step_to_boundary(vl, dvl, has_lg), _step_to_boundary(vu, dvu, has_ug))
            x = x + a_p * dx
            s = s + a_p * ds
            dl, du = np.where(has_lx, x - lbx, 1.0), np.where(has_ux, ubx - x, 1.0)
            sl, su = np.where(has_lg, s - lbg, 1.0), np.where(has_ug, ubg - s, 1.0)
            lam = lam + a_d * dlam
            zl, zu, vl, vu = zl + a_d * dzl, zu + a_d * dzu, vl + a_d * dvl, vu + a_d * dvu
        return None                                        # not reached


def _push(bound: np.ndarray) -> np.ndarray:
    return BOUND_PUSH * np.maximum(1.0, np.abs(bound))


def _step_to_boundary(value: np.ndarray, change: np.ndarray, mask: np.ndarray) -> float:
    """The largest step in (0, 1] that keeps ``value + step * change`` at least 1 - 0.99 of ``value``."""
    shrinking = mask & (change < 0.0)
    if not shrinking.any():
        return 1.0
    return min(1.0, float(_min(-FRACTION_TO_BOUNDARY * value[shrinking] / change[shrinking])))


def _inertia(lu: np.ndarray, ipiv: np.ndarray) -> tuple[int, int]:
    """(positive, negative) eigenvalues of a symmetric matrix from its Bunch-Kaufman factors (``dsytrf``,
    lower triangle): by Sylvester's law of inertia, those of the block-diagonal D (1x1 blocks where the
    pivot index is positive, 2x2 blocks on two rows whose indices are negative); zeros count as neither."""
    d = np.diagonal(lu)
    single = ipiv > 0
    positive, negative = int(np.count_nonzero(d[single] > 0.0)), int(np.count_nonzero(d[single] < 0.0))
    first = np.flatnonzero(~single)[::2]                 # the first row of each 2x2 block
    if first.size:
        a, c, b = d[first], d[first + 1], lu[first + 1, first]
        det = a * c - b * b
        indefinite = det < 0.0
        positive += int(np.count_nonzero(indefinite)) + 2 * int(np.count_nonzero((det > 0.0) & (a > 0.0)))
        negative += int(np.count_nonzero(indefinite)) + 2 * int(np.count_nonzero((det > 0.0) & (a < 0.0)))
    return positive, negative
