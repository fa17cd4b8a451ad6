"""The closed loop's hold candidate: what holding the target costs from the measured state, on the road ahead.

:func:`hold_candidate` drives the model under the baseline cruise control
(:class:`~hev_cruise_planner.sim.baseline.BaselineCruiseController`) for the plan's horizon, 48-100 steps of
HOLD_STEP_S: the plant (:mod:`~hev_cruise_planner.sim.plant`) in Python takes 2.3-4.4 ms of every re-plan on a
flat road, about 3 ms on the hills; compiled 0.2 ms and 0.8 ms (a preview of 221 points). The plant's limits
and step and the controller's command are written once for floats and for CasADi SX (:mod:`.scalar`), so
the same code traces into a CasADi function of one step, run ``STEPS`` times (``mapaccum``) and compiled by
:mod:`.codegen` in the background on first use; until it is ready, or where it does not apply, the Python
path runs. What it gives is the Python path's to the last bit (``test/test_hold.py``), with two checks
that send a call back to the Python path: the speed stays above the model's minimum at every stage of every
step (else the Python path raises the plant's error), and the inverse of the battery power converged within
the iterations unrolled (:class:`~.scalar.SXOps`).

On a grade the road ahead (the preview as a :class:`~.road.GradeProfile`: linear between its points, flat
outside) is traced too, as NumPy's ``interp`` computes it (:func:`_interp`): a function per number of points
(one per target speed in a drive; 10 s to compile for 221), with the points as parameters. Pure CasADi/NumPy,
no ROS.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..sim.baseline import BaselineCruiseController, baseline_command
from ..sim.drive import Measurement
from ..sim.plant import (
    VehiclePlant,
    applied_powers,
    clamped_soc,
    derivatives,
    engine_power_limit_w,
    motor_power_limits,
    rk4,
    substeps,
)
from ..solvers import codegen
from ..solvers.build_lock import CASADI_BUILD_LOCK
from ..solvers.evaluation import bind
from ..vehicle import model
from ..vehicle.params import HEVParams
from ..vehicle.road import GradePreview, GradeProfile
from ..vehicle.scalar import SXOps
from .plan import ENGINE_ON_THRESHOLD_W

HOLD_STEP_S = 1.0                    # step of the hold candidate's simulation, s
STEPS = 128                  # steps of one call (holds up to this many steps; longer ones run in Python)
_STATE = 7                   # distance, speed, SOC, fuel, the controller's integral, engine on (0/1), starts
_OUTPUTS = 6                 # engine power, motor + brake power, speed and SOC at the step's start, checks


def _interp(x, xp, fp):
    """``np.interp(x, xp, fp, left=0.0, right=0.0)`` for one SX x and n >= 2 SX points (xp increasing): each
    segment's value by NumPy's arithmetic (the slope, then slope (x - xp_j) + fp_j; fp_j at x = xp_j; fp at the
    last point), the one whose segment holds x selected and the others exactly zero."""
    n = xp.numel()
    total = ca.if_else(x == xp[n - 1], fp[n - 1], 0.0)
    for j in range(n - 1):
        slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j])
        value = ca.if_else(x == xp[j], fp[j], slope * (x - xp[j]) + fp[j])
        total = total + ca.if_else(ca.logic_and(x >= xp[j], x < xp[j + 1]), value, 0.0)
    return total


def step_function(p: HEVParams, step_s: float, engine_on_threshold_w: float, road_points: int = 0) -> ca.Function:
    """One step of the hold candidate: (state, (target m/s, SOC reference[, the road's distances m, its grades
    %])) -> (next state, (P_e, P_m + brake, speed, SOC at the start, the lowest speed any stage saw, 1 if the
    inverses converged)). ``road_points``: 0 for a flat road, else the number of the road's points."""
    ops = SXOps()
    state, par = ca.SX.sym('state', _STATE), ca.SX.sym('par', 2 + 2 * road_points)
    s, v, soc, fuel, integral, on, starts = (state[i] for i in range(_STATE))
    if road_points:
        xp, fp = par[2:2 + road_points], par[2 + road_points:]

        def grade_at(distance):
            return _interp(distance, xp, fp)
    else:
        def grade_at(distance):
            return None
    gains = BaselineCruiseController(p, p.max_speed)         # its default gains
    limits = (engine_power_limit_w(p, v, ops), *motor_power_limits(p, v, soc, step_s, ops))
    pe_cmd, pm_cmd, integral_next = baseline_command(p, (gains.kp, gains.ki, gains.k_soc), par[0], par[1], v, soc,
                                                     integral, grade_at(s), step_s, limits, ops)
    pe, pm, brake = applied_powers(pe_cmd, pm_cmd, *limits, ops)
    speeds = []

    def rhs(y):
        speeds.append(y[1])
        return derivatives(p, y, pe, pm, brake, grade_at(y[0]), ops)
    n = substeps(step_s, step_s)
    y = rk4(rhs, (s, v, soc), step_s / n, n)
    speeds.append(y[1])
    now_on = pe > engine_on_threshold_w
    following = ca.vertcat(y[0], y[1], clamped_soc(p, y[2], ops), fuel + model.fuel_rate_l_per_s(p, pe) * step_s,
                           integral_next, now_on, starts + ca.logic_and(now_on, ca.logic_not(on)))
    checks = ca.vertcat(ca.mmin(ca.vertcat(*speeds)), ca.mmin(ca.vertcat(*ops.guards)) if ops.guards else 1.0)
    return ca.Function('hold_step', [state, par], [following, ca.vertcat(pe, pm + brake, v, soc, checks)])


