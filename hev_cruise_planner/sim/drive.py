"""Closed-loop drives: a controller drives the plant (:mod:`.plant`) on a road for a while; what it cost.

:func:`drive` runs one controller on a :class:`~.plant.VehiclePlant` for ``duration_s`` seconds on a road
(:class:`~.road.GradeProfile`) from a start state (speed v0, SOC0), with the plant stepped every
``step_s`` (0.1 s) and its powers held over each step, and returns a :class:`DriveResult`. Two kinds of
controller:

- a **receding-horizon controller** (:class:`RecedingHorizonController`): every ``replan_period_s`` the
  harness gives it the measured state (:class:`Measurement`) and the road ahead (a
  :class:`~.road.GradePreview` over ``preview_m`` metres) and it returns a plan as time-sampled setpoints,
  the output of :meth:`hev_cruise_planner.planning.plan.Plan.resample`: a dict with ``t_s`` (uniform, from 0),
  ``engine_power_w`` and ``motor_power_w``. The harness follows it until the next re-plan, sample and
  hold (sample k applies from t_plan + t_k until t_plan + t_(k+1); beyond its last sample the last one is
  held). The plan is applied at the instant of the measurement: the time the controller takes is measured
  (wall clock, reported as ``replan_time_ms``) but not simulated; a controller whose plans are budgeted in
  something else than wall time (the receding-horizon planner's iterations, ``HorizonPlanner(
  max_plan_iterations=...)``) gives a drive that depends on nothing but its arguments. A
  :class:`~hev_cruise_planner.errors.PlanningError` keeps the previous plan in force (counted in
  ``plan_failures``); the first plan must succeed. The receding-horizon planner's controller
  (:class:`~hev_cruise_planner.planning.controller.HorizonController`) is one;
- a **feedback controller** (:class:`FeedbackController`), asked every step: the baseline cruise control
  (:class:`~.baseline.BaselineCruiseController`) is one.

The SOC a drive ends with is counted as fuel (:func:`~hev_cruise_planner.vehicle.equivalence.soc_fuel_equivalent_l`)
in ``DriveResult.corrected_fuel_l_per_100km``. The baseline cruise control is :mod:`.baseline`.

Pure Python, no ROS.
"""

from __future__ import annotations

import math
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np

from ..errors import PlanningError
from ..vehicle import model
from ..vehicle.equivalence import soc_fuel_equivalent_l
from ..vehicle.params import HEVParams
from ..vehicle.road import DEFAULT_PREVIEW_STEP_M, GradePreview, GradeProfile
from .plant import VehiclePlant

DEFAULT_STEP_S = 0.1
DEFAULT_PREVIEW_M = 3000.0


@dataclass(frozen=True)
class Measurement:
    """What a controller is told about the vehicle (SI units; distance along the road from the start)."""

    t_s: float
    distance_m: float
    speed_mps: float
    soc: float


class FeedbackController(ABC):
    """Asked for powers every step."""

    name = 'feedback'
    target_speed_mps: float

    @abstractmethod
    def command(self, measurement: Measurement, grade_percent: float, dt_s: float) -> tuple[float, float]:
        """(engine power W at the crankshaft, motor power W at the wheels) for the next ``dt_s`` seconds."""


class RecedingHorizonController(ABC):
    """Asked for a plan every re-plan period (see the module docstring); what the new planner implements."""

    name = 'receding_horizon'
    target_speed_mps: float

    @abstractmethod
    def plan(self, measurement: Measurement, road_ahead: GradePreview) -> dict:
        """Setpoints from now on: ``t_s`` (uniform from 0), ``engine_power_w``, ``motor_power_w`` (W).

        Raise :class:`~hev_cruise_planner.errors.PlanningError` if no plan can be made (the previous one stays
        in force).
        """


# --- the result ----------------------------------------------------------------------------------------

def _stats_ms(times_s: list[float]) -> dict:
    if not times_s:
        return {'median': None, 'p99': None, 'max': None}
    ms = np.asarray(times_s) * 1e3
    return {'median': float(np.median(ms)), 'p99': float(np.percentile(ms, 99)), 'max': float(ms.max())}


