"""Warm re-plans by primal-dual Newton steps on an NLP's barrier problem, at a fixed barrier parameter.

The closed-loop re-plans (:mod:`~hev_cruise_planner.planning.receding`) start from the last plan shifted by the
time elapsed, with its multipliers: a point that is nearly the new optimum. IPOPT reaches it in 2-4 iterations,
but a call costs several milliseconds beyond its NLP evaluations (its set-up, MUMPS's analysis at every call).
Newton's method on the KKT system with the active set held (:mod:`.kkt_newton`) does not converge there: IPOPT
leaves the inactive constraints of this NLP with multipliers of about mu / slack, so no threshold tells the
active ones from the others, and on the active set the KKT matrices are nearly singular.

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
the same inertia) and factorised by LAPACK's Bunch-Kaufman ``dsytrf`` at every step (dense, blocked: 130-190
rows here, 0.2 ms), with one step of iterative refinement. Its inertia must be (free variables, equality
rows, 0), the condition for the step to point to a minimum; where it is singular or not, the equality rows
get -delta on the diagonal (IPOPT's regularisation of dependent constraints: 1e-10, then 1e-8), and if that
does not help the caller falls back to IPOPT, which shifts the Hessian too. A fraction-to-boundary rule
(0.99) keeps slacks and bound multipliers positive; there is no line search.

All the vector algebra of a step (the residuals, the eliminations, the step's recovery and its lengths) is
inside three CasADi functions built once (:class:`_Evaluation`), so that a step costs two function calls
and the factorisation, not some forty NumPy operations on short vectors. A parameter set-up solved
COMPILE_AFTER_SOLVES times gets compiled copies of the two large ones (:mod:`.codegen`, compiled in the
background and swapped in at a later solve): on a flat closed-loop re-plan 20 and 17 us a call against 171
and 72 us in CasADi's virtual machine, with the same values to the last bit.

Measured on 343 re-plans captured from 120 s drives (``bench/bench_closed_loop.py``'s flat free drive at
60 km/h, its fixed-mode drive at 30 km/h, its hills drive) and re-solved from the same warm starts: Newton's
method converged in all 113 flat re-plans (median 3 steps, at most 6), 116 of 117 in fixed mode (2 steps)
and 63 of 113 on the hills, and every point it found costs at most 1.6e-9 more than IPOPT's (most cost 1e-8
to 4e-7 less: IPOPT stops at its tolerance a little earlier). Without the refinement one flat re-plan
diverged, from an error of 3e-6 (the blocked factorisation rounds differently from the unblocked one).

A point is accepted when the unscaled optimality error (stationarity in the free variables and the
slacks, equality and inequality residuals, and the complementarity products themselves, not their
distance to mu) is at most the transcription's IPOPT tolerance, within ``BARRIER_MAX_STEPS`` steps; anything else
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
from scipy.linalg import blas, lapack

from . import codegen
from .evaluation import bind, rows_cols
from .options import (
    BARRIER_MAX_GROWTH,
    BARRIER_MAX_STEPS,
    BARRIER_MU,
    BOUND_PUSH,
    COMPILE_AFTER_SOLVES,
    FRACTION_TO_BOUNDARY,
    JACOBIAN_REGULARISATIONS,
)

BARRIER_STATUS = 'Barrier_Newton_Converged'   # NLPSolution.status of a point found here

_sytrf, _sytrs, _symv = lapack.dsytrf, lapack.dsytrs, blas.dsymv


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
    """One parameter set-up's functions, evaluated from and into NumPy buffers (FunctionBuffer). The
    primal-dual point is one vector ``z`` = (x, s, lam_g, z_l, z_u, v_l, v_u): the slacks s of all rows (the
    equality rows' are their bound), the bound multipliers of the variables (z) and of the slacks (v), each
    only where that bound is finite. Three functions, all the vector algebra inside them:

    - ``initial``: the start from (x0, lam_x0, lam_g0): x moved inside its bounds, s = g(x) moved inside
      its, the bound multipliers the warm ones but at least mu / slack;
    - ``measure``: at z, f, the optimality error, the smallest of the inequality rows' barrier terms (which
      must be positive), the step's matrix scaled (D K D, the nonzeros of its lower triangle) and its
      right-hand side scaled (D b), and what ``step`` needs of the point (D, the barrier terms, the
      inequality rows' eliminated residuals and their Jacobian's nonzeros);
    - ``step``: from z and the scaled solution, the next z (the eliminated parts of the step recovered,
      the fraction-to-boundary rule for the primal and the dual step lengths).
    """

    def __init__(self, w, lam, p, f, g, st: _Structure, lbx, ubx, lbg, ubg):
        n, m = int(w.numel()), int(g.numel())
        free, eq, ineq = st.free, st.eq, st.ineq
        nf, ne, ni = free.size, eq.size, ineq.size
        lx, ux = np.flatnonzero(st.has_lx), np.flatnonzero(st.has_ux)
        lg, ug = np.flatnonzero(st.has_lg), np.flatnonzero(st.has_ug)
        self.nf, self.ne = nf, ne
        self.lx, self.ux = lx, ux
        mu = ca.SX.sym('mu')
        # --- the start
        x0, lam_x0 = ca.SX.sym('x0', n), ca.SX.sym('lam_x0', n)
        x = ca.SX(x0)
        for i in st.fixed:
            x[int(i)] = float(lbx[i])
        for i in lx:
            x[int(i)] = ca.fmax(x[int(i)], float(lbx[i] + _push(lbx[i])))
        for i in ux:
            x[int(i)] = ca.fmin(x[int(i)], float(ubx[i] - _push(ubx[i])))
        s = ca.substitute(g, w, x)
        for i in lg:
            s[int(i)] = ca.fmax(s[int(i)], float(lbg[i] + _push(lbg[i])))
        for i in ug:
            s[int(i)] = ca.fmin(s[int(i)], float(ubg[i] - _push(ubg[i])))
        for i in eq:
            s[int(i)] = float(lbg[i])
        start = ca.vertcat(x, s, lam,
                           ca.fmax(-lam_x0[lx.tolist()], mu / (x[lx.tolist()] - lbx[lx])),
                           ca.fmax(lam_x0[ux.tolist()], mu / (ubx[ux] - x[ux.tolist()])),
                           ca.fmax(-lam[lg.tolist()], mu / (s[lg.tolist()] - lbg[lg])),
                           ca.fmax(lam[ug.tolist()], mu / (ubg[ug] - s[ug.tolist()])))
        initial = ca.Function('barrier_initial', [x0, lam_x0, lam, p, mu], [start])
        # --- the point
        s, zl, zu = ca.SX.sym('s', m), ca.SX.sym('z_l', lx.size), ca.SX.sym('z_u', ux.size)
        vl, vu = ca.SX.sym('v_l', lg.size), ca.SX.sym('v_u', ug.size)
        z = ca.vertcat(w, s, lam, zl, zu, vl, vu)
        s = ca.SX(s)
        for i in eq:
            s[int(i)] = float(lbg[i])
        x_l, x_u, s_l, s_u = w[lx.tolist()], w[ux.tolist()], s[lg.tolist()], s[ug.tolist()]
        dl, du, sl, su = x_l - lbx[lx], ubx[ux] - x_u, s_l - lbg[lg], ubg[ug] - s_u     # the bounds' slacks
        lagrangian = f + ca.dot(lam, g)
        r_x = ca.gradient(lagrangian, w) - _spread(n, lx, zl) + _spread(n, ux, zu)
        r_g = g - s
        r_s = -lam - _spread(m, lg, vl) + _spread(m, ug, vu)
        parts = [ca.fabs(r_x[free.tolist()]), ca.fabs(r_g), ca.fabs(r_s[ineq.tolist()]),
                 dl * zl, du * zu, sl * vl, su * vu]
        parts = ca.vertcat(*[q for q in parts if q.numel()])
        error = ca.mmax(parts)
        total = f + ca.sum1(parts)          # NaN where any part is (mmax, like fmax, passes over NaN)
        # --- the condensed Newton system (module docstring)
        sigma_x = (_spread(n, lx, zl / dl) + _spread(n, ux, zu / du))[free.tolist()]
        sigma_s = (_spread(m, lg, vl / sl) + _spread(m, ug, vu / su))[ineq.tolist()]
        jac = ca.jacobian(g, w)
        hess = ca.hessian(lagrangian, w)[0][free.tolist(), free.tolist()]
        j_i, j_e = jac[ineq.tolist(), free.tolist()], jac[eq.tolist(), free.tolist()]
        condensed = hess + ca.diag(sigma_x) + ca.mtimes(j_i.T, ca.mtimes(ca.diag(sigma_s), j_i))
        kkt = ca.blockcat([[condensed, j_e.T], [j_e, ca.SX(ne, ne)]])
        # scaled symmetrically, D K D with D = 1 / sqrt(max(1, |K_ii|)), which has K's inertia (Sylvester's
        # law): the barrier terms of the bounds at which the point is (up to 1 / mu) otherwise make the small
        # eigenvalues of the rows they decouple smaller than the rounding, and their signs noise
        scale = ca.vertcat(1.0 / ca.sqrt(ca.fmax(1.0, ca.fabs(ca.diag(condensed)))), ca.SX.ones(ne))
        scaled = ca.tril(ca.mtimes(ca.diag(scale), ca.mtimes(kkt, ca.diag(scale))))
        # the bound multipliers' and the slacks' Newton equations eliminated
        b_x = r_x + _spread(n, lx, (dl * zl - mu) / dl) - _spread(n, ux, (du * zu - mu) / du)
        e = (-r_s - _spread(m, lg, (vl * sl - mu) / sl) + _spread(m, ug, (vu * su - mu) / su))[ineq.tolist()]
        b_g = r_g[ineq.tolist()] - e / sigma_s         # inequality rows: J_I dx - dlam_I / sigma_s = -b_g
        rhs = ca.vertcat(-(b_x[free.tolist()] + ca.mtimes(j_i.T, sigma_s * b_g)), -r_g[eq.tolist()])
        sigma_min = ca.mmin(sigma_s) if ni else ca.SX(1.0)
        aux = ca.vertcat(scale, sigma_s, b_g, e, _nonzeros(j_i))
        measure = ca.Function('barrier_measure', [z, p, mu], [f, error, total, sigma_min, scaled, scale * rhs, aux])
        # --- the step, from the scaled solution and what measure gave
        solution = ca.SX.sym('solution', nf + ne)
        scale_, sigma_s_, b_g_, e_ = (ca.SX.sym(name, size) for name, size in
                                      (('scale', nf + ne), ('sigma_s', ni), ('b_g', ni), ('e', ni)))
        j_i_ = ca.SX.sym('j_i', j_i.sparsity())
        unscaled = solution * scale_
        dx = _spread(n, free, unscaled[:nf])
        dlam_i = sigma_s_ * (ca.mtimes(j_i_, unscaled[:nf]) + b_g_)
        dlam = _spread(m, eq, unscaled[nf:]) + _spread(m, ineq, dlam_i)
        ds = _spread(m, ineq, (dlam_i + e_) / sigma_s_)
        dx_l, dx_u, ds_l, ds_u = dx[lx.tolist()], dx[ux.tolist()], ds[lg.tolist()], ds[ug.tolist()]
        dzl, dzu = (mu - dl * zl - zl * dx_l) / dl, (mu - du * zu + zu * dx_u) / du
        dvl, dvu = (mu - sl * vl - vl * ds_l) / sl, (mu - su * vu + vu * ds_u) / su
        a_p = ca.fmin(ca.fmin(_to_boundary(dl, dx_l), _to_boundary(du, -dx_u)),
                      ca.fmin(_to_boundary(sl, ds_l), _to_boundary(su, -ds_u)))
        a_d = ca.fmin(ca.fmin(_to_boundary(zl, dzl), _to_boundary(zu, dzu)),
                      ca.fmin(_to_boundary(vl, dvl), _to_boundary(vu, dvu)))
        following = z + ca.vertcat(a_p * dx, a_p * ds, a_d * dlam, a_d * dzl, a_d * dzu, a_d * dvl, a_d * dvu)
        aux_in = ca.vertcat(scale_, sigma_s_, b_g_, e_, _nonzeros(j_i_))
        step = ca.Function('barrier_step', [z, mu, solution, aux_in], [following])
        # --- the buffers
        self.x0, self.lam_x0, self.lam_g0 = np.zeros(n), np.zeros(n), np.zeros(m)
        self.z, self.p, self.mu = np.zeros(z.numel()), np.zeros(int(p.numel())), np.zeros(1)
        self.f, self.error, self.total, self.sigma_min = np.zeros(1), np.zeros(1), np.zeros(1), np.zeros(1)
        self.kkt_nz, self.rhs, self.aux = np.zeros(scaled.nnz()), np.zeros(nf + ne), np.zeros(aux.numel())
        self.solution, self.following = np.zeros(nf + ne), np.zeros(z.numel())
        self.initial = bind(initial, (self.x0, self.lam_x0, self.lam_g0, self.p, self.mu), (self.z,))
        self._bind_measure(measure)
        self._bind_step(step)
        self._keep = (initial, measure, step)
        self.solves = 0
        self._pending: dict = {}            # name -> compiled copy, from the compiling thread
        k = nf + ne
        rows, cols = rows_cols(scaled.sparsity())
        self.kkt_flat = np.zeros(k * k)            # column-major (LAPACK's order): entry (r, c) at r + c k
        self.kkt = self.kkt_flat.reshape((k, k), order='F')
        self.kkt_index = rows + cols * k
        self.lwork = max(1, int(lapack.dsytrf_lwork(k, lower=1)[0]))    # the blocked factorisation's

    def _bind_measure(self, function: ca.Function) -> None:
        self.measure = bind(function, (self.z, self.p, self.mu),
                             (self.f, self.error, self.total, self.sigma_min, self.kkt_nz, self.rhs, self.aux))
        self.measure_function = function

    def _bind_step(self, function: ca.Function) -> None:
        self.step = bind(function, (self.z, self.mu, self.solution, self.aux), (self.following,))
        self.step_function = function

    def count_solve(self) -> None:
        """Called at the start of each solve: takes a compiled copy of ``measure`` and ``step`` that is ready,
        and asks for them (:func:`.codegen.compiled_later`) at the COMPILE_AFTER_SOLVES-th solve."""
        self.solves += 1
        if self._pending:
            for name, function in list(self._pending.items()):
                (self._bind_measure if name == 'measure' else self._bind_step)(function)
                del self._pending[name]
        if self.solves == COMPILE_AFTER_SOLVES:
            codegen.compiled_later(self.measure_function, lambda f: self._pending.__setitem__('measure', f))
            codegen.compiled_later(self.step_function, lambda f: self._pending.__setitem__('step', f))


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
        bounds = (self.lbx, self.ubx, self.lbg, self.ubg)
        self._full = _Evaluation(w, lam, p, f, g, st, *bounds)
        self._often_zero = np.asarray([] if often_zero is None else often_zero, dtype=np.intp)
        self._reduced = None
        if self._often_zero.size:
            zeroed = ca.SX(p)
            for i in self._often_zero:
                zeroed[int(i)] = 0.0
            f0, g0 = ca.substitute([f, g], [p], [zeroed])
            self._reduced = _Evaluation(w, lam, p, f0, g0, st, *bounds)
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
        ev.x0[:], ev.lam_x0[:], ev.lam_g0[:] = x0, lam_x0, lam_g0
        if not all(np.isfinite(a).all() for a in (ev.x0, ev.lam_x0, ev.lam_g0, p)):
            self.last_failure = 'non-finite values'
            return None
        ev.p[:] = p
        ev.mu[0] = mu
        ev.count_solve()
        ev.initial()
        nf, ne = ev.nf, ev.ne
        equality_diagonal = np.arange(nf, nf + ne)
        best = np.inf
        for step in range(BARRIER_MAX_STEPS + 1):
            ev.measure()
            error = float(ev.error[0])
            if not np.isfinite(ev.total[0]):
                self.last_failure = 'non-finite values'
                return None
            if error <= tol:
                return self._result(ev, step)
            if step == BARRIER_MAX_STEPS:
                self.last_failure = f'no convergence in {BARRIER_MAX_STEPS} steps (error {error:.1e})'
                return None
            if error > BARRIER_MAX_GROWTH * best:
                self.last_failure = f'divergence (error {error:.1e})'
                return None
            best = min(best, error)
            if time.perf_counter() > deadline:
                self.last_failure = 'deadline'
                return None
            if not ev.sigma_min[0] > 0.0:
                self.last_failure = 'an inequality row without a bound'
                return None
            ev.kkt_flat[ev.kkt_index] = ev.kkt_nz
            for delta in JACOBIAN_REGULARISATIONS:
                ev.kkt[equality_diagonal, equality_diagonal] = -delta      # the equality rows' scale is 1
                lu, ipiv, info = _sytrf(ev.kkt, lower=1, lwork=ev.lwork)
                if info == 0 and _inertia(lu, ipiv) == (nf, ne):
                    break
            else:
                self.last_failure = 'singular KKT matrix' if info else 'KKT matrix of the wrong inertia'
                return None
            solution, info = _sytrs(lu, ipiv, ev.rhs, lower=1)
            if info != 0:
                self.last_failure = 'singular KKT matrix'
                return None
            # one step of iterative refinement (as IPOPT's): near the solution the matrix is ill-conditioned
            correction, info = _sytrs(lu, ipiv, ev.rhs - _symv(1.0, ev.kkt, solution, lower=1), lower=1)
            solution += correction
            ev.solution[:] = solution
            ev.step()
            ev.z[:] = ev.following
        return None                                        # not reached

    def _result(self, ev: _Evaluation, steps: int) -> BarrierResult:
        n, m, z = self.n, self.m, ev.z
        lam_x = np.zeros(n)
        lower = z[n + 2 * m:n + 2 * m + ev.lx.size]
        lam_x[ev.ux] = z[n + 2 * m + ev.lx.size:n + 2 * m + ev.lx.size + ev.ux.size]
        lam_x[ev.lx] -= lower
        return BarrierResult(z[:n].copy(), lam_x, z[n + m:n + 2 * m].copy(), float(ev.f[0]), steps)


def _push(bound):
    return BOUND_PUSH * np.maximum(1.0, np.abs(bound))


def _spread(size: int, index, values) -> ca.SX:
    """A vector of ``size`` (SX): ``values`` at ``index``, structural zeros elsewhere."""
    out = ca.SX(size, 1)
    for k, i in enumerate(np.asarray(index).tolist()):
        out[i] = values[k]
    return out


def _nonzeros(a: ca.SX) -> ca.SX:
    """The structural nonzeros of a matrix as a column (SX), in CasADi's order."""
    return ca.vertcat(*a.nonzeros()) if a.nnz() else ca.SX(0, 1)


def _to_boundary(value: ca.SX, change: ca.SX) -> ca.SX:
    """The largest step in (0, 1] that keeps ``value + step * change`` at least 1 - 0.99 of ``value`` (SX)."""
    if value.numel() == 0:
        return ca.SX(1.0)
    return ca.fmin(1.0, ca.mmin(ca.if_else(change < 0.0, -FRACTION_TO_BOUNDARY * value / change, 1.0)))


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