class _Compiled:
    """The compiled STEPS-step function of one vehicle and road size, and its buffers (one call at a time)."""

    def __init__(self, function: ca.Function, road_points: int):
        self.function = function
        self.road_points = road_points
        self.initial, self.par = np.zeros(_STATE), np.zeros((2 + 2 * road_points) * STEPS)
        self.states, self.outputs = np.zeros(_STATE * STEPS), np.zeros(_OUTPUTS * STEPS)
        self.call = bind(function, (self.initial, self.par), (self.states, self.outputs))
        self.lock = threading.Lock()


_READY: dict = {}            # HEVParams -> _Compiled, or None while it is being built or compiled


def compiled_hold(p: HEVParams, step_s: float, engine_on_threshold_w: float,
                  road_points: int = 0) -> _Compiled | None:
    """The compiled hold of this vehicle on a flat road (``road_points`` 0) or on a road of that many points,
    or None (then it is built and compiled in the background)."""
    key = (p, step_s, engine_on_threshold_w, road_points)
    if key in _READY:
        return _READY[key]
    _READY[key] = None
    if not codegen.enabled():
        return None

    def build():
        with CASADI_BUILD_LOCK:
            function = step_function(p, step_s, engine_on_threshold_w, road_points).mapaccum('hold_candidate', STEPS)
        codegen.compiled_later(function, lambda compiled: _READY.__setitem__(key, _Compiled(compiled, road_points)))
    threading.Thread(target=build, name='hold-candidate-build', daemon=True).start()
    return None


def run(compiled: _Compiled, p: HEVParams, v0: float, soc0: float, target_speed_mps: float, soc_reference: float,
        steps: int, engine_on: bool, road: GradeProfile | None = None):
    """(per-step engine power, motor + brake power, speed, SOC; final distance, speed, SOC, fuel, starts) of
    ``steps`` <= STEPS steps from (v0, soc0) (on ``road``, of compiled.road_points points, from its distance
    0), or None where a check sends the call to the Python path."""
    with compiled.lock:
        compiled.initial[:] = (0.0, v0, soc0, 0.0, 0.0, float(engine_on), 0.0)
        par = compiled.par.reshape((STEPS, -1))
        par[:, 0], par[:, 1] = target_speed_mps, soc_reference
        if compiled.road_points:
            par[:, 2:2 + compiled.road_points] = road.distance_m
            par[:, 2 + compiled.road_points:] = road.grades_percent
        compiled.call()
        states = compiled.states.reshape((STEPS, _STATE))[:steps]
        out = compiled.outputs.reshape((STEPS, _OUTPUTS))[:steps]
        if not (np.all(out[:, 4] > p.vehicle.min_speed) and np.all(out[:, 5] == 1.0)):
            return None
        last = states[-1]
        return (out[:, 0].copy(), out[:, 1].copy(), out[:, 2].copy(), out[:, 3].copy(),
                float(last[0]), float(last[1]), float(last[2]), float(last[3]), int(round(last[6])))


