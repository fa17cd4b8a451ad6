"""Closed-loop drives: a controller drives the plant (:mod:`.plant`) on a road for a while; what it cost.

:func:`drive` runs one controller on a :class:`~.plant.VehiclePlant` for ``duration_s`` seconds on a road
(:class:`~.road.GradeProfile`) from a start state (speed v0, SOC0), with the plant stepped every
``step_s`` (0.1 s) and its powers held over each step, and returns a :class:`DriveResult`. Two kinds of
controller:

- a **receding-horizon controller** (:class:`RecedingHorizonController`): every ``replan_period_s`` the
  harness gives it the measured state (:class:`Measurement`) and the road ahead (a
  :class:`~.road.GradePreview` over ``preview_m`` metres) and it returns a plan as time-sampled setpoints,
  the output of :meth:`hev_cruise_planner.planning.periodic.Plan.resample`: a dict with ``t_s`` (uniform, from 0),
  ``engine_power_w`` and ``motor_power_w``. The harness follows it until the next re-plan, sample and
  hold (sample k applies from t_plan + t_k until t_plan + t_(k+1); beyond its last sample the last one is
  held). The plan is applied at the instant of the measurement: the time the controller takes is measured
  (wall clock, reported as ``replan_time_ms``) but not simulated. A
  :class:`~hev_cruise_planner.errors.PlanningError` keeps the previous plan in force (counted in
  ``plan_failures``); the first plan must succeed. The receding-horizon planner's controller
  (:class:`~hev_cruise_planner.planning.receding.HorizonController`) is one;
- a **feedback controller** (:class:`FeedbackController`), asked every step: the baseline below.

The baseline cruise controller (:class:`BaselineCruiseController`)
--------------------------------------------------------------------
What a conventional hybrid cruise control does: hold the target speed with the engine, regenerate with the
motor wherever it would otherwise brake, keep the battery charge-sustaining. Its law, every step, from the
measured speed v, SOC and the grade under the vehicle (theta), with the model's (nominal) vehicle:

- wheel power demand ``P_w = F_r(v, theta) v + M v (K_p e + K_i int e dt)``, ``e = v_target - v``:
  feed-forward of the road load on the current grade plus a PI on speed written as an acceleration
  demand (so the gains do not depend on the vehicle). ``K_p = 0.5 1/s`` (a 2 s speed time constant,
  quick against the road-load dynamics, slow against the 0.1 s step) and ``K_i = K_p^2 / 4 = 0.0625 1/s^2``
  (critically damped error dynamics e'' + K_p e' + K_i e = 0 when the feed-forward is exact); the integral
  removes what the feed-forward misses (a mass error, the grade changing under the car). The acceleration
  demand is capped at +-BASELINE_MAX_ACCEL_MPS2 = 1 m/s^2 (a comfortable cruise-control acceleration), and
  the integral only runs while the demand is not capped, the error is within BASELINE_INTEGRAL_BAND_MPS =
  1 m/s and the powertrain is not saturated (integral separation and anti-windup: the critically damped
  loop overshoots by e^-2 = 13.5 % of the error it starts from, so a large speed change is left to the
  capped P part; from 40 to 60 km/h the overshoot is then below 1 %).
- ``P_w >= 0``: the engine supplies it, except a charge-sustaining motor share
  ``P_m = K_soc (SOC - SOC_ref)`` with ``K_soc = 100 kW per unit SOC`` (1 kW per SOC point; SOC_ref = the
  initial SOC): above the reference the motor assists, below it the engine also charges the battery.
  The battery then returns to SOC_ref with a time constant of about V_oc Q / K_soc = 49 s, slow enough
  to leave the speed loop alone and to spend the energy regenerated on one downhill on the next rise.
  ``P_e = (P_w - P_m) / eta_C``, within [0, engine limit] (the CVT-ratio cap included); if the engine is
  at its limit the motor assists with what is missing, within its limits.
- ``P_w < 0``: engine off, ``P_m = P_w``: the motor regenerates up to its torque, power, battery and SOC
  limits; the plant's friction brake takes the rest.

On a flat road at the target speed and SOC_ref this is exactly constant-speed cruising (P_m = 0,
P_e = F_r v / eta_C): its fuel equals :func:`model.constant_speed_fuel` (``test/test_drive.py``).

Comparing drives: the SOC difference in fuel
--------------------------------------------
A drive that ends with less charge than it started has borrowed from the battery. :func:`soc_fuel_equivalent_l`
converts the difference: the open-circuit (chemical) energy Delta SOC x Q x V_oc divided by the engine's
sweet-spot efficiency and by the charging-path efficiency at the drive's mean speed for a reference
charging power of CHARGE_REFERENCE_W at the wheels (eta_C x eta_m(generator) x V_oc I / P_b, from the model),
i.e. the fuel an engine at its best point would burn to put the charge back; negative (a credit) if the
battery ended fuller. ``DriveResult.corrected_fuel_l_per_100km`` adds it to the fuel burnt.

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
from ..vehicle.params import HEVParams
from ..vehicle.road import DEFAULT_PREVIEW_STEP_M, GradePreview, GradeProfile
from ..vehicle.scalar import FLOAT
from .plant import VehiclePlant, engine_power_limit_w, motor_power_limits_w

DEFAULT_STEP_S = 0.1
DEFAULT_PREVIEW_M = 3000.0
CHARGE_REFERENCE_W = 5000.0          # wheel power of the reference charging point of the SOC conversion
# Baseline gains (see the module docstring)
BASELINE_KP_PER_S = 0.5
BASELINE_KI_PER_S2 = BASELINE_KP_PER_S ** 2 / 4.0
BASELINE_K_SOC_W = 100e3             # W per unit SOC (1 kW per SOC point)
BASELINE_MAX_ACCEL_MPS2 = 1.0
BASELINE_INTEGRAL_BAND_MPS = 1.0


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


class BaselineCruiseController(FeedbackController):
    """The baseline cruise control of the module docstring (engine, regeneration, charge-sustaining)."""

    name = 'baseline'

    def __init__(self, params: HEVParams, target_speed_mps: float, soc_reference: float | None = None, *,
                 kp_per_s: float = BASELINE_KP_PER_S, ki_per_s2: float = BASELINE_KI_PER_S2,
                 k_soc_w: float = BASELINE_K_SOC_W):
        v = float(target_speed_mps)
        if not (math.isfinite(v) and params.vehicle.min_speed < v <= params.max_speed):
            raise ValueError(f'target speed {target_speed_mps!r} m/s is outside ({params.vehicle.min_speed:g}, '
                             f'{params.max_speed:.3f}] m/s')
        self.params = params
        self.target_speed_mps = v
        self.soc_reference = soc_reference      # None: the SOC at the first command
        self.kp, self.ki, self.k_soc = float(kp_per_s), float(ki_per_s2), float(k_soc_w)
        self.integral_m = 0.0                   # int (v_target - v) dt, m

    def command(self, measurement: Measurement, grade_percent: float, dt_s: float) -> tuple[float, float]:
        p = self.params
        v, soc = measurement.speed_mps, measurement.soc
        if self.soc_reference is None:
            self.soc_reference = soc
        pe_max = engine_power_limit_w(p, v)
        pm_min, pm_max = motor_power_limits_w(p, v, soc, dt_s)
        pe, pm, self.integral_m = baseline_command(
            p, (self.kp, self.ki, self.k_soc), self.target_speed_mps, self.soc_reference, v, soc, self.integral_m,
            grade_percent if grade_percent != 0.0 else None, dt_s, (pe_max, pm_min, pm_max))
        return pe, pm


def baseline_command(p: HEVParams, gains, target_speed_mps, soc_reference, speed_mps, soc, integral_m, grade_percent,
                     dt_s, limits, ops=FLOAT):
    """:class:`BaselineCruiseController`'s command, for floats and (with ops a :class:`~.scalar.SXOps`) CasADi
    SX alike: (engine power W, motor power W, the integral after this step, m). ``gains``: (kp, ki, k_soc);
    ``limits``: (engine max, motor min, motor max) at this state, W; ``grade_percent``: None on a flat road."""
    kp, ki, k_soc = gains
    pe_max, pm_min, pm_max = limits
    v = speed_mps
    error = target_speed_mps - v
    demand = kp * error + ki * integral_m
    capped = ops.abs(demand) > BASELINE_MAX_ACCEL_MPS2
    demand = ops.min(ops.max(demand, -BASELINE_MAX_ACCEL_MPS2), BASELINE_MAX_ACCEL_MPS2)
    wheel = ops.scalar(model.cruise_wheel_power(p, v, grade_percent) + p.vehicle.mass * v * demand)
    eta_c = p.vehicle.cvt_efficiency

    def traction():
        pm = ops.min(ops.min(ops.max(k_soc * (soc - soc_reference), pm_min), pm_max), wheel)
        pe = (wheel - pm) / eta_c
        # engine at its limit: the motor assists with the rest
        return ops.select(pe > pe_max, lambda: (pe_max, ops.min(wheel - eta_c * pe_max, pm_max)), lambda: (pe, pm))

    # regenerate; the plant's friction brake takes the rest
    pe, pm = ops.select(wheel >= 0.0, traction, lambda: (0.0, wheel))
    # integral separation and anti-windup: not for large errors, not while the demand is capped, not
    # while engine and motor are both at their upper limits and the car is still too slow (braking
    # never saturates: the friction brake takes any excess)
    held = ops.either(ops.either(capped, ops.abs(error) > BASELINE_INTEGRAL_BAND_MPS),
                      ops.both(ops.both(pe >= pe_max, pm >= pm_max), error > 0))
    return pe, pm, ops.select(held, lambda: integral_m, lambda: integral_m + error * dt_s)


# --- the SOC difference in fuel ------------------------------------------------------------------------

def charging_path_efficiency(p: HEVParams, speed_mps: float, wheel_power_w: float = CHARGE_REFERENCE_W) -> float:
    """Crankshaft-to-chemical efficiency of charging: eta_C x (V_oc I / P_m) at P_m = -wheel_power_w."""
    pm = -float(wheel_power_w)
    pb = float(model.battery_power_w(p, speed_mps, pm, True))
    chemical = p.battery.open_circuit_voltage * float(model.battery_current_a(p, pb))
    return p.vehicle.cvt_efficiency * chemical / pm


def soc_fuel_equivalent_l(p: HEVParams, soc_initial: float, soc_final: float, speed_mps: float) -> float:
    """Fuel (l) that puts the battery back from soc_final to soc_initial (negative: a credit), see above."""
    energy_j = (soc_initial - soc_final) * p.battery.charge_capacity * p.battery.open_circuit_voltage
    eta = model.best_efficiency_point(p)[1] * charging_path_efficiency(p, speed_mps)
    return energy_j / eta / p.fuel.energy_per_litre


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
