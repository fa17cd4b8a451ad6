"""Pulse-and-glide in car following: the receding-horizon planner where the gap band allows it, the ACC law where not.

:class:`PulseGlideFollower` is a following controller (:mod:`.following`: ``(measurement, lead, grade, dt) ->
(engine W, motor W)``), a supervisor with two modes:

- **pulse and glide** (``png``): every ``replan_period_s`` (0.1 s: 10 Hz) it asks the receding-horizon planner
  (:class:`~hev_cruise_planner.planning.receding.HorizonPlanner`, free mode) for a plan from the measured state and
  follows it sample by sample until the next re-plan;
- **follow** (``follow``): behind a lead that is the target, where the planner's orbit at the lead's speed saves
  at least ``eco_min_cycle_saving_percent`` (5 %: below about 70 km/h), the eco-following law
  (:class:`~.eco_follow.EcoFollowLaw`: pulse and glide inside the band by a switching law, no optimiser;
  ``follow_law='acc'``: not used, the follower of before); elsewhere the ACC law (:class:`~.acc.AccController`:
  the cruise baseline's speed controller and the constant-time-gap law, whichever accelerates less) at the
  current time gap within
  ``follow_time_gap_range_s`` (1.6-2.6 s, :meth:`PulseGlideFollower.follow_time_gap_s`): inside it the law only
  matches the lead's speed and lets the gap float, so that a plan dropped mid-pulse is not followed by a pull
  back to a set gap (with a fixed 2.1 s such pulls took up to 32 kW and regenerative braking, and cost more than
  the pulse and glide saved). While the ACC law follows it probes for a plan every ``probe_period_s`` (1 s) with a
  larger iteration budget; while the eco law drives it does not (reason ``eco``; ``probe_behind_eco=True``: it
  does, the follower of before: behind the standard cycles those probes' plans drove 0.4 % of HWFET's steps and
  none of UDDS's or US06's, and took up to a second a step, docs/traffic.md). It plans only where the periodic
  orbit at the target saves at least ``min_cycle_saving_percent`` (5 %) on constant speed: above about 70 km/h
  the orbit saves too little to pay for the plans' gap closures to a lead whose speed keeps changing
  (docs/traffic.md).

**The plan.** Target (mean) speed: the lead's speed, the set speed and the speed limit ahead, whichever is lowest,
rounded to TARGET_STEP_KMH (1 km/h: the reference orbit of each target is computed once, :mod:`.reference`'s
cache, and a lead speed that wavers by a few tenths does not move the target every re-plan). The lead is
predicted at constant speed (:func:`~.lead.predict_constant_speed`, the reasons in :mod:`.lead`), and the plan's
gap to the virtual vehicle (``gap_m`` of :meth:`~.receding.HorizonPlanner.plan`) is set so that the plan ends
``d0 + plan_time_gap_s v_lead`` behind that prediction: the plan pulses and glides around the lead's speed and
the gap floats in the band; the end gap is moved by an integrator (``centre_gain``) that centres the plans'
predicted gap swing between the band's edges. Where the set speed or the limit is below the lead's speed (the
lead pulls away) the gap is to a virtual vehicle at the target, as on the free road. The plans take the road
as flat (``grade=False``: the traffic scenarios are flat; the plant still gets any grade).

**The check, with hysteresis.** A plan is followed only if it is a pulse-and-glide plan (not the planner's hold
plan: holding is the ACC's job) and its predicted gap ``gap + v_lead tau - s_plan(tau)`` stays inside the band
``[d0 + h_min v(tau), d0 + h_max v(tau)]`` over the whole plan with a margin of ``enter_margin_s`` x v(tau) to
enter pulse-and-glide and ``stay_margin_s`` x v(tau) to stay in it (the upper edge only where the lead is the
target: a lead faster than the limit may leave). Where the speed limit is set, the plan's speeds are bounded by
the lowest limit ahead (the planner's speed band, ``HorizonPlanner.speed_band_mps``; behind a lead that is the
target also by the set speed). Without a lead (the free road), the target is the set speed or the limit ahead,
whichever is lower, as a mean speed: the plan pulses above it up to the limit, so it pulses only where the target
is below the limit. A plan that fails, is
refused, is a hold plan, or fails the check: the ACC law at once, from this step on.

**Safety is not here.** Every command, whichever mode made it, passes the safety filter of the harness
(:class:`~.safety.SafetyFilter`, the last word; friction brake allowed), which rests on no plan.

**Deterministic.** Re-plans are budgeted in solver iterations (``replan_iterations``, ``probe_iterations``), never
wall time; the wall time of every plan is recorded (``replan_times_s``, ``probe_times_s``: from the start of the
re-plan, a new target's orbit and NLP build included) and reported, not used. A host that plans in real time gives
``max_replan_wall_s`` (the node: one period): a re-plan whose checked setpoints are not ready within it is late,
and the ACC law commands at that very step; a plan older than one period is never followed.

Pure Python, no ROS.
"""

