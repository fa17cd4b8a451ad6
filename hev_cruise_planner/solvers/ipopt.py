"""IPOPT on one NLP of the project, cold and warm, with a deadline per call.

:class:`Ipopt` builds CasADi's ``nlpsol`` for an NLP ``{'x', 'f', 'g', 'p'}`` (SX) once: the cold solver at
once, the warm one (a start from a previous primal-dual point) on first use. The bounds and the parameter
values are given at each call, so one object serves every request of one NLP structure. IPOPT's own
``max_wall_time`` is fixed when a solver is built; :class:`Deadline`, an iteration callback, stops a call
once ``time.perf_counter()`` passes the deadline of that call (status ``DEADLINE_STATUS``).

Pure CasADi/NumPy, no ROS.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .build_lock import CASADI_BUILD_LOCK

DEADLINE_STATUS = 'User_Requested_Stop'   # IPOPT's status when the deadline callback stopped it
# The deadline is checked every this many IPOPT iterations (~1 ms each), so a start overruns what is left of
# its budget by at most ~10 ms. Each check re-enters Python and needs the GIL: checked at every iteration, a
# node whose executor thread is busy with a flood of input messages made solves 6x slower (1.3x this way).
DEADLINE_CHECK_EVERY = 10


class Deadline(ca.Callback):
    """IPOPT iteration callback that stops the solve once ``perf_counter()`` passes ``deadline``.

    IPOPT's own ``max_wall_time`` is fixed when the solver is built; this lets each call get only the time
    that is left of a request's budget. Called every DEADLINE_CHECK_EVERY iterations (and at the first).
    """

    def __init__(self, n_x: int, n_g: int, n_p: int):
        ca.Callback.__init__(self)
        self._sizes = {'x': n_x, 'lam_x': n_x, 'g': n_g, 'lam_g': n_g, 'lam_p': n_p, 'f': 1}
        self.deadline = float('inf')
        self.construct('hev_lgl_deadline', {})

    def get_n_in(self):
        return ca.nlpsol_n_out()

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return ca.nlpsol_out(i)

    def get_name_out(self, i):
        return 'stop'

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self._sizes[ca.nlpsol_out(i)], 1)

    def eval(self, arg):
        return [1 if time.perf_counter() > self.deadline else 0]


@dataclass
class IpoptResult:
    x: np.ndarray = field(repr=False)
    f: float
    success: bool
    status: str
    iterations: int
    solve_time_s: float
    lam_x: np.ndarray = field(repr=False)
    lam_g: np.ndarray = field(repr=False)


class Ipopt:
    """IPOPT built for one NLP ``{'x', 'f', 'g', 'p'}`` (SX): ``solver`` at once, ``warm_solver`` on first use.

    ``acceptable_constr_viol_tol``: the constraint violation at which IPOPT may stop at an "acceptable" point.
    One call at a time per object (the deadline callback is shared), like the solvers themselves.
    """

    def __init__(self, nlp: dict, *, max_iter: int, max_wall_time_s: float, tol: float, print_level: int = 0,
                 acceptable_constr_viol_tol: float = 1e-9):
        self.nlp = nlp
        with CASADI_BUILD_LOCK:
            self.deadline = Deadline(int(nlp['x'].numel()), int(nlp['g'].numel()), int(nlp['p'].numel()))
        self.options = {
            'print_time': False,
            'iteration_callback': self.deadline,
            'iteration_callback_step': DEADLINE_CHECK_EVERY,
            'ipopt.print_level': print_level,
            'ipopt.sb': 'yes',
            'ipopt.max_iter': max_iter,
            'ipopt.max_wall_time': max_wall_time_s,
            'ipopt.tol': tol,
            # stop at an "acceptable" point if progress stalls there: every point is checked by forward
            # simulation afterwards, and the objective is then within ~1e-7 of the optimum
            'ipopt.acceptable_tol': 1e-7,
            'ipopt.acceptable_iter': 5,
            'ipopt.acceptable_constr_viol_tol': 1e-9,
            'ipopt.acceptable_compl_inf_tol': 1e-7,
            'ipopt.acceptable_dual_inf_tol': 1e-5,
            'ipopt.mu_strategy': 'adaptive',
            'ipopt.bound_relax_factor': 0.0,     # engine-off nodes exactly at P_e = 0, not slightly below
            'ipopt.linear_solver': 'mumps',
        }
        self.options['ipopt.acceptable_constr_viol_tol'] = acceptable_constr_viol_tol
        with CASADI_BUILD_LOCK:
            self.solver = ca.nlpsol('hev_lgl', 'ipopt', self.nlp, self.options)
        self._warm_solver = None

    @property
    def warm_solver(self):
        """IPOPT set up for a warm start from a previous primal-dual point (built on first use)."""
        if self._warm_solver is None:
            opts = dict(self.options)
            # monotone barrier from a small mu: from a nearby optimum this takes 5-7 iterations, where the
            # adaptive strategy sometimes wanders for 10 or more (bench/bench_solve.py, 2 km/h steps)
            opts.update({'ipopt.warm_start_init_point': 'yes', 'ipopt.mu_init': 1e-8,
                         'ipopt.mu_strategy': 'monotone',
                         'ipopt.warm_start_bound_push': 1e-9, 'ipopt.warm_start_mult_bound_push': 1e-9,
                         'ipopt.warm_start_slack_bound_push': 1e-9})
            with CASADI_BUILD_LOCK:
                self._warm_solver = ca.nlpsol('hev_lgl_warm', 'ipopt', self.nlp, opts)
        return self._warm_solver

    def solve(self, x0, p, lbx, ubx, lbg, ubg, lam_x0=None, lam_g0=None,
              deadline: float = float('inf')) -> IpoptResult:
        """One IPOPT call from x0 at parameters p; with both multipliers given, by the warm solver.
        ``deadline``: a ``time.perf_counter()`` value after which IPOPT stops (status ``DEADLINE_STATUS``)."""
        args = dict(x0=x0, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg, p=p)
        if lam_x0 is not None:
            args['lam_x0'] = lam_x0
        if lam_g0 is not None:
            args['lam_g0'] = lam_g0
        solver = self.warm_solver if (lam_x0 is not None and lam_g0 is not None) else self.solver
        self.deadline.deadline = deadline
        start = time.perf_counter()
        res = solver(**args)
        elapsed = time.perf_counter() - start
        stats = solver.stats()
        return IpoptResult(x=np.asarray(res['x']).ravel(), f=float(res['f']),
                           success=bool(stats.get('success', False)), status=str(stats.get('return_status', '')),
                           iterations=int(stats.get('iter_count', -1)), solve_time_s=elapsed,
                           lam_x=np.asarray(res['lam_x']).ravel(), lam_g=np.asarray(res['lam_g']).ravel())
