"""Car following: the plant behind a lead, under any controller and the safety filter; what it cost.

The controller interface (what a planner implements to drive in traffic)
------------------------------------------------------------------------
A following controller is a callable, asked every step (``step_s``, 0.1 s: 10 Hz)::

    controller(measurement, lead, grade_percent, dt_s) -> (engine_power_w, motor_power_w) | None

- ``measurement``: :class:`~hev_cruise_planner.sim.drive.Measurement` (t_s, distance_m, speed_mps, soc) of the
  ego, as the cruise harness gives it;
- ``lead``: :class:`~.lead.LeadState` (gap m, lead speed m/s) as measured now, or None (no lead: free road);
- ``grade_percent``: the grade under the car; ``dt_s``: how long the command is held;
- returns the command for the next ``dt_s`` seconds: engine power at the crankshaft and motor power at the
  wheels, W (a negative motor power beyond the motor's range is friction braking, as in the plant), or None
  when it has nothing (no plan yet); it may raise :class:`~hev_cruise_planner.errors.PlanningError` (a failed
  re-plan); a command that is not two finite numbers counts as None. It also has ``name`` (str) and
  ``target_speed_mps``.

A receding-horizon planner plugs in as a callable that re-plans from ``measurement`` and ``lead`` (predicting
the lead with :func:`~.lead.predict_constant_speed`) and returns the first setpoint of its plan, or holds its
last plan's setpoints between re-plans. It never needs to be safe by itself: every command passes the safety
filter (:class:`~.safety.SafetyFilter`), which overrides what would break the minimum gap. Where the
controller returns None or raises PlanningError, the **fallback** drives for that step: the ACC baseline
(:class:`~.acc.AccController`, its own instance, also through the filter), counted as an override
(``safety_override_fraction``) and in ``controller_failures``. The harness measures each call's wall time
(``replan_time_ms``) but does not simulate it. A controller with ``prepare(measurement, lead)`` is given the first
measurement and lead before the first, timed call, to build what the drive will need (the pulse-and-glide
follower: the first target's NLPs, :meth:`~.pg_follower.PulseGlideFollower.prepare`); its return is not used.

Below 2 m/s (:mod:`.stop_and_go`), the controller is not asked: the car creeps and stops under the safe law,
``a = min(+1 m/s^2, the filter's bound)`` (the ACC's gap law at ``h_min``, by the force model of the same car;
below STANDSTILL_SPEED_MPS a demand <= 0 brakes the car to rest: the law alone would creep towards the stop
exponentially), counted in ``low_speed_fraction``. The model the planner optimises (eq. 4) does not reach there.

The harness (:func:`follow`)
----------------------------
The ego's front bumper starts at distance 0 with ``initial_speed_mps`` (default: the lead's first speed, so at
rest behind a cycle that starts at rest) and the lead's rear bumper ``initial_gap_m`` ahead (default
``d0 + h_mid v0``, h_mid the middle of the band: d0 at rest). Every step: the lead is measured (exactly), the
controller asked, the filter applied, the plant stepped. Deterministic: the same arguments give the same
numbers. The report (:class:`FollowingResult`) has the issue's keys: ``collisions`` (times the gap reached 0),
``min_gap_m``, ``time_gap_s`` (gap / speed: p5, p50, p95 over the steps at or above 2 m/s),
``safety_override_fraction`` (share of steps where the filter's bound or the fallback commanded), fuel
(l, l/100 km, and with the SOC difference as fuel, :func:`~hev_cruise_planner.sim.drive.soc_fuel_equivalent_l`),
``band_fraction`` (share of the moving steps with the gap inside ``[d0 + h_min v, d0 + h_max v]``; a follower
that holds the lower edge, as the ACC does, is below it on about half the steps, by at most 3 cm on HWFET and
5 cm on UDDS for the ACC: ``below_band_fraction``) and ``time_gap_band_fraction`` (share of the moving steps
with gap / speed inside ``[h_min, h_max]``, the issue's "time gap within [1.2, 3.0] s").

Pure Python, no ROS.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import PlanningError
from ..sim.drive import DEFAULT_STEP_S, Measurement
from ..vehicle import model
from ..vehicle.equivalence import soc_fuel_equivalent_l
from ..vehicle.params import HEVParams
from ..vehicle.road import GradeProfile
from .acc import AccController
from .lead import LeadState, LeadVehicle
from .safety import BrakingLimits, GapBand, SafetyFilter
from .stop_and_go import STOP_AND_GO_SPEED_MPS, StopAndGoPlant

LOW_SPEED_MAX_ACCEL_MPS2 = 1.0
STANDSTILL_SPEED_MPS = 0.1          # below it, a demand to slow down stops the car (the brake holds it)
TRACE_KEYS = ('t_s', 'distance_m', 'speed_mps', 'soc', 'fuel_l', 'gap_m', 'lead_speed_mps')
STEP_KEYS = ('engine_power_w', 'motor_power_w', 'brake_power_w', 'requested_accel_mps2', 'overridden',
             'low_speed', 'failed', 'grade_percent')
# following_trace_csv: the cruise harness's columns (sim.drive.TRACE_COLUMNS) and the lead's
FOLLOWING_TRACE_COLUMNS = ('controller', 'time_s', 'distance_m', 'speed_mps', 'soc', 'grade_percent',
                           'engine_power_w', 'motor_power_w', 'brake_power_w', 'fuel_g', 'gap_m', 'lead_speed_mps',
                           'safety_override')


def _is_command(command) -> bool:
    try:
        return len(command) == 2 and all(math.isfinite(float(x)) for x in command)
    except (TypeError, ValueError):
        return False


class Ego:
    """The ego car stepped one step at a time: plant (with stop and go), controller, filter, fallback;
    records what happened. Used by :func:`follow` and the SUMO co-simulation (:mod:`.sumo`)."""

    def __init__(self, params: HEVParams, controller, *, initial_speed_mps: float, soc0: float = 0.5,
                 road: GradeProfile | None = None, mass_error_percent: float = 0.0, band: GapBand | None = None,
                 limits: BrakingLimits | None = None, step_s: float = DEFAULT_STEP_S):
        step = float(step_s)
        if not (math.isfinite(step) and step > 0):
            raise ValueError(f'step_s must be a positive number of seconds, got {step_s!r}')
        if not callable(controller):
            raise ValueError(f'controller must be callable (measurement, lead, grade, dt) -> command, '
                             f'got {type(controller).__name__}')
        self.params = params
        self.controller = controller
        self.band = band or GapBand()
        self.limits = limits or BrakingLimits()
        self.step_s = step
        self.road = road or GradeProfile.flat()
        self.car = StopAndGoPlant(params, initial_speed_mps, soc0, road=self.road,
                                  mass_error_percent=mass_error_percent)
        self.filter = SafetyFilter(params, self.band, self.limits, soc_reference=soc0)
        target = float(getattr(controller, 'target_speed_mps', params.max_speed))
        self.fallback = AccController(params, target, self.band, soc_reference=soc0)
        self.states: list[tuple] = []
        self.steps: list[tuple] = []
        self.call_times_s: list[float] = []
        self.reasons: dict[str, int] = {}
        self._prepared = False

    @property
    def state(self):
        return self.car.state

    def step(self, lead: LeadState | None) -> None:
        """Advance one step with the lead as measured now (None: no lead)."""
        st, dt = self.car.state, self.step_s
        t, v, soc = st.t_s, st.speed_mps, st.soc
        self.states.append((t, st.distance_m, v, soc, st.fuel_l, lead.gap_m if lead else math.nan,
                            lead.speed_mps if lead else math.nan))
        grade = self.car.grade_percent()
        if self.car.low_speed():
            bound, _ = self.filter.allowed_acceleration(lead, v, dt)
            accel = min(LOW_SPEED_MAX_ACCEL_MPS2, bound)
            if v < STANDSTILL_SPEED_MPS and accel <= 0.0:
                accel = -self.limits.ego_max_decel_mps2         # nearly at rest and not to go: hold it there
            applied = self.car.step(0.0, 0.0, dt, low_speed_accel_mps2=accel)
            self._record(applied, accel, False, False, 'low_speed', grade)
            return
        meas = Measurement(t_s=t, distance_m=st.distance_m, speed_mps=v, soc=soc)
        if not self._prepared:
            self._prepared = True
            prepare = getattr(self.controller, 'prepare', None)
            if callable(prepare):
                prepare(meas, lead)                 # before the drive's first timed call: what it will need built
        start = time.perf_counter()
        try:
            command = self.controller(meas, lead, grade, dt)
        except PlanningError:
            command = None
        self.call_times_s.append(time.perf_counter() - start)
        if command is not None and not _is_command(command):
            command = None                          # a malformed command is a failure like any other
        failed = command is None
        if failed:
            command = self.fallback(meas, lead, grade, dt)
        decision = self.filter.check(command, v, soc, lead, grade, dt)
        applied = self.car.step(decision.engine_power_w, decision.motor_power_w, dt)
        self._record(applied, decision.requested_accel_mps2, decision.overridden or failed, failed,
                     'fallback' if failed and not decision.overridden else decision.reason, grade)

    def _record(self, applied, requested, overridden, failed, reason, grade_percent):
        self.steps.append((applied.engine_power_w, applied.motor_power_w, applied.brake_power_w, requested,
                           overridden, applied.low_speed, failed, grade_percent))
        self.reasons[reason] = self.reasons.get(reason, 0) + 1

    def traces(self, final_lead: LeadState | None) -> dict:
        """States at the step boundaries (n + 1, the last with ``final_lead``) and the steps' records (n)."""
        st = self.car.state
        states = np.array(self.states + [(st.t_s, st.distance_m, st.speed_mps, st.soc, st.fuel_l,
                                          final_lead.gap_m if final_lead else math.nan,
                                          final_lead.speed_mps if final_lead else math.nan)], dtype=float)
        steps = np.array(self.steps, dtype=float).reshape(-1, len(STEP_KEYS))
        out = {k: states[:, i] for i, k in enumerate(TRACE_KEYS)}
        out.update({k: steps[:, i] for i, k in enumerate(STEP_KEYS)})
        return out


