"""The knotted multi-phase LGL transcription of the cruising OCP (paper Section III) as one object to solve.

A :class:`Transcription` is the NLP of one :class:`~.problem.ProblemSpec` for one vehicle, built once
(:mod:`.nlp_assembly`) and solved many times by the backends of :mod:`..solvers.backend`: IPOPT cold or warm,
Newton's method on its KKT system from a nearby optimum or on its barrier problem. It packs SI trajectories
into the scaled decision vector (:meth:`Transcription.start`: a backend's :class:`~..solvers.backend.Start`)
and unpacks a backend's result into them (:class:`NLPSolution`), carries multipliers from one structure onto
another, and gives the parameter values of a call (:func:`~.closed_loop_parameters.parameter_vector`).
Nothing here imports ROS.
"""

from __future__ import annotations

import copy
import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np

from ..kinds import Mode
from ..solvers.backend import (
    NLP,
    Backend,
    BarrierNewtonBackend,
    IpoptBackend,
    KKTNewtonBackend,
    SolverResult,
    Start,
)
from ..solvers.barrier_newton import BARRIER_STATUS, BarrierNewton
from ..solvers.build_lock import CASADI_BUILD_LOCK
from ..solvers.ipopt import DEADLINE_STATUS, Ipopt
from ..solvers.kkt_newton import NEWTON_STATUS, KKTNewton, Linearization
from ..solvers.options import (
    CLOSED_LOOP_ACCEPTABLE_CONSTR_VIOL_TOL,
    IPOPT_ACCEPTABLE_CONSTR_VIOL_TOL,
    IPOPT_MAX_ITER,
    IPOPT_MAX_WALL_TIME_S,
    IPOPT_TOL,
)
from ..vehicle.params import HEVParams
from .closed_loop_parameters import parameter_vector
from .lgl import lgl_nodes
from .nlp_assembly import POWER_SCALE_W, SOC_SCALE, SPEED_REF_MPS, assemble
from .problem import PhaseTrajectory, ProblemSpec

__all__ = ['DEADLINE_STATUS', 'NLPSolution', 'Transcription', 'cap_structure']


@dataclass
class NLPSolution:
    phases: list[PhaseTrajectory]
    knot_times_s: list[float]           # interior knots
    fuel_l_per_100km: float
    success: bool
    status: str
    iterations: int
    solve_time_s: float
    x: np.ndarray = field(repr=False)
    lam_x: np.ndarray = field(repr=False)
    lam_g: np.ndarray = field(repr=False)
    charging_modes: list[bool] = field(default_factory=list)
    parameters: np.ndarray | None = field(default=None, repr=False)   # the NLP's parameter values
    # the factorised KKT matrix at (or near) this point, for Newton re-plans from it (planner's cache):
    # None = not made yet, False = could not be made
    linearization: object = field(default=None, repr=False)
    # that linearisation was made elsewhere (the one Newton's steps to this point were taken on, not at it)
    linearization_inherited: bool = field(default=False, repr=False)

    @property
    def converged(self) -> bool:
        """IPOPT met its full tolerance (not only the acceptable level), Newton's method on the KKT system
        met its (:mod:`~..solvers.kkt_newton`) or on the barrier problem IPOPT's (:mod:`~..solvers.barrier_newton`),
        or the plan is exact."""
        return self.status in ('Solve_Succeeded', NEWTON_STATUS, BARRIER_STATUS, 'exact')


def cap_structure(spec: ProblemSpec) -> ProblemSpec:
    """``spec`` with the value of every acceleration cap replaced by 1 m/s^2: two specs with the same
    structure have one NLP (see :meth:`Transcription.for_spec`)."""
    return dataclasses.replace(spec, phases=tuple(
        ph if ph.max_accel_mps2 is None else dataclasses.replace(ph, max_accel_mps2=1.0) for ph in spec.phases))


