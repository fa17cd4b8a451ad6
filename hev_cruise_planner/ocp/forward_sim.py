"""Forward simulation of a plan: the check that a collocated solution is a real trajectory.

The controls of each phase are Lagrange-interpolated through their LGL values (eq. 18) and the plant
ODEs (eqs. 4, 6) plus the fuel integral are integrated with a tight-tolerance integrator from the plan's
initial state, phase after phase. The mismatch at the end of the horizon in speed, SOC and fuel is what the
plan's users are told.

:func:`forward_simulate` uses CasADi's CVODES (BDF/Adams with error control, rtol 1e-11), with the
interpolating polynomial written in the Legendre basis; one integrator per (vehicle, points per phase) is
built once and cached, so a check costs about a millisecond; on a flat road a fixed-step Dormand-Prince
integration with its own error estimate serves first (12 steps a phase; a phase whose estimate takes more than
its share of the tolerance again in as many more steps as it needs, as at free 10-17 km/h, where the CVT-ratio
cap kinks the pulse). It takes an optional road grade ahead of the plan's
start (a :class:`~.road.GradePreview`, the closed-loop plans); without it the road is flat, as in the paper,
and nothing changes. :func:`confirm` is the acceptance check of a solved point; its limits and the
integrators' tolerances are in :mod:`..solvers.options`. (The tests cross-check against an independent
reference with SciPy's DOP853, test/reference_sim.py.)
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np
from numpy.polynomial import legendre

from ..solvers import codegen
from ..solvers.build_lock import CASADI_BUILD_LOCK
from ..solvers.options import (
    FAST_SIM_MAX_STEPS,
    FAST_SIM_RTOL,
    FAST_SIM_STEPS,
    FAST_SIM_TOL,
    VERIFY_FUEL_REL_TOL,
    VERIFY_SOC_TOL,
    VERIFY_SPEED_REL_TOL,
)
from ..vehicle import model
from ..vehicle.params import HEVParams
from ..vehicle.road import GradePreview, preview_grade
from ..vehicle.scalar import SXOps
from .lgl import lagrange_interpolate, lgl_nodes, lgl_weights
from .problem import PhaseTrajectory


@dataclass
class ForwardSimResult:
    fuel_l: float
    distance_m: float
    final_speed_mps: float
    final_soc: float
    fuel_rel_error: float            # (simulated - planned) / planned fuel
    terminal_speed_error_mps: float  # simulated - planned v(t_f)
    terminal_soc_error: float        # simulated - planned SOC(t_f)

    def to_dict(self) -> dict:
        return {'fuel_rel_error': self.fuel_rel_error,
                'terminal_speed_error_mps': self.terminal_speed_error_mps,
                'terminal_soc_error': self.terminal_soc_error}


def planned_fuel_l(p: HEVParams, phases: list[PhaseTrajectory]) -> float:
    """Fuel of a plan by LGL quadrature (eq. 21 numerator), l."""
    total = 0.0
    for ph in phases:
        n = ph.t_s.size
        half_dt = (ph.t_s[-1] - ph.t_s[0]) / 2.0
        total += half_dt * float(np.dot(lgl_weights(n), model.fuel_rate_l_per_s(p, ph.engine_power_w)))
    return total


def result_from_end_state(p: HEVParams, phases: list[PhaseTrajectory], y) -> ForwardSimResult:
    """The result of a simulation that ended in the state y = (s, v, SOC, fuel), against the plan."""
    planned = planned_fuel_l(p, phases)
    last = phases[-1]
    return ForwardSimResult(
        fuel_l=float(y[3]), distance_m=float(y[0]), final_speed_mps=float(y[1]), final_soc=float(y[2]),
        fuel_rel_error=float((y[3] - planned) / planned) if planned > 0 else float(y[3]),
        terminal_speed_error_mps=float(y[1] - last.speed_mps[-1]),
        terminal_soc_error=float(y[2] - last.soc[-1]))


@lru_cache(maxsize=32)
def _casadi_phase_integrator(p: HEVParams, n_points: int, rtol: float, grade_samples: int = 0,
                             grade_step_m: float = 0.0, grade_rounding_steps: float = 0.0):
    """CVODES integrator of one phase; parameters: duration and the controls' Legendre coefficients
    (and, with ``grade_samples``, the grade preview's values, per cent, every ``grade_step_m`` from s = 0,
    joined as :func:`~.road.preview_grade` with ``grade_rounding_steps`` does).

    The integrator's own time runs over [0, 1]; tau = -1 + 2 t' is carried as a fifth state.
    Returns (integrator, inverse Legendre-Vandermonde matrix of the phase's LGL points).
    """
    tau_nodes = lgl_nodes(n_points)
    vander_inv = np.linalg.inv(legendre.legvander(tau_nodes, n_points - 1))
    x = ca.SX.sym('x', 5)                        # s, v, SOC, fuel, tau
    duration = ca.SX.sym('duration')
    ce = ca.SX.sym('ce', n_points)
    cm = ca.SX.sym('cm', n_points)
    tau = x[4]
    basis = [1.0, tau]                           # Legendre polynomials by their recurrence
    for k in range(1, n_points - 1):
        basis.append(((2 * k + 1) * tau * basis[k] - k * basis[k - 1]) / (k + 1))
    basis = ca.vertcat(*basis[:n_points])
    pe = ca.fmax(ca.dot(ce, basis), 0.0)        # an engine delivers no negative power
    pm = ca.dot(cm, basis)
    v = x[1]
    # battery power by the sign of the interpolated motor power (eqs. 7, 8), as the real plant does
    pb = model.battery_power_any_sign(p, v, pm, SXOps())
    grade_values = ca.SX.sym('grade', grade_samples)
    grade = (preview_grade(grade_values, grade_step_m, x[0], rounding_steps=grade_rounding_steps)
             if grade_samples else None)
    ode = duration * ca.vertcat(v, model.acceleration(p, v, pe, pm, grade), model.soc_rate(p, pb),
                                model.fuel_rate_l_per_s(p, pe), 2.0 / duration)
    opts = {'abstol': rtol * 1e-3, 'reltol': rtol, 'max_num_steps': 50000}
    with CASADI_BUILD_LOCK:       # building CasADi functions is not thread-safe (see transcription)
        integ = ca.integrator('phase_sim', 'cvodes',
                              {'x': x, 'p': ca.vertcat(duration, ce, cm, grade_values), 'ode': ode}, 0.0, 1.0,
                              opts)
    return integ, vander_inv


# Dormand-Prince 5(4) (the tableau of MATLAB's ode45 and SciPy's RK45)
_DP_C = np.array([0.0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1.0, 1.0])
_DP_A = [[], [1 / 5], [3 / 40, 9 / 40], [44 / 45, -56 / 15, 32 / 9],
         [19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729],
         [9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656],
         [35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84]]
_DP_B5 = np.array([35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84, 0.0])
_DP_B4 = np.array([5179 / 57600, 0.0, 7571 / 16695, 393 / 640, -92097 / 339200, 187 / 2100, 1 / 40])

@lru_cache(maxsize=8)
def _dopri_step(p: HEVParams) -> ca.Function:
    """One Dormand-Prince step: (state, h, P_e and P_m at the 7 stages) -> (5th-order state, |5th - 4th|)."""
    y = ca.SX.sym('y', 4)
    h = ca.SX.sym('h')
    pe, pm = ca.SX.sym('pe', 7), ca.SX.sym('pm', 7)

    def rate(state, j):
        v = state[1]
        # battery power by the sign of the interpolated motor power (eqs. 7, 8), as the real plant does
        pb = model.battery_power_any_sign(p, v, pm[j], SXOps())
        return ca.vertcat(v, model.acceleration(p, v, pe[j], pm[j]), model.soc_rate(p, pb),
                          model.fuel_rate_l_per_s(p, pe[j]))

    k = []
    for j in range(7):
        k.append(rate(y + h * sum((a * kk for a, kk in zip(_DP_A[j], k)), ca.SX.zeros(4)), j))
    y5 = y + h * sum((b * kk for b, kk in zip(_DP_B5, k)), ca.SX.zeros(4))
    err = ca.fabs(h * sum(((b5 - b4) * kk for b5, b4, kk in zip(_DP_B5, _DP_B4, k)), ca.SX.zeros(4)))
    with CASADI_BUILD_LOCK:
        return ca.Function('dopri_step', [y, h, pe, pm], [y5, err])


@lru_cache(maxsize=32)
def _dopri_phase_function(p: HEVParams, n_points: int, steps: int = FAST_SIM_STEPS):
    """Dormand-Prince 5(4) with ``steps`` equal steps over one phase on a flat road, as one CasADi
    function: (start state s, v, SOC, fuel; duration; P_e and P_m at the LGL points) -> (end state by the
    5th-order solution, sum of |5th - 4th order| over the steps per state: the error estimate).

    The controls are the Lagrange interpolants through the LGL values (eq. 18); the stage times are fixed
    fractions of the phase, so the interpolation is a constant matrix.
    """
    tau_nodes = lgl_nodes(n_points)
    stage_tau = (-1.0 + 2.0 * (np.arange(steps)[:, None] + _DP_C[None, :]) / steps).ravel()
    interp = ca.DM(lagrange_interpolate(tau_nodes, np.eye(n_points), stage_tau))
    step = _dopri_step(p)
    y0 = ca.SX.sym('y0', 4)
    duration = ca.SX.sym('duration')
    pe_nodes, pm_nodes = ca.SX.sym('pe', n_points), ca.SX.sym('pm', n_points)
    pe_all = ca.fmax(ca.mtimes(interp, pe_nodes), 0.0)      # an engine delivers no negative power
    pm_all = ca.mtimes(interp, pm_nodes)
    h = duration / steps
    y, err = y0, ca.SX.zeros(4)
    for i in range(steps):          # each call inlines the step's expression (built once, in C++)
        y, e = step(y, h, pe_all[7 * i:7 * i + 7], pm_all[7 * i:7 * i + 7])
        err = err + e
    with CASADI_BUILD_LOCK:
        return ca.Function('phase_dopri', [y0, duration, pe_nodes, pm_nodes], [y, err])


def forward_simulate(p: HEVParams, phases: list[PhaseTrajectory], rtol: float = FAST_SIM_RTOL,
                     grade: GradePreview | None = None) -> ForwardSimResult:
    """Integrate the plant under the plan's interpolated controls; compare with the plan.

    On a flat road at the default tolerance or a looser one, a fixed-step Dormand-Prince 5(4) integration
    is tried first (:func:`_forward_simulate_fast`, several times cheaper) and used if its own error estimate
    is within FAST_SIM_TOL (scaled by rtol / FAST_SIM_RTOL), after refining the phases that need it; otherwise,
    and on a grade, CVODES with error control at ``rtol``.

    The battery power takes the sign of the interpolated motor power (eqs. 7, 8), as the real plant does.
    ``grade``: the road ahead of the plan's start (distance 0), as the closed-loop NLP sees it
    (:func:`~.road.preview_grade`, its ``rounding_steps`` included); None: flat. Raises RuntimeError if the
    integration fails (e.g. the speed collapses under a bad plan).
    """
    if grade is None and rtol >= FAST_SIM_RTOL:
        fast = _forward_simulate_fast(p, phases, rtol / FAST_SIM_RTOL)
        if fast is not None:
            return fast
    y = np.array([phases[0].distance_m[0], phases[0].speed_mps[0], phases[0].soc[0], 0.0])
    if grade is not None and grade.s0_m != 0.0:
        raise ValueError('forward_simulate: the grade preview must start at the plan (s0_m = 0)')
    n_grade, step, rounding = ((grade.values.size, float(grade.step_m), float(grade.rounding_steps))
                               if grade is not None else (0, 0.0, 0.0))
    for ph in phases:
        duration = float(ph.t_s[-1] - ph.t_s[0])
        if duration <= 0:
            continue
        integ, vander_inv = _casadi_phase_integrator(p, ph.t_s.size, rtol, n_grade, step, rounding)
        par = np.concatenate(([duration], vander_inv @ ph.engine_power_w, vander_inv @ ph.motor_power_w,
                              grade.values if grade is not None else []))
        try:
            out = integ(x0=np.concatenate((y, [-1.0])), p=par)
        except RuntimeError as exc:
            raise RuntimeError(f'forward simulation failed: {str(exc).splitlines()[0]}') from None
        y = np.asarray(out['xf']).ravel()[:4]
        if not np.all(np.isfinite(y)) or y[1] <= 0:
            raise RuntimeError('forward simulation failed: the speed collapsed')
    return result_from_end_state(p, phases, y)


class _PhaseEvaluator:
    """:func:`_dopri_phase_function` bound to NumPy buffers (CasADi's FunctionBuffer): a call costs the
    arithmetic, not the conversion of its arguments (110 us against 310 us for a 15-point phase). One per
    thread, as the buffers are shared state."""

    def __init__(self, function: ca.Function, n_points: int):
        self.function = function
        self.y, self.duration = np.zeros(4), np.zeros(1)
        self.pe, self.pm = np.zeros(n_points), np.zeros(n_points)
        self.end, self.estimate = np.zeros(4), np.zeros(4)
        self.buffer, self._evaluate = function.buffer()
        for i, a in enumerate((self.y, self.duration, self.pe, self.pm)):
            self.buffer.set_arg(i, memoryview(a))
        for i, a in enumerate((self.end, self.estimate)):
            self.buffer.set_res(i, memoryview(a))

    def __call__(self, y, duration, pe, pm):
        self.y[:], self.duration[0], self.pe[:], self.pm[:] = y, duration, pe, pm
        self._evaluate()
        return self.end.copy(), self.estimate.copy()


_EVALUATORS = threading.local()
_COMPILED: dict = {}        # the phase function -> its compiled copy (:mod:`.codegen`), once there is one


def _phase_function(p: HEVParams, n_points: int, steps: int = FAST_SIM_STEPS) -> ca.Function:
    """:func:`_dopri_phase_function`; with the default steps compiled when a compiled copy is ready (asked for
    on first use). The refined ones (the rare second pass, :func:`_refined_steps`) are not compiled: large C
    files for calls that cost 0.1-0.5 ms as they are."""
    function = _dopri_phase_function(p, n_points, steps)
    if steps != FAST_SIM_STEPS:
        return function
    if function not in _COMPILED:
        _COMPILED[function] = None
        ready = codegen.compiled(function, on_ready=lambda compiled: _COMPILED.__setitem__(function, compiled))
        if ready is not None:
            _COMPILED[function] = ready
    return _COMPILED[function] or function


def _phase_evaluator(p: HEVParams, n_points: int, steps: int = FAST_SIM_STEPS) -> _PhaseEvaluator:
    cache = getattr(_EVALUATORS, 'cache', None)
    if cache is None:
        cache = _EVALUATORS.cache = {}
    function = _phase_function(p, n_points, steps)
    key = (p, n_points, steps)
    evaluator = cache.get(key)
    if evaluator is None or evaluator.function is not function:
        evaluator = cache[key] = _PhaseEvaluator(function, n_points)
    return evaluator


def _excess(err: np.ndarray, fuel_l: float, start_speed_mps: float, scale: float) -> float:
    """An error estimate (per state) over FAST_SIM_TOL x ``scale`` (fuel relative to ``fuel_l``, speed relative to
    the start speed), the largest ratio of the three: within the tolerance if <= 1."""
    limits = (scale * FAST_SIM_TOL['fuel'] * abs(fuel_l), scale * FAST_SIM_TOL['soc'],
              scale * FAST_SIM_TOL['speed'] * start_speed_mps)
    return max(float(e) / limit if limit > 0 else (0.0 if e <= 0 else math.inf)
               for e, limit in zip((err[3], err[2], err[1]), limits))


def _refined_steps(excess: float) -> int:
    """The steps for a phase whose FAST_SIM_STEPS-step estimate is ``excess`` x its share of the tolerance: the
    fewest of FAST_SIM_STEPS x 2^k (up to FAST_SIM_MAX_STEPS) whose estimate, falling as the 4th power of the
    step, is predicted at a quarter of the share or less; FAST_SIM_STEPS for a phase within its share."""
    steps = FAST_SIM_STEPS
    if excess <= 1.0:
        return steps
    while steps < FAST_SIM_MAX_STEPS and excess * (FAST_SIM_STEPS / steps) ** 4 > 0.25:
        steps *= 2
    return steps


def _integrate_fast(p: HEVParams, phases: list[PhaseTrajectory], steps: list[int]):
    """(end state, summed estimate, each phase's estimate), phase ``q`` in ``steps[q]`` Dormand-Prince steps;
    None if the speed collapses or a value is not finite."""
    y = np.array([phases[0].distance_m[0], phases[0].speed_mps[0], phases[0].soc[0], 0.0])
    err, each = np.zeros(4), []
    for ph, n_steps in zip(phases, steps):
        duration = float(ph.t_s[-1] - ph.t_s[0])
        if duration <= 0:
            each.append(np.zeros(4))
            continue
        y, estimate = _phase_evaluator(p, ph.t_s.size, n_steps)(y, duration, ph.engine_power_w, ph.motor_power_w)
        err += estimate
        each.append(estimate)
        if not np.isfinite(y).all() or y[1] <= 0:
            return None
    return y, err, each


def _forward_simulate_fast(p: HEVParams, phases: list[PhaseTrajectory],
                           tol_scale: float = 1.0) -> ForwardSimResult | None:
    """The fast path of :func:`forward_simulate`, or None if its error estimate exceeds FAST_SIM_TOL x
    ``tol_scale``: FAST_SIM_STEPS steps a phase; where that estimate is too large, the phases whose own
    estimate exceeds their share of the tolerance (its 1/number of phases) again, in as many more steps as
    that estimate needs (:func:`_refined_steps`)."""
    v0 = phases[0].speed_mps[0]
    run = _integrate_fast(p, phases, [FAST_SIM_STEPS] * len(phases))
    if run is None:
        return None
    y, err, each = run
    if _excess(err, y[3], v0, tol_scale) <= 1.0:
        return result_from_end_state(p, phases, y)
    share = tol_scale / len(phases)
    run = _integrate_fast(p, phases, [_refined_steps(_excess(e, y[3], v0, share)) for e in each])
    if run is None or _excess(run[1], run[0][3], v0, tol_scale) > 1.0:
        return None
    return result_from_end_state(p, phases, run[0])


# --- the acceptance check of a solved point, used by the planner and the study alike ---------------------


def phases_finite(phases: list[PhaseTrajectory]) -> bool:
    """Every time, state and control value of a trajectory is a finite number (IPOPT may report
    'success' at a point with NaNs, which would be no plan at all)."""
    return all(np.isfinite(np.concatenate([ph.t_s, ph.distance_m, ph.speed_mps, ph.soc,
                                            ph.engine_power_w, ph.motor_power_w])).all()
               for ph in phases)


def confirm(p: HEVParams, phases: list[PhaseTrajectory], target_speed_mps: float,
            simulate: bool = True, grade: GradePreview | None = None,
            soc_tol: float = VERIFY_SOC_TOL,
            speed_rel_tol: float = VERIFY_SPEED_REL_TOL,
            rtol: float = FAST_SIM_RTOL) -> tuple[ForwardSimResult | None, str | None]:
    """(forward-simulation result, None) if a solved point is a real trajectory, else (result or None, why).

    The one acceptance check of the project: the values are finite and, with ``simulate``, a forward
    simulation from the plan's initial state (on ``grade``, default flat) reproduces its fuel, terminal
    speed and terminal SOC within VERIFY_FUEL_REL_TOL, ``speed_rel_tol`` x target and ``soc_tol`` (defaults
    VERIFY_SPEED_REL_TOL and VERIFY_SOC_TOL; the closed-loop plans use their own, see
    :mod:`~hev_cruise_planner.planning.receding`). ``rtol``: the simulation's tolerance (:func:`forward_simulate`).
    """
    if not phases_finite(phases):
        return None, 'the point has non-finite values'
    if not simulate:
        return None, None
    try:
        check = forward_simulate(p, phases, rtol=rtol, grade=grade)
    except RuntimeError as exc:
        return None, f'forward simulation failed: {exc}'
    if (abs(check.fuel_rel_error) <= VERIFY_FUEL_REL_TOL
            and abs(check.terminal_speed_error_mps) <= speed_rel_tol * target_speed_mps
            and abs(check.terminal_soc_error) <= soc_tol):
        return check, None
    return check, (f'forward simulation mismatch: fuel {check.fuel_rel_error:.1e}, '
                   f'speed {check.terminal_speed_error_mps:.1e} m/s, SOC {check.terminal_soc_error:.1e}')