def _percentiles(x: np.ndarray) -> dict:
    if x.size == 0:
        return {'p5': None, 'p50': None, 'p95': None}
    p5, p50, p95 = np.percentile(x, [5, 50, 95])
    return {'p5': float(p5), 'p50': float(p50), 'p95': float(p95)}


def count_collisions(gap_m) -> int:
    """How many times the gap went from > 0 to <= 0 (the first sample counts if it is <= 0)."""
    contact = np.asarray(gap_m, dtype=float) <= 0.0
    if contact.size == 0:
        return 0
    return int(contact[0]) + int(np.sum(contact[1:] & ~contact[:-1]))


@dataclass
class FollowingResult:
    """One drive behind a lead (SI units unless the name says otherwise; see the module docstring)."""

    controller: str
    lead: str
    duration_s: float
    step_s: float
    band: GapBand
    distance_m: float
    fuel_l: float
    soc_initial: float
    soc_final: float
    soc_fuel_equivalent_l: float
    collisions: int
    min_gap_m: float
    time_gap_s: dict
    band_fraction: float | None
    below_band_fraction: float | None
    time_gap_band_fraction: float | None
    safety_override_fraction: float
    low_speed_fraction: float
    controller_failures: int
    override_reasons: dict
    brake_energy_j: float
    replan_times_s: list[float]
    wall_time_s: float
    traces: dict = field(repr=False, default_factory=dict)

    @property
    def fuel_l_per_100km(self) -> float:
        return model.l_per_100km(self.fuel_l, self.distance_m)

    @property
    def corrected_fuel_l_per_100km(self) -> float:
        return model.l_per_100km(self.fuel_l + self.soc_fuel_equivalent_l, self.distance_m)

    @property
    def replan_time_ms(self) -> dict:
        if not self.replan_times_s:
            return {'median': None, 'p99': None, 'max': None}
        ms = np.asarray(self.replan_times_s) * 1e3
        return {'median': float(np.median(ms)), 'p99': float(np.percentile(ms, 99)), 'max': float(ms.max())}

    def to_dict(self, include_traces: bool = False) -> dict:
        d = {
            'controller': self.controller, 'lead': self.lead, 'duration_s': self.duration_s, 'step_s': self.step_s,
            'gap_band': {'standstill_gap_m': self.band.standstill_gap_m, 'min_time_gap_s': self.band.min_time_gap_s,
                         'max_time_gap_s': self.band.max_time_gap_s},
            'distance_m': self.distance_m, 'fuel_l': self.fuel_l, 'fuel_l_per_100km': self.fuel_l_per_100km,
            'corrected_fuel_l_per_100km': self.corrected_fuel_l_per_100km,
            'soc_initial': self.soc_initial, 'soc_final': self.soc_final,
            'soc_fuel_equivalent_l': self.soc_fuel_equivalent_l, 'collisions': self.collisions,
            'min_gap_m': self.min_gap_m, 'time_gap_s': self.time_gap_s, 'band_fraction': self.band_fraction,
            'below_band_fraction': self.below_band_fraction, 'time_gap_band_fraction': self.time_gap_band_fraction,
            'safety_override_fraction': self.safety_override_fraction, 'low_speed_fraction': self.low_speed_fraction,
            'controller_failures': self.controller_failures, 'override_reasons': dict(self.override_reasons),
            'brake_energy_j': self.brake_energy_j, 'replan_time_ms': self.replan_time_ms,
            'wall_time_s': self.wall_time_s,
        }
        if include_traces:
            d['traces'] = {k: np.asarray(v).tolist() for k, v in self.traces.items()}
        return d