@dataclass
class DriveResult:
    """One drive. SI units unless the name says otherwise. Traces: states at the step boundaries
    (``t_s``, ``distance_m``, ``speed_mps``, ``soc``, ``fuel_l``: n + 1 values), powers and grade held over
    each step (``engine_power_w``, ``motor_power_w``, ``brake_power_w``, ``grade_percent``: n values)."""

    controller: str
    target_speed_mps: float
    duration_s: float
    step_s: float
    mass_error_percent: float
    road: str
    distance_m: float
    fuel_l: float
    soc_initial: float
    soc_final: float
    soc_fuel_equivalent_l: float
    mean_speed_mps: float                 # over the second half of the drive
    speed_min_mps: float
    speed_max_mps: float
    brake_energy_j: float                 # friction-brake energy, >= 0
    brake_time_fraction: float            # share of steps with the friction brake on
    plans: int
    plan_failures: int
    replan_times_s: list[float]
    wall_time_s: float
    traces: dict = field(repr=False, default_factory=dict)

    @property
    def fuel_l_per_100km(self) -> float:
        return model.l_per_100km(self.fuel_l, self.distance_m)

    @property
    def corrected_fuel_l_per_100km(self) -> float:
        """Fuel burnt plus the fuel equivalent of the SOC difference, l/100 km."""
        return model.l_per_100km(self.fuel_l + self.soc_fuel_equivalent_l, self.distance_m)

    @property
    def replan_time_ms(self) -> dict:
        return _stats_ms(self.replan_times_s)

    def to_dict(self, include_traces: bool = False) -> dict:
        d = {
            'controller': self.controller, 'target_speed_mps': self.target_speed_mps,
            'duration_s': self.duration_s, 'step_s': self.step_s, 'mass_error_percent': self.mass_error_percent,
            'road': self.road, 'distance_m': self.distance_m, 'fuel_l': self.fuel_l,
            'fuel_l_per_100km': self.fuel_l_per_100km,
            'corrected_fuel_l_per_100km': self.corrected_fuel_l_per_100km,
            'soc_fuel_equivalent_l': self.soc_fuel_equivalent_l, 'mean_speed_mps': self.mean_speed_mps,
            'speed_min_mps': self.speed_min_mps, 'speed_max_mps': self.speed_max_mps,
            'soc_initial': self.soc_initial, 'soc_final': self.soc_final,
            'brake_energy_j': self.brake_energy_j, 'brake_time_fraction': self.brake_time_fraction,
            'plans': self.plans, 'plan_failures': self.plan_failures, 'replan_time_ms': self.replan_time_ms,
            'wall_time_s': self.wall_time_s,
        }
        if include_traces:
            d['traces'] = {k: np.asarray(v).tolist() for k, v in self.traces.items()}
        return d


# the columns of :func:`trace_csv`, with their units in their names (docs/closed_loop.md)
TRACE_COLUMNS = ('controller', 'time_s', 'distance_m', 'speed_mps', 'soc', 'grade_percent', 'engine_power_w',
                 'motor_power_w', 'brake_power_w', 'fuel_g')


def trace_csv(results, fuel_density_kg_per_l: float) -> str:
    """The drives' traces as CSV text (header TRACE_COLUMNS, ``\\n`` line ends), one row per step boundary of each
    drive in turn: the state at ``time_s`` (distance from the start, speed, SOC, ``fuel_g`` the fuel burnt since
    the start in grams, at ``fuel_density_kg_per_l``) and the grade and powers held from it to the next row (W;
    the motor's at the wheels, negative when it charges; the friction brake's <= 0); the last row of a drive,
    its end state, has no powers or grade (empty fields). ``results``: :class:`DriveResult` objects, their
    ``controller`` names the rows."""
    lines = [','.join(TRACE_COLUMNS)]
    for r in results:
        tr = r.traces
        held = [tr[k] for k in ('grade_percent', 'engine_power_w', 'motor_power_w', 'brake_power_w')]
        fuel_g = np.asarray(tr['fuel_l']) * fuel_density_kg_per_l * 1e3
        for k in range(len(tr['t_s'])):
            state = (tr['t_s'][k], tr['distance_m'][k], tr['speed_mps'][k], tr['soc'][k])
            powers = [repr(float(x[k]) + 0.0) for x in held] if k < len(held[0]) else [''] * 4
            lines.append(','.join([r.controller, *(repr(float(x)) for x in state), *powers,
                                   repr(float(fuel_g[k]))]))
    return '\n'.join(lines) + '\n'


# --- the harness ---------------------------------------------------------------------------------------

def _check_plan(setpoints, name: str) -> tuple[float, np.ndarray, np.ndarray]:
    """(period s, engine W, motor W) of a plan returned by a controller; ValueError if it is malformed."""
    try:
        t = np.asarray(setpoints['t_s'], dtype=float)
        pe = np.asarray(setpoints['engine_power_w'], dtype=float)
        pm = np.asarray(setpoints['motor_power_w'], dtype=float)
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f'controller {name} returned no usable plan: {exc!r}') from None
    if not (t.ndim == pe.ndim == pm.ndim == 1 and t.size == pe.size == pm.size and t.size >= 1):
        raise ValueError(f'controller {name} returned arrays of different lengths or shapes')
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(pe)) and np.all(np.isfinite(pm))):
        raise ValueError(f'controller {name} returned non-finite setpoints')
    if t[0] != 0.0:
        raise ValueError(f'controller {name} returned a plan whose first sample is at {t[0]} s, not 0')
    if t.size == 1:
        return math.inf, pe, pm
    period = float(t[1] - t[0])
    if not (period > 0 and np.allclose(np.diff(t), period, rtol=1e-9, atol=1e-12)):
        raise ValueError(f'controller {name} returned setpoints that are not uniform in time')
    return period, pe, pm


