"""Warm re-plans by Newton's method on the KKT conditions of a transcription, its active set held fixed.

A re-plan near a previous optimum (the target moved by a few km/h, the SOC by a few points, a seed of the
library nearby) has the same active set as that optimum: the same engine-off and battery-unused bounds, the
same binding path constraints. On that active set the KKT conditions are a square system of equations in
the free variables and the multipliers of the active constraints,

    grad f(x; p) + J_A(x; p)^T lam_A = 0        (stationarity in the free variables)
    g_A(x; p) = b_A                            (active constraints at their bounds)

which Newton's method solves in a few steps, without an interior-point method's barrier. Here it is a chord
method: the KKT matrix is factorised once, at a previous optimum (:meth:`KKTNewton.linearize`, about as
costly as one IPOPT iteration), and that factorisation serves every later re-plan near it; each step costs
one evaluation of the residual and one back-substitution. The first step from the previous optimum at the
new parameters is the tangential predictor (the parametric sensitivity of the KKT point times the change of
the parameters); the following ones correct it. The steps converge to the KKT point of the exact NLP (the
residual is always the exact one; only the matrix is from the linearisation point), to KKT_TOL, the stationarity
rows over IPOPT's dual scaling s_d. The multipliers are the least-norm ones with the signs of a minimum (see
below), so s_d is 1 at the optima measured; where the steps stall near the solution all the same (KKT_STALL_RATIO)
the matrix is factorised once more, at that iterate, and they go on with it.

The result is accepted only as a KKT point of the full problem: every inactive bound and constraint must
hold, and every active multiplier must have the sign of a minimum. Anything else (the active set changed,
slow contraction, a deadline) gives ``None`` and the caller solves with IPOPT as before; the planner then
checks the point like any other (forward simulation, the mechanism's bound). The active constraints
of this problem are often linearly dependent (a phase whose battery is unused has its SOC fixed by both the
defects and the boundary conditions); the linearisation keeps a largest independent subset (QR with column
pivoting of their Jacobian) and checks the others at the end like the inactive ones. A regularised matrix
(IPOPT's remedy) would do for full Newton steps but not for a chord method: its inverse amplifies every
change of the Jacobian in the dependent directions by 1/delta, and the steps stall. The multipliers of dependent
constraints are not unique, and IPOPT's depend on the BLAS kernel and can be huge along the null directions (free
95 km/h: up to 1.2e5, against 10 for the least-norm ones): the linearisation takes the least-norm
multipliers that keep every sign of a minimum with a margin (:func:`~.multipliers.least_norm_shift`), the same
whatever representative it is given, and forms its Hessian with them. On IPOPT's the stationarity rows summed
terms up to 1.3e5 and the chord steps amplified their rounding to a floor of 3e-8-5e-8 at free 90-95 km/h; on
these they converge there.

Pure CasADi/NumPy/SciPy, no ROS.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np
import scipy.linalg
import scipy.optimize
from scipy.linalg import lapack

from . import codegen
from .evaluation import bind, rows_cols
from .multipliers import complementarity, least_norm_shift, sign_feasible_shift
from .options import (
    DEPENDENT_REL_TOL,
    DUAL_SCALE_MAX,
    FEASIBILITY_TOL,
    KKT_MAX_GROWTH,
    KKT_MAX_STEPS,
    KKT_REFACTOR_RESIDUAL,
    KKT_STALL_RATIO,
    KKT_TOL,
    MULTIPLIER_ACTIVE,
    MULTIPLIER_SIGN_TOL,
    NULL_SHIFT_REL_TOL,
)

_getrf, _getrs = lapack.dgetrf, lapack.dgetrs
_max, _min = np.maximum.reduce, np.minimum.reduce     # np.max/np.min without their wrappers (a few us a call)

NEWTON_STATUS = 'Newton_Converged'   # NLPSolution.status of a point found here


@dataclass
class Linearization:
    """A factorised KKT matrix at a previous optimum, with the active set it was formed on."""

    free: np.ndarray          # indices of the variables not held at a bound
    held: np.ndarray          # indices of the variables held at a bound (fixed or active)
    held_values: np.ndarray   # the bound each held variable is at
    active: np.ndarray        # indices of the active constraints (equalities and binding inequalities)
    active_bound: np.ndarray  # the bound each active constraint is at
    dependent: np.ndarray     # active constraints left out as linearly dependent (checked at the end)
    sign_checked: np.ndarray  # bool over ``held``: not a fixed variable (its multiplier has a sign)
    sign_checked_g: np.ndarray  # bool over ``all_active``: an inequality (its multiplier has a sign)
    lu: np.ndarray            # LU factors of the reduced KKT matrix (free variables, kept active constraints),
    piv: np.ndarray           # LAPACK's getrf
    inverse: np.ndarray | None  # its inverse, if asked for (a step is then a matrix-vector product, half the
    #                            cost of the two triangular solves; forming it costs 2.5 times the LU)
    lam_g: np.ndarray         # the multipliers at the linearisation point (inactive ones zero); the
    #                           dependent rows keep theirs in every solve
    all_active: np.ndarray    # kept and dependent active constraints
    null_basis: np.ndarray    # multiplier directions over all_active that leave stationarity unchanged
    null_held: np.ndarray     # how the held variables' multipliers change along them
    signed_reference: np.ndarray  # the signed multipliers at the linearisation point (see _accept)
    signed_change: np.ndarray  # their change along the null directions (rows: signed multipliers)
    signed_pinv: np.ndarray   # its pseudo-inverse
    signed_sense: np.ndarray  # -1 where a signed multiplier must be <= 0 (lower bound), +1 where >= 0
    free_bounds: tuple        # (lbx, ubx) of the free variables
    inactive: np.ndarray      # the constraints checked at the end: the inactive ones and the dependent active ones
    inactive_bounds: tuple    # (lbg, ubg) of those
    sets: tuple = ()          # (held, upper_x, active, upper_g) masks: the active set, to factorise again on it
    # made at a chord iterate (:meth:`KKTNewton.solve` factorised again where its steps stalled): its Hessian is
    # that iterate's multipliers', so later solves on it start from those (``lam_g``), not from the multipliers
    # of the point they found, which _accept may have moved along the dependent rows' null directions (at free
    # 95 km/h by up to 3e4: the first chord step from them then grows the residual 39 -> 85)
    at_iterate: bool = False
    p: np.ndarray | None = None   # the parameters it was made at
    # the inverse of null_basis's rows of the dependent constraints (None: no dependent rows): moves a start's
    # multipliers along the null directions until the dependent rows' equal lam_g's (see KKTNewton.solve)
    null_dependent_inverse: np.ndarray | None = None


@dataclass
class NewtonResult:
    x: np.ndarray
    lam_x: np.ndarray
    lam_g: np.ndarray
    f: float
    steps: int
    linearization: Linearization | None = None   # the one the last steps were taken on (a refactorisation's)


class KKTNewton:
    """Newton's method on the KKT system of one NLP ``{'x', 'f', 'g', 'p'}`` (SX) with bounds.

    Built once per transcription (about 0.1 s: the Hessian of the Lagrangian, symbolically); thread-safe
    only as far as one call at a time per object (the evaluation buffers are shared), like the solvers.
    """

    def __init__(self, nlp: dict, lbx: np.ndarray, ubx: np.ndarray, lbg: np.ndarray, ubg: np.ndarray):
        w, p, f, g = nlp['x'], nlp['p'], nlp['f'], nlp['g']
        self.n, self.m, self.n_p = int(w.numel()), int(g.numel()), int(p.numel())
        self.lbx, self.ubx = np.asarray(lbx, float), np.asarray(ubx, float)
        self.lbg, self.ubg = np.asarray(lbg, float), np.asarray(ubg, float)
        lam = ca.SX.sym('lam_g', self.m)
        lagrangian = f + ca.dot(lam, g)
        grad = ca.gradient(lagrangian, w)
        hess = ca.hessian(lagrangian, w)[0]
        jac = ca.jacobian(g, w)
        self._hess_rc = rows_cols(hess.sparsity())
        self._jac_rc = rows_cols(jac.sparsity())
        residual = ca.Function('kkt_residual', [w, lam, p], [f, grad, g])
        matrices = ca.Function('kkt_matrices', [w, lam, p], [hess, jac])
        # zero-copy evaluation into NumPy arrays (FunctionBuffer): a call costs the arithmetic only
        self._x, self._lam, self._p = np.zeros(self.n), np.zeros(self.m), np.zeros(self.n_p)
        self._f, self._grad, self._g = np.zeros(1), np.zeros(self.n), np.zeros(self.m)
        self._hess_nz, self._jac_nz = np.zeros(hess.nnz()), np.zeros(jac.nnz())
        self._matrices = bind(matrices, (self._x, self._lam, self._p), (self._hess_nz, self._jac_nz))
        self._keep = (residual, matrices)        # the buffers refer to these Functions
        # the residual is what every step evaluates: its compiled copy when there is one (:mod:`.codegen`;
        # compiled in the background on first use and swapped in at the start of a later solve)
        self._pending = None
        self._bind_residual(codegen.compiled(residual, on_ready=self._compiled_ready) or residual)
        self.last_failure = ''                   # why the last solve gave None

    def _bind_residual(self, function: ca.Function) -> None:
        self._residual = bind(function, (self._x, self._lam, self._p), (self._f, self._grad, self._g))
        self.residual_function = function       # the virtual machine's or the compiled one

    def _compiled_ready(self, function: ca.Function) -> None:
        self._pending = function                # from the compiling thread; taken by the next solve

    # --- the linearisation ------------------------------------------------------------------------------

    def linearize(self, x, lam_x, lam_g, p, invert: bool = True, sets: tuple = ()) -> Linearization | None:
        """Factorise the KKT matrix at a KKT point (x, lam_x, lam_g) of parameters p; None if singular.
        ``invert``: also form its inverse, for a linearisation that will serve many steps (a seed's).
        ``sets``: the active set to factorise on (another linearisation's ``sets``), instead of the one the
        multipliers mark."""
        x, lam_x, lam_g = (np.asarray(a, float).ravel() for a in (x, lam_x, lam_g))
        fixed = self.lbx == self.ubx
        equality = self.lbg == self.ubg
        if sets:
            held_mask, upper_x, active_mask, upper_g = sets
        else:
            held_mask = fixed | (np.abs(lam_x) > MULTIPLIER_ACTIVE)
            upper_x = lam_x > 0
            active_mask = equality | (np.abs(lam_g) > MULTIPLIER_ACTIVE)
            upper_g = lam_g > 0
        free, held = np.flatnonzero(~held_mask), np.flatnonzero(held_mask)
        active = np.flatnonzero(active_mask)
        held_values = np.where(upper_x[held] & ~fixed[held], self.ubx[held], self.lbx[held])
        active_bound = np.where(upper_g[active] & ~equality[active], self.ubg[active], self.lbg[active])
        if not (np.all(np.isfinite(held_values)) and np.all(np.isfinite(active_bound))):
            return None
        hess, jac = self._evaluate_matrices(x, np.where(active_mask, lam_g, 0.0), p)
        if not (np.all(np.isfinite(hess)) and np.all(np.isfinite(jac))):
            return None
        ja = jac[np.ix_(active, free)]
        independent, null_basis = _rank_decomposition(ja)
        null_held = jac[np.ix_(active, held)].T @ null_basis
        all_active = active
        sign_checked, sign_checked_g = ~fixed[held], ~equality[all_active]
        signed_sense = np.concatenate([np.where(upper_x[held] & ~fixed[held], 1.0, -1.0)[sign_checked],
                                       np.where(upper_g[all_active], 1.0, -1.0)[sign_checked_g]])
        if null_basis.shape[1]:
            # the multipliers of dependent constraints are not unique; take the least-norm ones with the signs of
            # a minimum, which are (IPOPT's depend on the BLAS kernel: at free 60 km/h their largest is 2.1e3 or
            # 4.9e3, at 95 km/h 1.2e5, where these are below 10). IPOPT's large ones along the null directions
            # made the stationarity rows sums of large terms whose rounding the chord steps amplified to a floor
            # of 3e-8-5e-8 at free 90-95 km/h; on these the steps converge to KKT_TOL there
            change = np.vstack([-null_held, null_basis])
            shift = least_norm_shift(np.concatenate([lam_x[held], lam_g[active]]), change,
                                      np.concatenate([sign_checked, sign_checked_g]), signed_sense)
            move = null_basis @ shift
            # only where the rows are dependent to rounding: where they are nearly so (free 10-12 km/h, the
            # directions null to 1e-6-8e-6) the shift would break stationarity by 1e-5, which the steps, holding
            # the dependent rows' multipliers, cannot take back
            if _max(np.abs(ja.T @ move), initial=0.0) <= NULL_SHIFT_REL_TOL * _max(np.abs(move), initial=0.0):
                lam_x, lam_g = lam_x.copy(), lam_g.copy()
                lam_x[held] -= null_held @ shift
                lam_g[active] += move
                hess, _ = self._evaluate_matrices(x, np.where(active_mask, lam_g, 0.0), p)
        signed_reference = np.concatenate([lam_x[held][sign_checked], lam_g[all_active][sign_checked_g]])
        signed_change = np.vstack([-null_held[sign_checked], null_basis[sign_checked_g]])
        keep = np.zeros(active.size, bool)
        keep[independent] = True
        null_dependent_inverse = None
        if null_basis.shape[1] and null_basis.shape[1] == active.size - independent.size:
            block = null_basis[~keep]
            if np.linalg.cond(block) < 1.0 / DEPENDENT_REL_TOL:
                null_dependent_inverse = np.linalg.inv(block)
        dependent = active[~keep]
        active, active_bound, ja = active[keep], active_bound[keep], ja[keep]
        nf, na = free.size, active.size
        kkt = np.zeros((nf + na, nf + na))
        kkt[:nf, :nf] = hess[np.ix_(free, free)]
        kkt[:nf, nf:] = ja.T
        kkt[nf:, :nf] = ja
        lu, piv, info = _getrf(kkt, overwrite_a=True)
        if info != 0 or not np.all(np.isfinite(lu)):
            return None
        inverse = None
        if invert:
            inverse, info = _getrs(lu, piv, np.eye(nf + na))
            if info != 0 or not np.all(np.isfinite(inverse)):
                return None
        # the dependent rows keep the multipliers they have here, as constants: the multipliers of a dependent
        # set are not unique, and these (IPOPT's) are the ones whose bound multipliers have the right signs
        lam = np.where(active_mask, lam_g, 0.0)
        inactive = np.ones(self.m, bool)
        inactive[active] = False
        inactive = np.flatnonzero(inactive)
        return Linearization(free=free, held=held, held_values=held_values, active=active,
                             active_bound=active_bound, dependent=dependent,
                             sign_checked=sign_checked, sign_checked_g=sign_checked_g,
                             lu=lu, piv=piv, inverse=inverse, lam_g=lam, all_active=all_active, null_basis=null_basis,
                             null_held=null_held, signed_reference=signed_reference, signed_change=signed_change,
                             signed_pinv=np.linalg.pinv(signed_change), signed_sense=signed_sense,
                             free_bounds=(self.lbx[free], self.ubx[free]), inactive=inactive,
                             inactive_bounds=(self.lbg[inactive], self.ubg[inactive]),
                             sets=(held_mask, upper_x, active_mask, upper_g), p=np.asarray(p, float).ravel().copy(),
                             null_dependent_inverse=null_dependent_inverse)

    @staticmethod
    def same_active_set(a: Linearization, b: Linearization) -> bool:
        """Whether two linearisations hold the same bounds and constraints active, at the same bounds."""
        return bool(a.sets) and bool(b.sets) and all(np.array_equal(u, v) for u, v in zip(a.sets, b.sets))

    def active_sets(self, x, p, tol: float = FEASIBILITY_TOL):
        """Where a point x of parameters p stands: (held, active, grad f, g), ``held`` marking the variables
        within ``tol`` of a bound and ``active`` the constraints within ``tol`` of a bound (and the
        equalities); None if x is not feasible to ``tol``. One evaluation of the residual."""
        x = np.asarray(x, float).ravel()
        self._load(x, np.zeros(self.m), p)
        self._residual()
        grad_f, g = self._grad.copy(), self._g.copy()
        if _bound_violation(x, self.lbx, self.ubx) > tol or _bound_violation(g, self.lbg, self.ubg) > tol:
            return None
        held = (x - self.lbx <= tol) | (self.ubx - x <= tol)
        active = (self.lbg == self.ubg) | (g - self.lbg <= tol) | (self.ubg - g <= tol)
        return held, active, grad_f, g

    def active_signature(self, x, p, tol: float = FEASIBILITY_TOL) -> bytes | None:
        """:meth:`active_sets` of x as a hashable key (which bounds and constraints x is at); None if x is
        not feasible to ``tol``. Two points with the same key can share a linearisation's active set."""
        sets = self.active_sets(x, p, tol)
        if sets is None:
            return None
        return np.packbits(sets[0]).tobytes() + b'|' + np.packbits(sets[1]).tobytes()

    def kkt_point(self, x, lam_x, lam_g, p) -> NewtonResult | None:
        """(x, lam_x, lam_g) as it is, if it is a KKT point of the full problem at parameters p (no step, no
        factorisation; one evaluation of the residual): stationarity to KKT_TOL over s_d, every bound and
        constraint to FEASIBILITY_TOL, and each multiplier of the sign of its bound with |multiplier| x the
        distance to that bound at most KKT_TOL (IPOPT's points, whose barrier leaves 1e-11-1e-10 there). For a
        start that already is one, e.g. an IPOPT optimum moved by an exact symmetry of the problem (free 14 km/h,
        +-2 SOC points: stationarity 1.8e-12, where the steps on the active set, whose multipliers drop IPOPT's
        small ones, move it and leave a nearly dependent row 1.8e-8 off). None, with why, otherwise."""
        x, lam_x, lam_g = (np.array(a, float).ravel() for a in (x, lam_x, lam_g))
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(lam_x)) and np.all(np.isfinite(lam_g))):
            return self._fail('a non-finite start')
        self._load(x, lam_g, p)
        self._residual()
        scale = self._s_d(float(np.abs(lam_g).sum()) + float(np.abs(lam_x).sum()))
        if not _max(np.abs(self._grad + lam_x), initial=0.0) <= KKT_TOL * scale:
            return self._fail('the start is not stationary')
        g = self._g
        if max(_bound_violation(x, self.lbx, self.ubx), _bound_violation(g, self.lbg, self.ubg)) > FEASIBILITY_TOL:
            return self._fail('the start is not feasible')
        if max(complementarity(lam_x, x, self.lbx, self.ubx), complementarity(lam_g, g, self.lbg, self.ubg)) \
                > KKT_TOL:
            return self._fail('the start is not complementary')
        return NewtonResult(x=x, lam_x=lam_x, lam_g=lam_g, f=float(self._f[0]), steps=0)

    def estimate_multipliers(self, x, p, tol: float = FEASIBILITY_TOL):
        """Least-squares multipliers (lam_x, lam_g) of a feasible point x that is not an NLP solution (an
        exact plan packed into the decision vector): the bounds and constraints within ``tol`` of a bound are
        taken as active, the active constraints' multipliers fit stationarity in the other variables, and
        each held variable's bound multiplier takes up what is left of its row. None if x is not feasible to
        ``tol``. Whether x is a KKT point is for :meth:`solve` to tell, from :meth:`linearize` of this."""
        x = np.asarray(x, float).ravel()
        sets = self.active_sets(x, p, tol)
        if sets is None:
            return None
        held, active, grad_f, _ = sets
        _, jac = self._evaluate_matrices(x, np.zeros(self.m), p)
        ja = jac[np.ix_(active, ~held)]
        # the minimum-norm solution (the multipliers of dependent constraints are not unique), by QR with
        # column pivoting (LAPACK's gelsy): a third of the cost of the SVD's gelsd, the same solution
        lam_a = scipy.linalg.lstsq(ja.T, -grad_f[~held], lapack_driver='gelsy', check_finite=False)[0]
        lam_g = np.zeros(self.m)
        lam_g[active] = lam_a
        lam_x = np.zeros(self.n)
        lam_x[held] = -(grad_f + jac.T @ lam_g)[held]
        return lam_x, lam_g

    # --- solving ----------------------------------------------------------------------------------------

    def solve(self, lin: Linearization, x0, p, lam_g0=None, lam_x0=None,
              deadline: float = float('inf')) -> NewtonResult | None:
        """Chord-Newton steps from x0 at parameters p on ``lin``'s active set; the KKT point of the full
        problem, or None (no convergence, the active set changed, the deadline passed). ``lam_g0``: start
        multipliers of a point found on the same linearisation (default: the linearisation point's); only
        the active constraints' are taken; ``lam_x0``: that point's bound multipliers (with ``lam_g0``, the
        signs of the result are judged against them, see :meth:`_accept`); both ignored on a linearisation made
        at an iterate (``at_iterate``). Where the steps stall near the solution they go on, once, on a matrix
        factorised at that iterate (KKT_STALL_RATIO); the result's ``linearization`` is the one they ended on."""
        if self._pending is not None:
            self._bind_residual(self._pending)
            self._pending = None
        # the iterates live in the evaluation buffers themselves: a step costs one evaluation, one
        # matrix-vector product and a few indexed updates
        x, lam_g = self._x, self._lam
        x[:] = np.asarray(x0, float).ravel()
        x[lin.held] = lin.held_values
        lam_g[:] = lin.lam_g
        if lin.at_iterate:
            lam_g0 = lam_x0 = None
        if lam_g0 is not None:
            lam_g[lin.all_active] = np.asarray(lam_g0, float).ravel()[lin.all_active]
        self._p[:] = np.asarray(p, float).ravel()
        reference = lin.signed_reference
        if lam_g0 is not None and lam_x0 is not None:
            reference = np.concatenate([np.asarray(lam_x0, float).ravel()[lin.held][lin.sign_checked],
                                        lam_g[lin.all_active][lin.sign_checked_g]])
        if lam_g0 is not None and lin.null_dependent_inverse is not None:
            # the same multipliers in the linearisation's representation: moved along the null directions until
            # the dependent rows (constants in the steps) have the values its Hessian was formed with; _accept
            # moves a point's multipliers along them (by up to 2.4e4 at free 90-95 km/h), and from those the
            # first chord step can grow the residual (39 -> 85) or the steps stall
            c = lin.null_dependent_inverse @ (lin.lam_g[lin.dependent] - lam_g[lin.dependent])
            lam_g[lin.all_active] += lin.null_basis @ c
        free, active, nf = lin.free, lin.active, lin.free.size
        r, magnitude, d = np.empty(nf + active.size), np.empty(nf + active.size), np.empty(nf + active.size)
        r_x, r_g = r[:nf], r[nf:]
        first = previous = None
        refactorised = False
        dual_scale = None
        for step in range(KKT_MAX_STEPS + 1):
            self._residual()
            self._grad.take(free, out=r_x)
            self._g.take(active, out=r_g)
            r_g -= lin.active_bound
            norm = float(_max(np.abs(r, out=magnitude), initial=0.0))
            if not math.isfinite(norm):
                return self._fail('non-finite residual')
            if dual_scale is None:
                dual_scale = self._dual_scale(lin)
            if (float(_max(magnitude[:nf], initial=0.0)) <= KKT_TOL * dual_scale
                    and float(_max(magnitude[nf:], initial=0.0)) <= KKT_TOL):
                return self._accept(lin, x.copy(), lam_g.copy(), self._f[0], self._grad.copy(), self._g.copy(),
                                    step, reference)
            first = norm if first is None else first
            if step == KKT_MAX_STEPS or norm > KKT_MAX_GROWTH * first:
                return self._fail(f'no convergence: residual {norm:.1e} after {step} steps')
            if time.perf_counter() > deadline:
                return self._fail('deadline')
            if (not refactorised and previous is not None and norm > KKT_STALL_RATIO * previous
                    and norm <= KKT_REFACTOR_RESIDUAL):
                # the chord steps have stalled near the solution (see KKT_STALL_RATIO): factorise once more,
                # here, on the same active set, and go on with Newton's steps on that matrix
                refactorised = True
                lin = self._refactorise(lin, x, lam_g, reference)
                if lin is None:
                    return self._fail('the KKT matrix at the stalled point is singular')
                free, active, nf = lin.free, lin.active, lin.free.size
                r, magnitude, d = np.empty(nf + active.size), np.empty(nf + active.size), np.empty(nf + active.size)
                r_x, r_g = r[:nf], r[nf:]
                previous = None
                continue
            previous = norm
            if lin.inverse is not None:
                np.dot(lin.inverse, r, out=d)
            else:
                d[:] = _getrs(lin.lu, lin.piv, r)[0]
            x[free] -= d[:nf]
            lam_g[active] -= d[nf:]
        return None

    def _dual_scale(self, lin: Linearization) -> float:
        """IPOPT's scaling of the dual infeasibility (its s_d) at the current iterate: max(1, the mean
        |multiplier| over the constraints and bounds / DUAL_SCALE_MAX), the bound multipliers of the held
        variables being what their stationarity rows leave (-grad L there)."""
        return self._s_d(float(np.abs(self._lam).sum()) + float(np.abs(self._grad[lin.held]).sum()))

    def _s_d(self, total_abs_multipliers: float) -> float:
        """IPOPT's s_d from the sum of |multiplier| over the constraints and bounds."""
        return max(1.0, total_abs_multipliers / (self.n + self.m) / DUAL_SCALE_MAX)

    def _refactorise(self, lin: Linearization, x: np.ndarray, lam_g: np.ndarray,
                     reference: np.ndarray) -> Linearization | None:
        """``lin``'s active set factorised again at the iterate (x, lam_g) (the evaluation buffers, whose
        residual is current); the buffers hold the iterate again afterwards, with the new linearisation's
        multipliers where it has one. The new linearisation keeps
        ``reference`` (the signed multipliers this solve's signs are judged against) as its own: the iterate's
        may have wrong signs along the dependent rows' null directions (at free 95 km/h by up to -0.05), and
        later solves on it, which start from its multipliers, would then need _accept's linear programme."""
        x_now, lam_now, p = x.copy(), lam_g.copy(), self._p.copy()
        lam_x = np.zeros(self.n)
        lam_x[lin.held] = -self._grad[lin.held]
        new = self.linearize(x_now, lam_x, lam_now, p, sets=lin.sets)
        # the steps go on from the multipliers its Hessian was formed with (the least-norm ones, if it took them)
        self._load(x_now, lam_now if new is None else new.lam_g, p)
        if new is not None:
            new.at_iterate = True
            new.signed_reference = reference
        return new

    def _accept(self, lin, x, lam_g, f, grad, g, steps, reference) -> NewtonResult | None:
        """The converged point, if it is a KKT point of the full problem (else None)."""
        tol = FEASIBILITY_TOL
        violation = _bound_violation(x[lin.free], *lin.free_bounds)
        if violation > tol:
            return self._fail(f'a free variable left its bounds by {violation:.1e}')
        # the inactive constraints and the dependent active ones
        violation = _bound_violation(g[lin.inactive], *lin.inactive_bounds)
        if violation > tol:
            return self._fail(f'an inactive constraint is violated by {violation:.1e}')
        # The multipliers of dependent constraints are not unique: any of lam + N c (N: null_basis) is as
        # good. Take the one whose signed multipliers (held bounds, active inequalities) are nearest the
        # reference's (the start point's, whose signs were right); if some sign is still wrong, look for
        # any c with all signs right (a linear programme in the few null directions).
        held_lam = -grad[lin.held]
        signed = np.concatenate([held_lam[lin.sign_checked], lam_g[lin.all_active][lin.sign_checked_g]])
        c = lin.signed_pinv @ (reference - signed)
        if _min(lin.signed_sense * (signed + lin.signed_change @ c), initial=np.inf) < -MULTIPLIER_SIGN_TOL:
            c = sign_feasible_shift(signed, lin.signed_change, lin.signed_sense)
            if c is None:
                return self._fail('no multipliers with the signs of a minimum: the active set changed')
        lam_g[lin.all_active] += lin.null_basis @ c
        lam_x = np.zeros(self.n)
        lam_x[lin.held] = held_lam - lin.null_held @ c
        np.maximum(x, self.lbx, out=x)          # np.clip, without its wrapper's cost
        np.minimum(x, self.ubx, out=x)
        return NewtonResult(x=x, lam_x=lam_x, lam_g=lam_g, f=float(f), steps=steps, linearization=lin)

    def _fail(self, why: str) -> None:
        self.last_failure = why
        return None

    # --- evaluations ------------------------------------------------------------------------------------

    def _load(self, x, lam_g, p) -> None:
        self._x[:] = x
        self._lam[:] = lam_g
        self._p[:] = np.asarray(p, float).ravel()

    def _evaluate_matrices(self, x, lam_g, p):
        self._load(x, lam_g, p)
        self._matrices()
        hess = np.zeros((self.n, self.n))
        hess[self._hess_rc] = self._hess_nz
        jac = np.zeros((self.m, self.n))
        jac[self._jac_rc] = self._jac_nz
        return hess, jac


