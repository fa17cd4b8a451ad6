"""IPOPT on one NLP of the project, cold and warm, with a deadline per call.

:class:`Ipopt` builds CasADi's ``nlpsol`` for an NLP ``{'x', 'f', 'g', 'p'}`` (SX) once: the cold solver at
once, the warm one (a start from a previous primal-dual point) on first use. The bounds and the parameter
values are given at each call, so one object serves every request of one NLP structure (the backends of
:mod:`.backend` call it). IPOPT's own ``max_wall_time`` is fixed when a solver is built; :class:`Deadline`, an
iteration callback, stops a call once ``time.perf_counter()`` passes the deadline of that call (status
``DEADLINE_STATUS``). The options are :mod:`.options`'.

Pure CasADi/NumPy, no ROS.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .build_lock import CASADI_BUILD_LOCK
from .options import (
    DEADLINE_CHECK_EVERY,
    IPOPT_ACCEPTABLE,
    IPOPT_ACCEPTABLE_CONSTR_VIOL_TOL,
    IPOPT_OPTIONS,
    IPOPT_WARM_OPTIONS,
)

DEADLINE_STATUS = 'User_Requested_Stop'   # IPOPT's status when the deadline callback stopped it

class Deadline(ca.Callback):
    """IPOPT iteration callback that stops the solve once ``perf_counter()`` passes ``deadline``, or once
    ``max_iter`` iterations are done (None: no such limit).

    IPOPT's own ``max_wall_time`` and ``max_iter`` are fixed when the solver is built; this lets each call get
    only what is left of a request's budget. Called every DEADLINE_CHECK_EVERY iterations (and at the first):
    call k comes at iteration DEADLINE_CHECK_EVERY (k - 1), so an iteration limit stops the solve at the first
    such iteration at or past it (the same one on any machine).
    """

    def __init__(self, n_x: int, n_g: int, n_p: int):
        ca.Callback.__init__(self)
        self._sizes = {'x': n_x, 'lam_x': n_x, 'g': n_g, 'lam_g': n_g, 'lam_p': n_p, 'f': 1}
        self.deadline = float('inf')
        self.max_iter: int | None = None
        self.calls = 0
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
        self.calls += 1
        done = self.max_iter is not None and DEADLINE_CHECK_EVERY * (self.calls - 1) >= self.max_iter
        return [1 if done or time.perf_counter() > self.deadline else 0]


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
                 acceptable_constr_viol_tol: float = IPOPT_ACCEPTABLE_CONSTR_VIOL_TOL):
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
            **IPOPT_ACCEPTABLE,
            'ipopt.acceptable_constr_viol_tol': acceptable_constr_viol_tol,
            **IPOPT_OPTIONS,
        }
        with CASADI_BUILD_LOCK:
            self.solver = ca.nlpsol('hev_lgl', 'ipopt', self.nlp, self.options)
        self._warm_solver = None

    @property
    def warm_solver(self):
        """IPOPT set up for a warm start from a previous primal-dual point (built on first use)."""
        if self._warm_solver is None:
            opts = {**self.options, **IPOPT_WARM_OPTIONS}
            with CASADI_BUILD_LOCK:
                self._warm_solver = ca.nlpsol('hev_lgl_warm', 'ipopt', self.nlp, opts)
        return self._warm_solver

    def run(self, solver, x0, p, lbx, ubx, lbg, ubg, lam_x0=None, lam_g0=None,
            deadline: float = float('inf'), max_iter: int | None = None) -> IpoptResult:
        """One call of ``solver`` (:attr:`solver` or :attr:`warm_solver`) from x0 at parameters p, with the
        multipliers that are given. ``deadline``: a ``time.perf_counter()`` value after which IPOPT stops
        (status ``DEADLINE_STATUS``); ``max_iter``: this call's iteration limit (:class:`Deadline`)."""
        args = dict(x0=x0, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg, p=p)
        if lam_x0 is not None:
            args['lam_x0'] = lam_x0
        if lam_g0 is not None:
            args['lam_g0'] = lam_g0
        self.deadline.deadline, self.deadline.max_iter, self.deadline.calls = deadline, max_iter, 0
        start = time.perf_counter()
        res = solver(**args)
        elapsed = time.perf_counter() - start
        stats = solver.stats()
        return IpoptResult(x=np.asarray(res['x']).ravel(), f=float(res['f']),
                           success=bool(stats.get('success', False)), status=str(stats.get('return_status', '')),
                           iterations=int(stats.get('iter_count', -1)), solve_time_s=elapsed,
                           lam_x=np.asarray(res['lam_x']).ravel(), lam_g=np.asarray(res['lam_g']).ravel())