class Transcription:
    """The NLP of one :class:`ProblemSpec` for one vehicle, built once and solved many times."""

    def __init__(self, params: HEVParams, spec: ProblemSpec, *, max_iter: int = IPOPT_MAX_ITER,
                 max_wall_time_s: float = IPOPT_MAX_WALL_TIME_S, tol: float = IPOPT_TOL, print_level: int = 0):
        self.params = params
        self.spec = spec
        self.max_iter = int(max_iter)
        self.max_wall_time_s = float(max_wall_time_s)
        self.tol = float(tol)
        built = assemble(params, spec)
        self._nlp = built.problem
        self.n_w, self.n_g = built.n_w, built.n_g
        self._lbw, self._ubw, self._lbg, self._ubg = built.lbw, built.ubw, built.lbg, built.ubg
        self._slices, self._w_blocks, self._g_blocks = built.slices, built.w_blocks, built.g_blocks
        self._accel_rows = built.accel_rows
        viol_tol = (CLOSED_LOOP_ACCEPTABLE_CONSTR_VIOL_TOL if spec.closed_loop is not None
                    else IPOPT_ACCEPTABLE_CONSTR_VIOL_TOL)
        self._ipopt = Ipopt(self._nlp, max_iter=self.max_iter, max_wall_time_s=self.max_wall_time_s, tol=self.tol,
                            print_level=print_level, acceptable_constr_viol_tol=viol_tol)
        self._newton = None
        self._barrier = None

    @property
    def nlp(self) -> NLP:
        """The NLP with its bounds, as the backends take it."""
        return NLP(self._nlp, self._lbw, self._ubw, self._lbg, self._ubg)

    @property
    def solver(self):
        """IPOPT (CasADi's nlpsol) for a cold start."""
        return self._ipopt.solver

    @property
    def warm_solver(self):
        """IPOPT set up for a warm start from a previous primal-dual point (built on first use)."""
        return self._ipopt.warm_solver

    @property
    def barrier_newton(self) -> BarrierNewton:
        """Newton's method on this NLP's barrier problem (:mod:`~..solvers.barrier_newton`), built on first use
        (~0.2 s);
        for a closed-loop NLP with the grade preview as the parameters often all zero (a flat road)."""
        if self._barrier is None:
            cl = self.spec.closed_loop
            n_p = int(self._nlp['p'].numel())
            often_zero = np.arange(n_p - cl.preview_samples, n_p) if cl is not None else None
            with CASADI_BUILD_LOCK:
                self._barrier = BarrierNewton(self._nlp, self._lbw, self._ubw, self._lbg, self._ubg, often_zero)
        return self._barrier

    @property
    def newton(self) -> KKTNewton:
        """Newton's method on this NLP's KKT system (:mod:`~..solvers.kkt_newton`), built on first use (~0.1 s)."""
        if self._newton is None:
            with CASADI_BUILD_LOCK:
                self._newton = KKTNewton(self._nlp, self._lbw, self._ubw, self._lbg, self._ubg)
        return self._newton

    def for_spec(self, spec: ProblemSpec) -> 'Transcription':
        """This NLP for ``spec``, which may differ from this transcription's spec only in the values of its
        acceleration caps: a cap is a bound on rows of g, not part of the NLP's structure, so the built
        solvers are shared and nothing is built (a copy with its own spec and upper bounds of g). Raises
        ValueError for any other difference."""
        if spec == self.spec:
            return self
        if cap_structure(spec) != cap_structure(self.spec):
            raise ValueError('the specs differ in more than their acceleration caps')
        other = copy.copy(self)
        other.spec = spec
        other._ubg = self._ubg.copy()
        caps = [ph.max_accel_mps2 for ph in spec.phases if ph.max_accel_mps2 is not None]
        for rows, cap in zip(self._accel_rows, caps):
            other._ubg[rows] = cap
        other._newton = None          # the Newton methods keep their own bounds: built for the copy on first use
        other._barrier = None
        return other

    def backend(self, name: str) -> Backend:
        """The backend ``name`` (:data:`~..solvers.backend.BACKENDS`) on this NLP; the Newton methods' are built
        on first use."""
        if name == 'ipopt' or name == 'ipopt_warm':
            return IpoptBackend(self.nlp, self._ipopt, warm=name == 'ipopt_warm')
        if name == 'kkt_newton':
            return KKTNewtonBackend(self.newton)
        if name == 'barrier_newton':
            return BarrierNewtonBackend(self.barrier_newton, self.tol)
        raise ValueError(f'no backend {name!r}')

    # --- packing -------------------------------------------------------------------------------------

    def phase_fractions(self, x: np.ndarray) -> list[float]:
        out = []
        for sl, ph in zip(self._slices, self.spec.phases):
            out.append(float(x[sl['theta']][0]) if sl['theta'] is not None else ph.duration_fraction)
        return out

    def pack(self, guess: list[PhaseTrajectory], target_speed_mps: float) -> np.ndarray:
        """Decision vector from SI trajectories at each phase's LGL points (absolute times)."""
        x = np.zeros(self.n_w)
        tf = self.spec.horizon_s
        scale = target_speed_mps * tf
        for sl, ph, tr in zip(self._slices, self.spec.phases, guess):
            x[sl['s']] = tr.distance_m / scale
            x[sl['v']] = tr.speed_mps / (target_speed_mps if self.spec.mode is Mode.FIXED else SPEED_REF_MPS)
            x[sl['soc']] = tr.soc * SOC_SCALE
            x[sl['pe']] = tr.engine_power_w / POWER_SCALE_W
            x[sl['pm']] = tr.motor_power_w / POWER_SCALE_W
            if sl['theta'] is not None:
                x[sl['theta']] = (tr.t_s[-1] - tr.t_s[0]) / tf
        return np.clip(x, self._lbw, self._ubw)

    def carry_multipliers(self, other: 'Transcription', lam_x, lam_g, sources) -> tuple[np.ndarray, np.ndarray]:
        """The multipliers (lam_x, lam_g) of an optimum of ``other`` (another structure), carried onto this
        NLP as a start: phase q's blocks from phase ``sources[q]`` of ``other`` (None: zeros), the knot after q
        from the knot after sources[q] where sources[q + 1] follows it there, the boundary's rows by name;
        blocks of another size are zeros."""
        def origin(part):
            if part[0] == 'phase':
                return None if sources[part[1]] is None else ('phase', sources[part[1]])
            if part[0] == 'knot':
                a, b = sources[part[1]], sources[part[1] + 1]
                return ('knot', a) if a is not None and b == a + 1 else None
            return part
        carried = []
        for blocks, theirs, lam, size in ((self._w_blocks, other._w_blocks, lam_x, len(self._lbw)),
                                          (self._g_blocks, other._g_blocks, lam_g, len(self._lbg))):
            out = np.zeros(size)
            for (part, name), sl in blocks.items():
                src = theirs.get((origin(part), name))
                if src is not None and src.stop - src.start == sl.stop - sl.start:
                    out[sl] = lam[src]
            carried.append(out)
        return carried[0], carried[1]

    def shift_soc(self, x: np.ndarray, dsoc: float) -> np.ndarray:
        """Copy of a decision vector with every SOC value moved by dsoc (a fraction)."""
        x = np.array(x, dtype=float)
        for sl in self._slices:
            x[sl['soc']] += dsoc * SOC_SCALE
        return x

    def unpack(self, x: np.ndarray, target_speed_mps: float) -> list[PhaseTrajectory]:
        tf = self.spec.horizon_s
        scale = target_speed_mps * tf
        out, t0 = [], 0.0
        for sl, ph, frac in zip(self._slices, self.spec.phases, self.phase_fractions(x)):
            tau = lgl_nodes(ph.n_points)
            dur = frac * tf
            out.append(PhaseTrajectory(
                t_s=t0 + (tau + 1.0) * dur / 2.0,                        # inverse of eq. (16)
                distance_m=x[sl['s']] * scale,
                speed_mps=x[sl['v']] * (target_speed_mps if self.spec.mode is Mode.FIXED else SPEED_REF_MPS),
                soc=x[sl['soc']] / SOC_SCALE,
                engine_power_w=x[sl['pe']] * POWER_SCALE_W,
                motor_power_w=x[sl['pm']] * POWER_SCALE_W,
            ))
            t0 += dur
        return out

    # --- solving -------------------------------------------------------------------------------------

    def start(self, target_speed_mps: float, soc0: float, guess: list[PhaseTrajectory] | None = None,
              x0: np.ndarray | None = None, lam_x0=None, lam_g0=None, deadline: float = float('inf'),
              parameters=None, linearization: Linearization | None = None, max_iter: int | None = None) -> Start:
        """A backend's start: the scaled point from a guess (SI trajectories) or ``x0`` itself, at the
        parameters of (target speed m/s, SOC_0 as a fraction and, closed-loop family only, ``parameters``:
        the values of CLOSED_LOOP_PARAMETERS then the grade preview, per cent)."""
        if x0 is None:
            x0 = self.pack(guess, target_speed_mps)
        p = np.asarray(self.parameter_vector(target_speed_mps, soc0, parameters), float)
        return Start(x0=x0, p=p, lam_x0=lam_x0, lam_g0=lam_g0, linearization=linearization, deadline=deadline,
                     max_iter=max_iter)

    def solution(self, result: SolverResult, start: Start, target_speed_mps: float) -> NLPSolution:
        """A backend's result as an NLPSolution (SI trajectories, the start's parameter values)."""
        phases = self.unpack(result.x, target_speed_mps)
        knots = [ph.t_s[-1] for ph in phases[:-1]]
        return NLPSolution(
            phases=phases, knot_times_s=knots, fuel_l_per_100km=float(result.f), success=result.success,
            status=result.status, iterations=result.iterations, solve_time_s=result.solve_time_s, x=result.x,
            lam_x=result.lam_x, lam_g=result.lam_g, charging_modes=[ph.charging for ph in self.spec.phases],
            parameters=start.p)

    def solve(self, target_speed_mps: float, soc0: float, guess: list[PhaseTrajectory] | None = None,
              x0: np.ndarray | None = None, lam_x0=None, lam_g0=None,
              deadline: float = float('inf'), parameters=None, max_iter: int | None = None) -> NLPSolution:
        """IPOPT from a guess (SI trajectories), or from a scaled point x0; with both multipliers given,
        the warm-start solver. Target speed in m/s, SOC as a fraction. ``deadline``: a
        ``time.perf_counter()`` value after which IPOPT stops (status ``DEADLINE_STATUS``); ``max_iter``: this
        call's iteration limit below the solver's own (the same status).
        ``parameters``: closed-loop family only, the values of CLOSED_LOOP_PARAMETERS then the grade
        preview (per cent)."""
        start = self.start(target_speed_mps, soc0, guess, x0, lam_x0, lam_g0, deadline, parameters,
                           max_iter=max_iter)
        warm = lam_x0 is not None and lam_g0 is not None
        return self.solution(self.backend('ipopt_warm' if warm else 'ipopt').solve(start), start, target_speed_mps)

    def solve_barrier(self, target_speed_mps: float, soc0: float, guess: list[PhaseTrajectory], lam_x0, lam_g0,
                      deadline: float = float('inf'), parameters=None) -> NLPSolution | None:
        """A warm re-plan by Newton's method on the barrier problem (:mod:`~..solvers.barrier_newton`) from a
        guess near the optimum and the multipliers of a previous optimum, to this transcription's tolerance;
        None if it does not converge (``barrier_newton.last_failure`` says why: then solve with IPOPT)."""
        began = time.perf_counter()
        start = self.start(target_speed_mps, soc0, guess, None, lam_x0, lam_g0, deadline, parameters)
        return self._newton_solution(self.backend('barrier_newton').solve(start), start, target_speed_mps, began)

    def parameter_vector(self, target_speed_mps: float, soc0: float, parameters=None) -> list[float]:
        """The NLP's parameter values (:func:`~.closed_loop_parameters.parameter_vector`)."""
        return parameter_vector(self.spec, target_speed_mps, soc0, parameters)

    def linearize(self, sol: NLPSolution) -> Linearization | None:
        """The factorised KKT matrix at an optimum ``sol`` of this NLP, at the parameters it was solved for
        (:meth:`KKTNewton.linearize`)."""
        return self.newton.linearize(sol.x, sol.lam_x, sol.lam_g, sol.parameters)

    def linearization(self, sol: NLPSolution) -> Linearization | None:
        """``sol.linearization``, made by :meth:`linearize` on first use and kept on ``sol`` (False there
        if it cannot be made, so that it is tried once); None if there is none."""
        if sol.linearization is None:
            sol.linearization = self.linearize(sol) or False
        return sol.linearization or None

    def solve_newton(self, lin: Linearization, target_speed_mps: float, soc0: float, x0: np.ndarray,
                     lam_g0=None, lam_x0=None, deadline: float = float('inf'),
                     parameters=None) -> NLPSolution | None:
        """Newton's method from a nearby optimum's point ``x0`` on its linearisation ``lin``
        (:meth:`KKTNewton.solve`): the optimum as an NLPSolution, or None (then solve with IPOPT)."""
        began = time.perf_counter()
        start = self.start(target_speed_mps, soc0, None, x0, lam_x0, lam_g0, deadline, parameters, lin)
        result = self.backend('kkt_newton').solve(start)
        sol = self._newton_solution(result, start, target_speed_mps, began)
        if sol is not None:
            sol.linearization = result.linearization   # ``lin``, or where the steps factorised again
        return sol

    def accept_kkt_point(self, target_speed_mps: float, soc0: float, x0: np.ndarray, lam_x0, lam_g0,
                         parameters=None, linearization: Linearization | None = None) -> NLPSolution | None:
        """A start that already is a KKT point at this request, with its multipliers
        (:meth:`KKTNewton.kkt_point`), as an NLPSolution of no iteration; None otherwise (or without multipliers).
        ``linearization``: its source's, kept (a point moved by an exact symmetry has the same KKT matrix)."""
        if lam_x0 is None or lam_g0 is None:
            return None
        began = time.perf_counter()
        start = self.start(target_speed_mps, soc0, None, x0, lam_x0, lam_g0, parameters=parameters)
        res = self.newton.kkt_point(start.x0, lam_x0, lam_g0, start.p)
        if res is None:
            return None
        result = SolverResult(success=True, status=NEWTON_STATUS, iterations=0, solve_time_s=0.0, x=res.x,
                              lam_x=res.lam_x, lam_g=res.lam_g, f=res.f)
        sol = self._newton_solution(result, start, target_speed_mps, began)
        sol.linearization, sol.linearization_inherited = linearization, bool(linearization)
        return sol

    def solve_newton_from(self, guess: list[PhaseTrajectory], target_speed_mps: float, soc0: float,
                          deadline: float = float('inf')) -> NLPSolution | None:
        """Newton's method on the KKT system from a start that is not an NLP solution but may be (nearly)
        one, e.g. an exact plan: its multipliers estimated by least squares
        (:meth:`KKTNewton.estimate_multipliers`), the KKT matrix factorised there, then the chord steps of
        :meth:`solve_newton`. The optimum (with that linearisation kept for later re-plans), or None (then
        solve with IPOPT)."""
        began = time.perf_counter()
        start = self.start(target_speed_mps, soc0, guess, deadline=deadline)
        result = self.backend('kkt_newton').solve(start)
        sol = self._newton_solution(result, start, target_speed_mps, began)   # time with the estimate and the LU
        if sol is not None:
            sol.linearization = result.linearization
        return sol

    def _newton_solution(self, result: SolverResult, start: Start, target_speed_mps: float,
                         began: float) -> NLPSolution | None:
        """A Newton method's result as an NLPSolution timed from ``began``, or None where it declined."""
        if not result.success:
            return None
        sol = self.solution(result, start, target_speed_mps)
        sol.solve_time_s = time.perf_counter() - began
        return sol