def _bound_violation(value: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """How far ``value`` is outside [lo, hi] at worst (0 inside; NaN if a value is NaN)."""
    return max(_max(lo - value, initial=0.0), _max(value - hi, initial=0.0))


def _rank_decomposition(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(indices of a largest linearly independent set of the rows of ``a``, an orthonormal basis of
    {y : a^T y = 0} as columns). The rank is the number of pivots of a QR factorisation with column pivoting of
    a^T above DEPENDENT_REL_TOL x the largest; the pivots are the independent rows. Only if some rows are
    dependent is the basis needed, and then it is the SVD's (its left singular vectors beyond the rank: the
    null space of the nearest matrix of that rank, where a basis from the QR factors is only nearly null and
    the multipliers built on it differ in their last bits, enough to send a later IPOPT start elsewhere)."""
    na = a.shape[0]
    if na == 0:
        return np.zeros(0, dtype=np.intp), np.zeros((0, 0))
    r, piv = scipy.linalg.qr(a.T, mode='r', pivoting=True, check_finite=False)
    diag = np.abs(np.diag(r))
    rank = int(np.sum(diag > DEPENDENT_REL_TOL * diag[0])) if diag.size and diag[0] > 0 else 0
    if rank == na:
        return np.sort(piv), np.zeros((na, 0))
    return np.sort(piv[:rank]), np.linalg.svd(a, full_matrices=True)[0][:, rank:]