def drive(params: HEVParams, controller, *, duration_s: float, initial_speed_mps: float, soc0: float = 0.5,
          road: GradeProfile | None = None, mass_error_percent: float = 0.0, step_s: float = DEFAULT_STEP_S,
          replan_period_s: float = 1.0, preview_m: float = DEFAULT_PREVIEW_M,
          preview_step_m: float = DEFAULT_PREVIEW_STEP_M) -> DriveResult:
    """Drive ``controller`` (feedback or receding-horizon) on the plant; see the module docstring.

    ``params`` is the model's vehicle; the plant is the same vehicle with ``mass_error_percent`` more
    mass, on ``road`` (default flat). Raises ValueError on bad arguments (nothing is simulated) and
    :class:`~.plant.PlantError` if the vehicle leaves the model's range.
    """
    duration = float(duration_s)
    step = float(step_s)
    if not (math.isfinite(duration) and duration > 0):
        raise ValueError(f'duration_s must be a positive number of seconds, got {duration_s!r}')
    if not (math.isfinite(step) and 0 < step <= duration):
        raise ValueError(f'step_s must be in (0, duration_s], got {step_s!r}')
    planning = isinstance(controller, RecedingHorizonController)
    if not planning and not isinstance(controller, FeedbackController):
        raise ValueError(f'controller must be a FeedbackController or a RecedingHorizonController, '
                         f'got {type(controller).__name__}')
    replan = float(replan_period_s)
    if planning and not (math.isfinite(replan) and replan > 0):
        raise ValueError(f'replan_period_s must be a positive number of seconds, got {replan_period_s!r}')
    road = road or GradeProfile.flat()
    plant = VehiclePlant(params, initial_speed_mps, soc0, road=road, mass_error_percent=mass_error_percent)
    n = int(round(duration / step))
    st = plant.state
    states = np.empty((n + 1, 5))
    controls = np.empty((n, 4))
    replan_times, failures = [], 0
    plan_t0, period, plan_pe, plan_pm = 0.0, math.inf, None, None
    next_replan = 0.0
    wall = time.perf_counter()
    for k in range(n):
        t = k * step
        states[k] = (t, st.distance_m, st.speed_mps, st.soc, st.fuel_l)
        meas = Measurement(t_s=t, distance_m=st.distance_m, speed_mps=st.speed_mps, soc=st.soc)
        if planning:
            if t >= next_replan - 1e-9:
                preview = road.preview(st.distance_m, preview_m, preview_step_m)
                start = time.perf_counter()
                try:
                    setpoints = controller.plan(meas, preview)
                except PlanningError:
                    if plan_pe is None:
                        raise
                    failures += 1
                else:
                    period, plan_pe, plan_pm = _check_plan(setpoints, controller.name)
                    plan_t0 = t
                finally:
                    replan_times.append(time.perf_counter() - start)
                next_replan += replan
            i = min(int(math.floor((t - plan_t0) / period + 1e-9)), plan_pe.size - 1) if period < math.inf else 0
            pe_cmd, pm_cmd = float(plan_pe[i]), float(plan_pm[i])
        else:
            pe_cmd, pm_cmd = controller.command(meas, plant.grade_percent(), step)
        applied = plant.step(pe_cmd, pm_cmd, step)
        controls[k] = (applied.engine_power_w, applied.motor_power_w, applied.brake_power_w, applied.grade_percent)
    states[n] = (n * step, st.distance_m, st.speed_mps, st.soc, st.fuel_l)
    wall = time.perf_counter() - wall

    t, s, v = states[:, 0], states[:, 1], states[:, 2]
    half = 0.5 * n * step
    s_half = float(np.interp(half, t, s))
    mean_speed = (float(s[-1]) - s_half) / (t[-1] - half)
    distance = float(s[-1] - s[0])
    brake = controls[:, 2]
    traces = {'t_s': t, 'distance_m': s, 'speed_mps': v, 'soc': states[:, 3], 'fuel_l': states[:, 4],
              'engine_power_w': controls[:, 0], 'motor_power_w': controls[:, 1], 'brake_power_w': brake,
              'grade_percent': controls[:, 3]}
    return DriveResult(
        controller=controller.name, target_speed_mps=float(controller.target_speed_mps), duration_s=n * step,
        step_s=step, mass_error_percent=float(mass_error_percent), road=road.source, distance_m=distance,
        fuel_l=float(st.fuel_l), soc_initial=float(states[0, 3]), soc_final=float(st.soc),
        soc_fuel_equivalent_l=soc_fuel_equivalent_l(params, float(states[0, 3]), float(st.soc),
                                                    distance / (n * step)),
        mean_speed_mps=mean_speed, speed_min_mps=float(v.min()), speed_max_mps=float(v.max()),
        brake_energy_j=float(-np.sum(brake) * step) + 0.0, brake_time_fraction=float(np.mean(brake < 0.0)),
        plans=len(replan_times) - failures, plan_failures=failures, replan_times_s=replan_times,
        wall_time_s=wall, traces=traces)