def summarise(ego: Ego, final_lead: LeadState | None, lead_name: str, wall_time_s: float) -> FollowingResult:
    """The report of a drive from the ego's records."""
    tr = ego.traces(final_lead)
    n = len(ego.steps)
    gap, v = tr['gap_m'], tr['speed_mps']
    has_lead = ~np.isnan(gap)
    moving = has_lead & (v >= STOP_AND_GO_SPEED_MPS)
    band = ego.band
    lo, hi = band.min_gap_m(v), band.max_gap_m(v)
    inside = moving & (gap >= lo) & (gap <= hi)
    below = moving & (gap < lo)
    n_moving = int(np.sum(moving))
    time_gap = gap[moving] / v[moving]
    st = ego.state
    s0, soc0 = float(tr['distance_m'][0]), float(tr['soc'][0])
    distance = float(st.distance_m - s0)
    duration = n * ego.step_s
    return FollowingResult(
        controller=str(getattr(ego.controller, 'name', type(ego.controller).__name__)), lead=lead_name,
        duration_s=duration, step_s=ego.step_s, band=band, distance_m=distance, fuel_l=float(st.fuel_l),
        soc_initial=soc0, soc_final=float(st.soc),
        soc_fuel_equivalent_l=soc_fuel_equivalent_l(ego.params, soc0, float(st.soc),
                                                    max(distance / duration, STOP_AND_GO_SPEED_MPS)),
        collisions=count_collisions(gap[has_lead]),
        min_gap_m=float(np.min(gap[has_lead])) if np.any(has_lead) else math.inf,
        time_gap_s=_percentiles(time_gap),
        band_fraction=float(np.sum(inside)) / n_moving if n_moving else None,
        below_band_fraction=float(np.sum(below)) / n_moving if n_moving else None,
        time_gap_band_fraction=(float(np.mean((time_gap >= band.min_time_gap_s) & (time_gap <= band.max_time_gap_s)))
                                if n_moving else None),
        safety_override_fraction=float(np.mean(tr['overridden'])) if n else 0.0,
        low_speed_fraction=float(np.mean(tr['low_speed'])) if n else 0.0,
        controller_failures=int(np.sum(tr['failed'])), override_reasons=dict(ego.reasons),
        brake_energy_j=float(-np.sum(tr['brake_power_w']) * ego.step_s) + 0.0,
        replan_times_s=list(ego.call_times_s), wall_time_s=wall_time_s, traces=tr)