@dataclass
class HoldCandidate:
    """Holding the target from the measured state (the baseline cruise control on the model), sampled."""

    step_s: float
    engine_power_w: np.ndarray
    motor_power_w: np.ndarray
    fuel_l: float
    distance_m: float
    final_speed_mps: float
    final_soc: float
    starts: int
    speed_mps: np.ndarray | None = None      # the model's speed and SOC at the start of each step
    soc: np.ndarray | None = None


def hold_candidate(p: HEVParams, v0: float, soc0: float, target_speed_mps: float, soc_end: float,
                   duration_s: float, grade: GradePreview | None, engine_on: bool) -> HoldCandidate:
    """Drive the model (no mass error) on the road ahead under
    :class:`~hev_cruise_planner.sim.baseline.BaselineCruiseController` for ``duration_s``, charge-sustaining
    towards ``soc_end``; at HOLD_STEP_S. By the compiled copy of the same steps once there is one (:func:`run`:
    the same numbers)."""
    road = grade.to_profile(0.0) if grade is not None and np.any(grade.values != 0.0) else None
    # the plant and the controller check the request (and clip the SOC) for the compiled path too
    plant = VehiclePlant(p, v0, min(max(soc0, p.battery.soc_min), p.battery.soc_max), road=road,
                         max_substep_s=HOLD_STEP_S)
    ctrl = BaselineCruiseController(p, target_speed_mps, soc_reference=soc_end)
    # whole steps, rounded up beyond a rounding only: a horizon summed from the plan's phases (100.00000000000001 s)
    # is not one step longer than it
    n = substeps(duration_s, HOLD_STEP_S)
    if n <= STEPS and (road is None or road.constant_percent is None):
        points = 0 if road is None else road.distance_m.size
        compiled = compiled_hold(p, HOLD_STEP_S, ENGINE_ON_THRESHOLD_W, points)
        reference = plant.state.soc if ctrl.soc_reference is None else ctrl.soc_reference
        result = (run(compiled, p, plant.state.speed_mps, plant.state.soc, ctrl.target_speed_mps, reference, n,
                           engine_on, road) if compiled is not None else None)
        if result is not None:
            pe, pm, speed, soc, distance, final_speed, final_soc, fuel, starts = result
            return HoldCandidate(HOLD_STEP_S, pe, pm, fuel, distance, final_speed, final_soc, starts, speed, soc)
    pe, pm, speed, soc = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    starts, on = 0, engine_on
    for k in range(n):
        st = plant.state
        speed[k], soc[k] = st.speed_mps, st.soc
        meas = Measurement(st.t_s, st.distance_m, st.speed_mps, st.soc)
        applied = plant.step(*ctrl.command(meas, plant.grade_percent(), HOLD_STEP_S), HOLD_STEP_S)
        pe[k], pm[k] = applied.engine_power_w, applied.motor_power_w + applied.brake_power_w
        now_on = applied.engine_power_w > ENGINE_ON_THRESHOLD_W
        starts += int(now_on and not on)
        on = now_on
    st = plant.state
    return HoldCandidate(HOLD_STEP_S, pe, pm, st.fuel_l, st.distance_m, st.speed_mps, st.soc, starts, speed, soc)
