"""One interface over the ways this project solves an NLP: what a backend takes and what it returns.

Every backend solves one :class:`NLP` (CasADi functions with their bounds) from a :class:`Start` (a point and
the parameter values, with multipliers and a linearisation where the method uses them, and a deadline) and
returns a :class:`SolverResult`: the point, its multipliers, the objective, a status, the iterations and the
time, ``success`` False with ``failure`` saying why. The four backends (``BACKENDS``):

* ``ipopt``: IPOPT from the point (a cold start; :mod:`.ipopt`);
* ``ipopt_warm``: IPOPT from the point and its multipliers (warm start options, :data:`.options.IPOPT_WARM_OPTIONS`);
* ``kkt_newton``: Newton's method on the KKT system with its active set held (:mod:`.kkt_newton`): chord steps on
  the start's linearisation (a nearby optimum's), or without one on a linearisation made at the start (its
  multipliers estimated by least squares);
* ``barrier_newton``: Newton's method on the barrier problem at a fixed mu (:mod:`.barrier_newton`), from the
  point and its multipliers.

The Newton methods decline where they do not converge (``success`` False); the caller then solves with IPOPT.
A benchmark can run each backend on one start next to a plain IPOPT solve of the same start
(:meth:`~hev_cruise_planner.ocp.transcription.Transcription.backend`). Pure CasADi/NumPy, no ROS.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from .barrier_newton import BARRIER_STATUS, BarrierNewton
from .ipopt import Ipopt
from .kkt_newton import NEWTON_STATUS, KKTNewton, Linearization

BACKENDS = ('ipopt', 'ipopt_warm', 'kkt_newton', 'barrier_newton')
DECLINED_STATUS = 'Declined'      # a Newton method's status where it found no point (``failure`` says why)


@dataclass(frozen=True)
class NLP:
    """An NLP as every backend takes it: ``problem`` = {'x', 'f', 'g', 'p'} (CasADi SX) with the bounds of x
    and g."""

    problem: dict
    lbx: np.ndarray
    ubx: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray


@dataclass
class Start:
    """Where a solve starts: the point ``x0`` at the parameter values ``p``; the multipliers of the point it
    came from (IPOPT's warm start and the barrier method need both; Newton's method on the KKT system takes
    ``lam_g0`` as its start and judges signs against both); for Newton's method on the KKT system, the
    linearisation of a nearby optimum to take steps on (None: made at the start); a ``time.perf_counter()``
    deadline."""

    x0: np.ndarray
    p: np.ndarray
    lam_x0: np.ndarray | None = None
    lam_g0: np.ndarray | None = None
    linearization: Linearization | None = None
    deadline: float = float('inf')
    max_iter: int | None = None            # IPOPT: this call's iteration limit below the solver's own


@dataclass
class SolverResult:
    """What every backend returns. ``x``, ``lam_x``, ``lam_g``: the point and its multipliers (CasADi's sign
    convention; None where a Newton method declined); ``linearization``: the one Newton's method on the KKT
    system stepped on."""

    success: bool
    status: str
    iterations: int
    solve_time_s: float
    x: np.ndarray | None = field(default=None, repr=False)
    lam_x: np.ndarray | None = field(default=None, repr=False)
    lam_g: np.ndarray | None = field(default=None, repr=False)
    f: float = float('nan')
    failure: str = ''
    linearization: Linearization | None = field(default=None, repr=False)


class Backend(Protocol):
    name: str

    def solve(self, start: Start) -> SolverResult: ...


class IpoptBackend:
    """IPOPT, cold (from ``x0``) or, with ``warm``, warm (from ``x0`` and both multipliers)."""

    def __init__(self, nlp: NLP, ipopt: Ipopt, warm: bool = False):
        self.nlp, self.ipopt, self.warm = nlp, ipopt, warm
        self.name = 'ipopt_warm' if warm else 'ipopt'

    def solve(self, start: Start) -> SolverResult:
        if self.warm and (start.lam_x0 is None or start.lam_g0 is None):
            raise ValueError('a warm IPOPT start needs both multipliers')
        lam_x0, lam_g0 = start.lam_x0, start.lam_g0
        solver = self.ipopt.warm_solver if self.warm else self.ipopt.solver
        res = self.ipopt.run(solver, start.x0, start.p, self.nlp.lbx, self.nlp.ubx, self.nlp.lbg, self.nlp.ubg,
                             lam_x0, lam_g0, start.deadline, start.max_iter)
        return SolverResult(success=res.success, status=res.status, iterations=res.iterations,
                            solve_time_s=res.solve_time_s, x=res.x, lam_x=res.lam_x, lam_g=res.lam_g, f=res.f,
                            failure='' if res.success else f'IPOPT: {res.status}')


class KKTNewtonBackend:
    """Newton's method on the KKT system: chord steps on ``start.linearization``, or (None) on one made at the
    start, its multipliers estimated by least squares and the matrix factorised there, not inverted."""

    name = 'kkt_newton'

    def __init__(self, newton: KKTNewton):
        self.newton = newton

    def solve(self, start: Start) -> SolverResult:
        begin = time.perf_counter()
        lin = start.linearization
        if lin is None:
            x = start.x0
            lam = self.newton.estimate_multipliers(x, start.p)
            # not inverted: this linearisation serves 0-1 steps here, and the warm re-plans after it take its
            # triangular solves (16 us a step against 8) rather than this request the inverse (about 1.5 ms)
            lin = self.newton.linearize(x, lam[0], lam[1], start.p, invert=False) if lam is not None else None
            if lin is None:
                self.newton.last_failure = ('the start is not feasible' if lam is None
                                            else 'the KKT matrix at the start is singular')
                return self._declined(begin)
        res = self.newton.solve(lin, start.x0, start.p, lam_g0=start.lam_g0, lam_x0=start.lam_x0,
                                deadline=start.deadline)
        if res is None:
            return self._declined(begin)
        return SolverResult(success=True, status=NEWTON_STATUS, iterations=res.steps,
                            solve_time_s=time.perf_counter() - begin, x=res.x, lam_x=res.lam_x, lam_g=res.lam_g,
                            f=res.f, linearization=res.linearization or lin)

    def _declined(self, begin: float) -> SolverResult:
        return SolverResult(success=False, status=DECLINED_STATUS, iterations=0,
                            solve_time_s=time.perf_counter() - begin, failure=self.newton.last_failure)


class BarrierNewtonBackend:
    """Newton's method on the barrier problem, from ``x0`` and both multipliers, to the tolerance ``tol``."""

    name = 'barrier_newton'

    def __init__(self, barrier: BarrierNewton, tol: float):
        self.barrier, self.tol = barrier, float(tol)

    def solve(self, start: Start) -> SolverResult:
        if start.lam_x0 is None or start.lam_g0 is None:
            raise ValueError('the barrier method starts from a point and both its multipliers')
        begin = time.perf_counter()
        res = self.barrier.solve(start.x0, start.lam_x0, start.lam_g0, np.asarray(start.p, float), tol=self.tol,
                                 deadline=start.deadline)
        elapsed = time.perf_counter() - begin
        if res is None:
            return SolverResult(success=False, status=DECLINED_STATUS, iterations=0, solve_time_s=elapsed,
                                failure=self.barrier.last_failure)
        return SolverResult(success=True, status=BARRIER_STATUS, iterations=res.steps, solve_time_s=elapsed,
                            x=res.x, lam_x=res.lam_x, lam_g=res.lam_g, f=res.f)