def follow(params: HEVParams, controller, lead: LeadVehicle | None, *, duration_s: float,
           initial_gap_m: float | None = None, initial_speed_mps: float | None = None, soc0: float = 0.5,
           road: GradeProfile | None = None, mass_error_percent: float = 0.0, band: GapBand | None = None,
           limits: BrakingLimits | None = None, step_s: float = DEFAULT_STEP_S) -> FollowingResult:
    """Drive ``controller`` behind ``lead`` (its trace's time 0 is the drive's start; None: free road) for
    ``duration_s`` seconds; see the module docstring. ValueError on bad arguments (nothing is simulated)."""
    duration = float(duration_s)
    step = float(step_s)
    if not (math.isfinite(duration) and duration > 0):
        raise ValueError(f'duration_s must be a positive number of seconds, got {duration_s!r}')
    if not (math.isfinite(step) and 0 < step <= duration):
        raise ValueError(f'step_s must be in (0, duration_s], got {step_s!r}')
    band = band or GapBand()
    t0 = float(lead.trace.t_s[0]) if lead is not None else 0.0
    if initial_speed_mps is None:
        if lead is None:
            raise ValueError('initial_speed_mps is needed without a lead')
        initial_speed_mps = lead.speed_mps(t0)
    v0 = float(initial_speed_mps)
    if lead is not None:
        lead = LeadVehicle(lead.trace, position_m=band.initial_gap_m(v0, initial_gap_m))
    ego = Ego(params, controller, initial_speed_mps=v0, soc0=soc0, road=road, mass_error_percent=mass_error_percent,
              band=band, limits=limits, step_s=step)
    n = int(round(duration / step))
    wall = time.perf_counter()
    for k in range(n):
        ego.step(lead.measured(t0 + k * step, ego.state.distance_m) if lead is not None else None)
    final = lead.measured(t0 + n * step, ego.state.distance_m) if lead is not None else None
    return summarise(ego, final, lead.name if lead is not None else 'none', time.perf_counter() - wall)