from __future__ import annotations

import math
import time

import numpy as np

from ..errors import InvalidRequest, PlanningError
from ..kinds import Mode
from ..planning.outcomes import PlanKind
from ..planning.plan import ENGINE_ON_THRESHOLD_W
from ..planning.receding import HorizonPlanner
from ..sim.drive import Measurement
from ..sim.plant import PlantError
from ..vehicle import model
from ..vehicle.params import HEVParams
from .acc import AccController
from .eco_follow import EcoFollowLaw
from .lead import LeadState
from .safety import GapBand
from .speed_limit import SpeedLimit

DEFAULT_REPLAN_PERIOD_S = 0.1          # 10 Hz (the issue): the lead changes what is possible within a second
DEFAULT_PROBE_PERIOD_S = 1.0           # while following: how often a plan is tried
DEFAULT_REPLAN_ITERATIONS = 25         # per 10 Hz re-plan: ~50 ms at ~2 ms an iteration (the p99 the issue asks)
DEFAULT_PROBE_ITERATIONS = 150         # per probe: a cold plan takes 30-40 iterations, warm ones fewer than 10
DEFAULT_ENTER_MARGIN_S = 0.15          # time-gap margin inside the band to start pulse-and-glide
DEFAULT_STAY_MARGIN_S = 0.0            # ... and to keep it (hysteresis)
DEFAULT_MIN_PLAN_SPEED_MPS = 30.0 / 3.6  # below it the band is too narrow for a pulse (at 30 km/h: 15 m wide)
DEFAULT_CHECK_HORIZON_S = None          # the gap is checked over this much of the plan (None: all of it)
DEFAULT_MIN_CYCLE_SAVING_PERCENT = 5.0  # plan only where the orbit at the target saves this much on constant speed
DEFAULT_FOLLOW_TIME_GAP_RANGE_S = (1.6, 2.6)   # the follow law lets the gap float in here (follow_time_gap_s)
FOLLOW_TIME_GAP_MARGIN_S = 0.2
DEFAULT_CENTRE_GAIN = 0.5              # how fast the plans' end gap moves to centre their gap swing in the band
TARGET_STEP_KMH = 1.0
LIMIT_PREVIEW_S = 5.0                  # the ACC's set speed: the lowest limit within this many seconds ahead
SPEED_LIMIT_TOLERANCE_MPS = 0.05       # a plan's speed may exceed the limit by the NLP's tolerance
PNG, FOLLOW = 'png', 'follow'
FOLLOW_LAWS = ('eco', 'acc')           # the follow mode's law behind a lead (eco: :mod:`.eco_follow` where it pays)
DEFAULT_FOLLOW_LAW = 'eco'


def limit_ahead_mps(speed_limit: SpeedLimit | None, measurement: Measurement) -> float:
    """The lowest speed limit within LIMIT_PREVIEW_S ahead of the measured position at the measured speed, m/s
    (inf without a limit)."""
    if speed_limit is None:
        return math.inf
    return speed_limit.ahead(measurement.distance_m, max(measurement.speed_mps, 0.0) * LIMIT_PREVIEW_S)