def following_trace_csv(results, fuel_density_kg_per_l: float) -> str:
    """The drives' traces as CSV text (header FOLLOWING_TRACE_COLUMNS, ``\\n`` line ends), one row per step
    boundary of each drive in turn, as :func:`~hev_cruise_planner.sim.drive.trace_csv` writes the free road's
    (the state at ``time_s``; ``fuel_g`` burnt since the start at ``fuel_density_kg_per_l``; the grade and powers
    held to the next row), and the lead at that instant, ``gap_m`` (bumper to bumper) and ``lead_speed_mps``
    (empty without a lead), and ``safety_override`` (1 where the safety filter's bound or the fallback commanded
    the step to the next row, else 0). The last row of a drive, its end state, has no held fields.
    ``results``: :class:`FollowingResult` objects; their ``controller`` names the rows."""
    lines = [','.join(FOLLOWING_TRACE_COLUMNS)]

    def number(x) -> str:
        return '' if not math.isfinite(float(x)) else repr(float(x) + 0.0)
    for r in results:
        tr = r.traces
        held = [tr[k] for k in ('grade_percent', 'engine_power_w', 'motor_power_w', 'brake_power_w')]
        fuel_g = np.asarray(tr['fuel_l']) * fuel_density_kg_per_l * 1e3
        for k in range(len(tr['t_s'])):
            state = [number(tr[key][k]) for key in ('t_s', 'distance_m', 'speed_mps', 'soc')]
            powers = [number(x[k]) for x in held] if k < len(held[0]) else [''] * 4
            lead = [number(tr['gap_m'][k]), number(tr['lead_speed_mps'][k])]
            flag = str(int(bool(tr['overridden'][k]))) if k < len(held[0]) else ''
            lines.append(','.join([r.controller, *state, *powers, number(fuel_g[k]), *lead, flag]))
    return '\n'.join(lines) + '\n'