class SpeedLimitedAcc(AccController):
    """The ACC whose set speed is the lower of its target and the speed limit within LIMIT_PREVIEW_S ahead (the
    baseline where a speed limit is given)."""

    def __init__(self, params: HEVParams, target_speed_mps: float, band: GapBand | None = None, *,
                 speed_limit: SpeedLimit | None = None, **kwargs):
        super().__init__(params, target_speed_mps, band, **kwargs)
        self.set_speed_mps = float(target_speed_mps)
        self.speed_limit = speed_limit

    def cap_mps(self, measurement: Measurement) -> float:
        """The set speed or the lowest limit within LIMIT_PREVIEW_S ahead, whichever is lower, m/s."""
        return min(self.set_speed_mps, limit_ahead_mps(self.speed_limit, measurement))

    def __call__(self, measurement: Measurement, lead: LeadState | None, grade_percent: float,
                 dt_s: float) -> tuple[float, float]:
        self.cruise.target_speed_mps = self.cap_mps(measurement)
        return super().__call__(measurement, lead, grade_percent, dt_s)


def predicted_gap_m(lead: LeadState, t_s: np.ndarray, speed_mps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(gap m, ego distance m) along a plan sampled at ``t_s`` with ``speed_mps``, behind the lead predicted at
    constant speed (the distance is the trapezoid of the samples)."""
    s = np.concatenate(([0.0], np.cumsum(0.5 * (speed_mps[1:] + speed_mps[:-1]) * np.diff(t_s))))
    return lead.gap_m + lead.speed_mps * t_s - s, s


class PulseGlideFollower:
    """The supervisor of the module docstring; ``target_speed_mps`` is the set speed (may be changed while
    driving: :meth:`set_target_speed`)."""

    name = 'pulse_glide_follower'

    def __init__(self, params: HEVParams, target_speed_mps: float, *, band: GapBand | None = None,
                 speed_limit: SpeedLimit | None = None, planner: HorizonPlanner | None = None,
                 replan_period_s: float = DEFAULT_REPLAN_PERIOD_S, probe_period_s: float = DEFAULT_PROBE_PERIOD_S,
                 replan_iterations: int = DEFAULT_REPLAN_ITERATIONS, probe_iterations: int = DEFAULT_PROBE_ITERATIONS,
                 plan_time_gap_s: float | None = None, enter_margin_s: float = DEFAULT_ENTER_MARGIN_S,
                 stay_margin_s: float = DEFAULT_STAY_MARGIN_S, min_plan_speed_mps: float = DEFAULT_MIN_PLAN_SPEED_MPS,
                 check_horizon_s: float | None = DEFAULT_CHECK_HORIZON_S,
                 min_cycle_saving_percent: float = DEFAULT_MIN_CYCLE_SAVING_PERCENT,
                 centre_gain: float = DEFAULT_CENTRE_GAIN,
                 follow_time_gap_range_s: tuple[float, float] | None = DEFAULT_FOLLOW_TIME_GAP_RANGE_S,
                 soc_reference: float | None = None, max_replan_wall_s: float | None = None,
                 follow_law: str = DEFAULT_FOLLOW_LAW,
                 eco_min_cycle_saving_percent: float = DEFAULT_MIN_CYCLE_SAVING_PERCENT,
                 probe_behind_eco: bool = False):
        self.params = params
        if follow_law not in FOLLOW_LAWS:
            raise ValueError(f'follow_law must be one of {FOLLOW_LAWS}, got {follow_law!r}')
        self.follow_law = follow_law
        self.band = band or GapBand()
        for name, x in (('replan_period_s', replan_period_s), ('probe_period_s', probe_period_s)):
            if not (isinstance(x, (int, float)) and math.isfinite(x) and x > 0):
                raise ValueError(f'{name} must be a positive number of seconds, got {x!r}')
        for name, x in (('replan_iterations', replan_iterations), ('probe_iterations', probe_iterations)):
            if not (isinstance(x, int) and x >= 1):
                raise ValueError(f'{name} must be an integer >= 1, got {x!r}')
        h = 0.5 * (self.band.min_time_gap_s + self.band.max_time_gap_s) if plan_time_gap_s is None \
            else float(plan_time_gap_s)
        if not self.band.min_time_gap_s < h < self.band.max_time_gap_s:
            raise ValueError(f'plan_time_gap_s {h!r} must be inside the band ({self.band.min_time_gap_s:g}, '
                             f'{self.band.max_time_gap_s:g}) s')
        self.plan_time_gap_s = h
        self.replan_period_s, self.probe_period_s = float(replan_period_s), float(probe_period_s)
        self.replan_iterations, self.probe_iterations = replan_iterations, probe_iterations
        self.enter_margin_s, self.stay_margin_s = float(enter_margin_s), float(stay_margin_s)
        self.min_plan_speed_mps = float(min_plan_speed_mps)
        self.min_cycle_saving_percent = float(min_cycle_saving_percent)
        self.centre_gain = float(centre_gain)
        rng = (h, h) if follow_time_gap_range_s is None else tuple(float(x) for x in follow_time_gap_range_s)
        if not self.band.min_time_gap_s <= rng[0] <= h <= rng[1] <= self.band.max_time_gap_s:
            raise ValueError(f'follow_time_gap_range_s {follow_time_gap_range_s!r} must hold plan_time_gap_s and '
                             'lie in the band')
        self.follow_time_gap_range_s = rng
        self._cycle_saving: dict[float, float] = {}
        self.check_horizon_s = math.inf if check_horizon_s is None else float(check_horizon_s)
        self.max_replan_wall_s = max_replan_wall_s
        self.speed_limit = speed_limit
        # keep_end=False: the follower's target moves with the lead; keeping a plan's end is measured in cruising only
        self.planner = planner or HorizonPlanner(params, Mode.FREE, max_plan_iterations=probe_iterations, grade=False,
                                                 keep_end=False)
        if self.planner.max_plan_iterations is None:
            raise ValueError('the planner must be budgeted in iterations (max_plan_iterations) for a simulated drive')
        self.acc = SpeedLimitedAcc(params, target_speed_mps, self.band, speed_limit=speed_limit, time_gap_s=h,
                                   soc_reference=soc_reference)
        self.eco = EcoFollowLaw(params, self.band, soc_reference=soc_reference) if follow_law == 'eco' else None
        self.eco_steps = 0
        self.eco_min_cycle_saving_percent = float(eco_min_cycle_saving_percent)
        self.probe_behind_eco = bool(probe_behind_eco)
        self.set_speed_mps = float(target_speed_mps)
        self.soc_reference = soc_reference
        self.mode = FOLLOW
        self._setpoints: dict | None = None
        self._plan_t: float | None = None       # when the plan being followed was made
        self._last_plan_t: float | None = None  # when the planner last made an NLP plan (its warm start)
        self._next_plan_t = -math.inf
        self._engine_on, self._since = False, -math.inf
        self._virtual: tuple[float, float, float] | None = None     # (t, s, target) of the virtual vehicle
        self._gap_bias_m = 0.0                  # the plans' end gap beyond d0 + plan_time_gap_s v_lead (_centre)
        self.replan_times_s: list[float] = []      # the 10 Hz re-plans made while pulsing and gliding, wall s
        self.probe_times_s: list[float] = []       # the probes made while following, wall s
        self.plans = 0
        self.mode_steps = {PNG: 0, FOLLOW: 0}
        self.follow_reasons: dict[str, int] = {}
        self.planned_gap_m: np.ndarray | None = None     # the predicted gap of the plan being followed
        self.prepare_time_s = 0.0                  # :meth:`prepare`'s wall time, s

    @property
    def start_penalty_l(self) -> float:
        """The planner's fuel equivalent of an engine start, l (what the reports charge a start)."""
        return self.planner.start_penalty_l

    # --- the set speed -------------------------------------------------------------------------------------

    @property
    def target_speed_mps(self) -> float:
        return self.set_speed_mps

    def set_target_speed(self, speed_mps: float) -> None:
        """A new set speed while driving (the next re-plan takes it)."""
        v = float(speed_mps)
        if not (math.isfinite(v) and self.params.vehicle.min_speed < v <= self.params.max_speed):
            raise ValueError(f'target speed {speed_mps!r} m/s is outside the model\'s range')
        self.set_speed_mps = v
        self.acc.set_speed_mps = v
        self._next_plan_t = -math.inf

    def cap_mps(self, measurement: Measurement) -> float:
        """The set speed or the lowest limit within LIMIT_PREVIEW_S ahead, whichever is lower, m/s."""
        return min(self.set_speed_mps, limit_ahead_mps(self.speed_limit, measurement))

    def prepare(self, measurement: Measurement, lead: LeadState | None) -> list[float]:
        """Before the drive (the harness calls it ahead of its first, timed step): what the first step's plan would
        build at ``measurement`` and ``lead``: the target's orbit and NLPs
        (:meth:`~hev_cruise_planner.planning.receding.HorizonPlanner.prepare`), then one rehearsal plan from that
        state (the forward simulation's and the hold candidate's functions are built on a plan's first use), whose
        result is dropped and the planner's warm start restored (:meth:`~hev_cruise_planner.planning.receding.
        HorizonPlanner.checkpoint`): the drive's first plan, from the cold start as before, builds nothing. The
        targets prepared (none where the first step plans nothing: the eco law drives, the car is too slow, the
        orbit does not pay); its wall time in ``prepare_time_s``."""
        started = time.perf_counter()
        targets = []
        if not (self.mode == FOLLOW and not self.probe_behind_eco and self._eco_pays(measurement, lead)):
            target, _, _ = self._target(measurement, lead)
            if min(measurement.speed_mps, target) >= self.min_plan_speed_mps and \
                    self.cycle_saving_percent(target) >= self.min_cycle_saving_percent:
                planner = self.planner
                planner.prepare(target)
                checkpoint, budget = planner.checkpoint(), planner.max_plan_iterations
                planner.max_plan_iterations = self.probe_iterations
                try:
                    planner.plan(measurement.speed_mps, measurement.soc, target, None, 0.0,
                                 soc_reference=measurement.soc if self.soc_reference is None else self.soc_reference)
                except (InvalidRequest, PlanningError, PlantError):
                    pass                        # the rehearsal's outcome does not matter; what it built does
                finally:
                    planner.restore(checkpoint)
                    planner.max_plan_iterations = budget
                targets.append(target)
        self.prepare_time_s += time.perf_counter() - started
        return targets

    # --- one step ------------------------------------------------------------------------------------------

    def __call__(self, measurement: Measurement, lead: LeadState | None, grade_percent: float,
                 dt_s: float) -> tuple[float, float]:
        t = measurement.t_s
        if self.eco is not None and self.eco.soc_reference is None:     # the SOC at the first call, as the ACC's
            self.eco.soc_reference = measurement.soc if self.soc_reference is None else self.soc_reference
        eco = None                              # whether the eco law drives (asked once a step, when needed)
        if t >= self._next_plan_t - 1e-9:
            if self.mode == FOLLOW and not self.probe_behind_eco:
                eco = self._eco_pays(measurement, lead)
            # no probe where the eco law drives (the reason 'eco'; probe_behind_eco: the follower of before)
            why = 'eco' if eco else self._replan(measurement, lead)
            if why is not None:
                self._follow(why)
            self._next_plan_t = t + (self.replan_period_s if self.mode == PNG else self.probe_period_s)
        command = None
        if self.mode == PNG:
            if t - self._plan_t > self.replan_period_s + 1e-9:      # no re-plan in time: the ACC law takes over
                self._follow('late')
            else:
                sp = self._setpoints
                k = min(int(math.floor((t - self._plan_t) / self.replan_period_s + 1e-9)), sp['t_s'].size - 1)
                command = (float(sp['engine_power_w'][k]), float(sp['motor_power_w'][k]))
        if command is None and (eco if eco is not None else self._eco_pays(measurement, lead)):
            command = self.eco(measurement, lead, grade_percent, dt_s)
            self.eco_steps += 1
        elif self.eco is not None:
            self.eco.reset()
        if command is None:
            self.acc.time_gap_s = self.follow_time_gap_s(measurement.speed_mps, lead)
            command = self.acc(measurement, lead, grade_percent, dt_s)
        self.mode_steps[self.mode] += 1
        on = command[0] > ENGINE_ON_THRESHOLD_W
        if on != self._engine_on:
            self._engine_on, self._since = on, t
        return command

    def follow_time_gap_s(self, speed_mps: float, lead: LeadState | None) -> float:
        """The follow law's time gap now: the current one ``(gap - d0) / v`` within ``follow_time_gap_range_s``
        (inside it the law only matches the lead's speed and lets the gap float; outside it, it closes on the
        range's nearer end), the planner's ``plan_time_gap_s`` without a lead or at a crawl."""
        lo, hi = self.follow_time_gap_range_s
        if lead is None:
            return self.plan_time_gap_s
        d0 = self.band.standstill_gap_m
        # the time gap gap / v = h + d0 / v stays below h_max by FOLLOW_TIME_GAP_MARGIN_S where it can
        hi = max(lo, min(hi, self.band.max_time_gap_s - FOLLOW_TIME_GAP_MARGIN_S - d0 / max(speed_mps, 1.0)))
        if speed_mps < self.min_plan_speed_mps:
            return float(min(self.plan_time_gap_s, hi))
        return float(min(max((lead.gap_m - d0) / speed_mps, lo), hi))

    def _eco_pays(self, measurement: Measurement, lead: LeadState | None) -> bool:
        """Whether the follow mode's law is the eco-following law now: behind a lead that is the target (not faster
        than the set speed or the limit ahead), wherever the planner is not asked to plan (the orbit at the lead's
        speed, rounded as the plans' target, saves less than ``min_cycle_saving_percent``: by default above about
        70 km/h) or the orbit saves at least ``eco_min_cycle_saving_percent`` (5 %), or the lead is slower than the
        planner's lowest target. So by default everywhere behind such a lead; a planner told to plan where its orbit
        saves less than 5 % (``min_cycle_saving_percent`` below it) keeps the ACC law there, whose steady following
        its plans start from."""
        if self.eco is None or lead is None:
            return False
        cap = self.cap_mps(measurement)
        if lead.speed_mps > cap:
            return False
        if self.min_cycle_saving_percent >= self.eco_min_cycle_saving_percent:
            return True         # saving < the one or >= the other whatever it is: no orbit needed (the default)
        target = round(lead.speed_mps * 3.6 / TARGET_STEP_KMH) * TARGET_STEP_KMH / 3.6
        if target < self.planner.min_target_speed_mps:
            return True
        saving = self.cycle_saving_percent(min(target, self.planner.max_target_speed_mps))
        return saving < self.min_cycle_saving_percent or saving >= self.eco_min_cycle_saving_percent

    def _follow(self, reason: str) -> None:
        self.mode, self._setpoints, self._plan_t, self.planned_gap_m = FOLLOW, None, None, None
        self.follow_reasons[reason] = self.follow_reasons.get(reason, 0) + 1

    def _target(self, measurement: Measurement, lead: LeadState | None) -> tuple[float, float, bool]:
        """(the plan's target, the cap, whether the lead is the target)."""
        cap = self.cap_mps(measurement)
        lead_bound = lead is not None and lead.speed_mps <= cap
        raw = lead.speed_mps if lead_bound else cap
        target = round(raw * 3.6 / TARGET_STEP_KMH) * TARGET_STEP_KMH / 3.6
        target = min(max(target, self.planner.min_target_speed_mps), cap, self.planner.max_target_speed_mps)
        return target, cap, lead_bound

    def cycle_saving_percent(self, target_speed_mps: float) -> float:
        """What the planner's periodic orbit at this target saves on holding it (per cent of the constant-speed
        fuel; <= 0 where it does not pay)."""
        if target_speed_mps not in self._cycle_saving:
            cycle = self.planner.cycle(target_speed_mps)
            cs = float(model.constant_speed_fuel(self.params, target_speed_mps)[1])
            fuel = cycle.rate_l_per_s / target_speed_mps * 1e5
            self._cycle_saving[target_speed_mps] = (1.0 - fuel / cs) * 100.0 if cycle.pays else 0.0
        return self._cycle_saving[target_speed_mps]

    def _virtual_gap(self, measurement: Measurement, target: float) -> float:
        t, s = measurement.t_s, measurement.distance_m
        if self._virtual is None or self._virtual[2] != target or self.mode != PNG:
            self._virtual = (t, s, target)
        t0, s0, _ = self._virtual
        return s0 + target * (t - t0) - s

    def _replan(self, measurement: Measurement, lead: LeadState | None) -> str | None:
        """Make and check a plan; None if it is followed from now on, else why not. Its wall time, from here (the
        orbit and NLP of a new target included) to the end of the plan, is recorded where a plan is made."""
        started = time.perf_counter()
        v, t = measurement.speed_mps, measurement.t_s
        target, cap, lead_bound = self._target(measurement, lead)
        if min(v, target) < self.min_plan_speed_mps:
            return 'slow'
        planner = self.planner
        if self.cycle_saving_percent(target) < self.min_cycle_saving_percent:
            return 'no_saving'
        if lead_bound:
            period = planner.cycle(target).period_s
            nominal = max(1, int(round(planner.horizon_s / period))) * period     # the plan's nominal horizon
            gap = lead.gap_m - self.band.standstill_gap_m - self.plan_time_gap_s * lead.speed_mps \
                - self._gap_bias_m + (lead.speed_mps - target) * nominal
        else:
            gap = self._virtual_gap(measurement, target)
        if self.soc_reference is None:
            self.soc_reference = measurement.soc
        minimum = planner.min_on_s if self._engine_on else planner.min_off_s
        first_min = max(0.0, minimum - (t - self._since))
        elapsed = None if self._last_plan_t is None else t - self._last_plan_t
        planner.max_plan_iterations = self.replan_iterations if self.mode == PNG else self.probe_iterations
        if self.speed_limit is not None:
            # behind a lead, up to the set speed or the limit; to a virtual vehicle (no lead, or one faster than
            # the cap), the target is the mean speed, as on the free road, and the limit alone is the upper bound
            planner.speed_band_mps = (0.0, cap if lead_bound else limit_ahead_mps(self.speed_limit, measurement))
        times = self.replan_times_s if self.mode == PNG else self.probe_times_s
        try:
            result = planner.plan(v, measurement.soc, target, None, gap, soc_reference=self.soc_reference,
                                  engine_on=self._engine_on, first_min_s=first_min, elapsed_s=elapsed)
        except (InvalidRequest, PlanningError, PlantError):
            return 'failed'
        finally:
            times.append(time.perf_counter() - started)
            self.plans += 1
        if result.plan is not None:
            self._last_plan_t = t
        if self._late(started):
            return 'late'
        if result.kind is not PlanKind.PULSE_GLIDE:
            return 'hold'
        sp = result.resample(self.replan_period_s)
        tau, vp = np.asarray(sp['t_s'], float), np.asarray(sp['speed_mps'], float)
        if not all(np.all(np.isfinite(sp[k])) for k in ('t_s', 'speed_mps', 'engine_power_w', 'motor_power_w')):
            return 'failed'
        if self.speed_limit is not None:
            s = np.concatenate(([0.0], np.cumsum(0.5 * (vp[1:] + vp[:-1]) * np.diff(tau))))
            limits = np.array([self.speed_limit.at(measurement.distance_m + x) for x in s])
            if np.any(vp > limits + SPEED_LIMIT_TOLERANCE_MPS):
                return 'speed_limit'
        if lead is not None:
            if lead_bound:
                self._centre(lead, tau, vp)
            why = self.check_band(lead, tau, vp, lead_bound)
            if why is not None:
                return why
            self.planned_gap_m = predicted_gap_m(lead, tau, vp)[0]
        if self._late(started):             # the check too: what counts is when the setpoints are handed out
            return 'late'
        self._setpoints, self._plan_t, self.mode = sp, t, PNG
        return None

    def _late(self, started: float) -> bool:
        """Whether the re-plan begun at ``started`` (perf_counter) is over ``max_replan_wall_s`` by now."""
        return self.max_replan_wall_s is not None and time.perf_counter() - started > self.max_replan_wall_s

    def _centre(self, lead: LeadState, t_s: np.ndarray, speed_mps: np.ndarray) -> None:
        """Move the end gap of the next plans by ``centre_gain`` x half the difference of this plan's rooms to the
        band's edges (an integrator: the plan's gap swing is then centred in the band), within +-half the band."""
        n = int(np.searchsorted(t_s, self.check_horizon_s, side='right'))
        gap, _ = predicted_gap_m(lead, t_s[:n], speed_mps[:n])
        room_low = float(np.min(gap - self.band.min_gap_m(speed_mps[:n])))
        room_high = float(np.min(self.band.max_gap_m(speed_mps[:n]) - gap))
        half = 0.5 * (self.band.max_time_gap_s - self.band.min_time_gap_s) * lead.speed_mps
        self._gap_bias_m = float(np.clip(self._gap_bias_m + self.centre_gain * 0.5 * (room_high - room_low),
                                         -half, half))

    def check_band(self, lead: LeadState, t_s: np.ndarray, speed_mps: np.ndarray, upper: bool) -> str | None:
        """None if the plan's predicted gap stays in the band (with the margin of the mode), else ``band_low`` or
        ``band_high``; the upper edge only if ``upper``."""
        n = int(np.searchsorted(t_s, self.check_horizon_s, side='right'))
        t_s, speed_mps = t_s[:n], speed_mps[:n]
        gap, _ = predicted_gap_m(lead, t_s, speed_mps)
        margin = (self.stay_margin_s if self.mode == PNG else self.enter_margin_s) * speed_mps
        if np.any(gap < self.band.min_gap_m(speed_mps) + margin):
            return 'band_low'
        if upper and np.any(gap > self.band.max_gap_m(speed_mps) - margin):
            return 'band_high'
        return None

    # --- the report ----------------------------------------------------------------------------------------

    def stats(self) -> dict:
        """Plans made, the share of steps in pulse-and-glide and under the eco-following law, why it followed, the
        wall time (ms) of the 10 Hz re-plans (``replan_time_ms``) and of the probes (``probe_time_ms``)."""
        steps = sum(self.mode_steps.values())
        return {'plans': self.plans, 'replans': len(self.replan_times_s), 'probes': len(self.probe_times_s),
                'pulse_glide_fraction': self.mode_steps[PNG] / steps if steps else 0.0,
                'eco_follow_fraction': self.eco_steps / steps if steps else 0.0,
                'follow_reasons': dict(self.follow_reasons), 'replan_time_ms': time_stats_ms(self.replan_times_s),
                'probe_time_ms': time_stats_ms(self.probe_times_s), 'prepare_time_ms': self.prepare_time_s * 1e3}


def time_stats_ms(times_s) -> dict:
    """p50, p99 and max of wall times given in s, ms (None without any)."""
    ms = np.asarray(times_s, dtype=float) * 1e3
    if ms.size == 0:
        return {'p50': None, 'p99': None, 'max': None}
    return {'p50': float(np.median(ms)), 'p99': float(np.percentile(ms, 99)), 'max': float(ms.max())}
