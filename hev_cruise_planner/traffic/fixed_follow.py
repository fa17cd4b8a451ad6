"""Fixed-mode following: the ACC's speed profile with the SOC pulse-and-glide power split (SOC-PnG behind a lead).

Fixed mode is the paper's second problem: the speed is not the planner's to choose (there: the target at every
instant), and the fuel comes from the power split alone: the engine pulses at an efficient power and charges the
battery (the *pulse*), then is off while the motor drives (the *glide*), charge-sustaining. Behind a lead the
speed is the traffic's: :class:`FixedModeFollower` drives exactly the ACC baseline's speed law (the same
:class:`~.pg_follower.SpeedLimitedAcc`, its speed controller and constant-time-gap law at h_min, its limits) and
re-splits, every step, the wheel power that law asks for. So the gap, the time gap and the safety are the ACC's
(every command still passes the harness's safety filter, which rests on no law or plan), and every difference in
fuel is the split's.

**The split** at the step's speed v and wheel power W > 0 (the ACC's traction command, ``eta_C P_e + P_m``):

- the two-level cycle of the planner's fixed mode (:func:`~hev_cruise_planner.vehicle.pulse_cycles.
  two_level_soc_cycle`, eqs. 28-31 with the real losses) at that W instead of the road load: the engine at P
  charging with ``W - eta_C P``, then off with the motor driving W, the pulse's share of the time set by the
  battery currents so that the charge balances; P chosen to minimise the fuel per second (Brent's method,
  :func:`~hev_cruise_planner.vehicle.pulse_cycles.minimize_bounded`, within the engine's and the charging
  limits). At the road load this *is* the planner's fixed-mode orbit (``test/test_traffic_fixed.py`` checks it
  against :func:`~hev_cruise_planner.planning.reference.reference_cycle`);
- it is used where it pays against the engine alone at ``W / eta_C`` (the ACC's split at the SOC reference) with
  the planner's start penalty (DEFAULT_START_PENALTY_L) charged once per cycle, the cycle being the one whose SOC
  swing is FIXED_MAX_SOC_SWING (the planner's fixed-mode rule: break-even 41 km/h at the road load). Elsewhere
  (braking, a wheel power the motor cannot drive alone, a split that does not pay) the ACC's own command;
- the phases switch on the SOC, as the planner's charge-sustaining cycle is centred on the drive's reference
  (:mod:`hev_cruise_planner.planning.sustain`): glide -> pulse at ``SOC_ref - swing / 2``, pulse -> glide at
  ``SOC_ref + swing / 2``; the engine, once off in a glide, stays off at least DEFAULT_MIN_OFF_S where the
  motor can drive (the planner's minimum off time). The ACC's commands between keep its charge-sustaining share,
  so the SOC comes back to the reference wherever the split does not pay;
- a surplus above the band (``SOC > SOC_ref + swing / 2``: what braking regenerated) is spent driving on the
  motor alone wherever the engine alone would run below its sweet spot (``W / eta_C`` below
  :func:`~hev_cruise_planner.vehicle.model.best_efficiency_point`), its low-load region
  (``spend_surplus=False``: only the ACC's charge-sustaining share spends it; docs/traffic.md has both).

Why not the fixed-mode NLP planner: its plans hold the speed at a target, and behind a lead the speed is the
lead's; the split above is what its orbit does at every speed the lead gives, without a plan (docs/traffic.md,
"Fixed mode behind a lead"). Deterministic; pure Python, no ROS.
"""

from __future__ import annotations

import math
from functools import lru_cache

from ..planning.reference import DEFAULT_MIN_OFF_S, DEFAULT_START_PENALTY_L, FIXED_MAX_SOC_SWING
from ..sim.drive import Measurement
from ..sim.plant import engine_power_limit_w, motor_power_limits_w
from ..vehicle import model
from ..vehicle.params import HEVParams
from ..vehicle.pulse_cycles import PULSE_MARGIN, TwoLevelCycles, minimize_bounded
from .lead import LeadState
from .pg_follower import DEFAULT_REPLAN_PERIOD_S, SpeedLimitedAcc, time_stats_ms
from .safety import GapBand
from .speed_limit import SpeedLimit

SOC_PULSE, SOC_GLIDE, ELECTRIC, ACC = 'soc_pulse', 'soc_glide', 'electric', 'acc'
SPLIT_SPEED_STEP_MPS = 0.05            # the split's table: speed and wheel power rounded to these
SPLIT_POWER_STEP_W = 50.0


@lru_cache(maxsize=1 << 16)
def split_at(p: HEVParams, speed_mps: float, wheel_w: float, swing: float = FIXED_MAX_SOC_SWING,
             start_penalty_l: float = DEFAULT_START_PENALTY_L):
    """The split of the module docstring at exactly (speed, wheel power): (pulse power W, its fuel l/s with the
    start penalty spread over the cycle whose SOC swing is ``swing``, the engine alone's l/s), or None where no
    two-level split exists (the motor cannot drive W alone, or no pulse power charges). Brent's method to 1 W."""
    v, eta = speed_mps, p.vehicle.cvt_efficiency
    lo_m, hi_m = motor_power_limits_w(p, v, 0.5 * (p.battery.soc_min + p.battery.soc_max))
    if not (wheel_w > 0.0 and wheel_w <= hi_m):
        return None
    direct = float(model.fuel_rate_l_per_s(p, wheel_w / eta))
    cycles = TwoLevelCycles(p, v, math.inf, wheel_w)        # the limits are the bracket's
    lo = wheel_w / eta * PULSE_MARGIN
    hi = min(float(engine_power_limit_w(p, v)), (wheel_w - lo_m) / eta)
    if hi <= lo or cycles.i_glide <= 0.0:
        return None

    def rate(power_w: float) -> float:
        return float(cycles.charge_balance(power_w)[1])

    power, fuel = minimize_bounded(rate, lo, hi, xatol=1.0)
    if rate(hi) < fuel:
        power = hi
    fraction, fuel, pb = cycles.charge_balance(power)
    period = swing / float(model.soc_rate(p, pb)) / fraction    # the cycle whose SOC swing is ``swing``
    return float(power), float(fuel) + start_penalty_l / period, direct


def two_level_split(p: HEVParams, speed_mps: float, wheel_w: float, *, swing: float = FIXED_MAX_SOC_SWING,
                    start_penalty_l: float = DEFAULT_START_PENALTY_L):
    """The split of the module docstring at (speed, wheel power), on its table (speed to SPLIT_SPEED_STEP_MPS,
    power to SPLIT_POWER_STEP_W): (pulse power W, fuel l/s with the start penalty, the engine alone's l/s) or
    None."""
    v = round(float(speed_mps) / SPLIT_SPEED_STEP_MPS) * SPLIT_SPEED_STEP_MPS
    w = round(float(wheel_w) / SPLIT_POWER_STEP_W) * SPLIT_POWER_STEP_W
    if v <= p.vehicle.min_speed or w <= 0.0:
        return None
    return split_at(p, v, w, float(swing), float(start_penalty_l))


class FixedModeFollower:
    """The fixed-mode follower of the module docstring: a following controller (:mod:`.following`) with the
    ACC's speed law and the SOC pulse-and-glide split. ``target_speed_mps`` is the set speed (the ACC's)."""

    name = 'fixed_mode_follower'
    mode = 'fixed'

    def __init__(self, params: HEVParams, target_speed_mps: float, band: GapBand | None = None, *,
                 speed_limit: SpeedLimit | None = None, soc_swing: float = FIXED_MAX_SOC_SWING,
                 start_penalty_l: float = DEFAULT_START_PENALTY_L, min_off_s: float = DEFAULT_MIN_OFF_S,
                 soc_reference: float | None = None, replan_period_s: float = DEFAULT_REPLAN_PERIOD_S,
                 spend_surplus: bool = True):
        swing, pen = float(soc_swing), float(start_penalty_l)
        if not (math.isfinite(swing) and 0.0 < swing <= 0.1):
            raise ValueError(f'soc_swing must be in (0, 0.1], got {soc_swing!r}')
        if not (math.isfinite(pen) and pen >= 0.0):
            raise ValueError(f'start_penalty_l must be >= 0, got {start_penalty_l!r}')
        self.params = params
        self.acc = SpeedLimitedAcc(params, target_speed_mps, band, speed_limit=speed_limit,
                                   soc_reference=soc_reference)
        self.soc_swing, self.start_penalty_l, self.min_off_s = swing, pen, float(min_off_s)
        self.replan_period_s = float(replan_period_s)     # no plans: kept for the reports' key
        self.spend_surplus = bool(spend_surplus)
        self._sweet_w = float(model.best_efficiency_point(params)[0])
        self.phase = SOC_GLIDE
        self.engine_on = False
        self._off_since = -math.inf
        self.mode_steps = {SOC_PULSE: 0, SOC_GLIDE: 0, ELECTRIC: 0, ACC: 0}
        self.follow_reasons: dict[str, int] = {}
        self.last_kind = ''                       # what drove the latest step: SOC_PULSE, SOC_GLIDE, ELECTRIC or ACC
        self.last_reason: str | None = None       # why the ACC's own command drove it (None: the split did)

    @property
    def target_speed_mps(self) -> float:
        return self.acc.set_speed_mps

    def set_target_speed(self, target_speed_mps: float) -> None:
        """A new set speed while driving (the ACC's)."""
        self.acc.set_speed_mps = float(target_speed_mps)

    @property
    def soc_reference(self) -> float | None:
        return self.acc.cruise.soc_reference

    def __call__(self, measurement: Measurement, lead: LeadState | None, grade_percent: float,
                 dt_s: float) -> tuple[float, float]:
        pe_acc, pm_acc = self.acc(measurement, lead, grade_percent, dt_s)
        t, v, soc, ref = measurement.t_s, measurement.speed_mps, measurement.soc, self.soc_reference
        command, why = self._split_command(v, soc, ref, t, pe_acc, pm_acc, dt_s)
        if command is None:
            command, kind = (pe_acc, pm_acc), ACC
            self.follow_reasons[why] = self.follow_reasons.get(why, 0) + 1
            self.last_reason = why
        else:
            kind, self.last_reason = why or self.phase, None
        self.mode_steps[kind] += 1
        self.last_kind = kind
        on = command[0] > 0.0
        if self.engine_on and not on:
            self._off_since = t
        self.engine_on = on
        return command

    def _split_command(self, v, soc, ref, t, pe_acc, pm_acc, dt_s):
        """(the split's command, '' or ELECTRIC: the motor alone outside the split) or (None, why not)."""
        p = self.params
        eta = p.vehicle.cvt_efficiency
        if pe_acc <= 0.0:
            return None, 'braking_or_coasting'
        wheel = eta * pe_acc + pm_acc
        half = 0.5 * self.soc_swing
        if self.phase == SOC_GLIDE and soc <= ref - half:
            self.phase = SOC_PULSE
        elif self.phase == SOC_PULSE and soc >= ref + half:
            self.phase = SOC_GLIDE
        pm_min, pm_max = motor_power_limits_w(p, v, soc, dt_s)
        split = two_level_split(p, v, wheel, swing=self.soc_swing, start_penalty_l=self.start_penalty_l)
        dwell = not self.engine_on and t - self._off_since < self.min_off_s - 1e-9
        if split is None or split[1] >= split[2]:
            # the engine stays off its minimum time; a surplus above the band (regenerated) is spent
            if (dwell and soc > ref - half or soc > ref + half and self._spend(wheel)) and 0.0 < wheel <= pm_max:
                return (0.0, wheel), ELECTRIC
            return None, 'no_split' if split is None else 'split_does_not_pay'
        if self.phase == SOC_GLIDE:
            if wheel > pm_max:
                return None, 'motor_cannot_drive'
            return (0.0, wheel), ''
        pe = min(split[0], float(engine_power_limit_w(p, v)))
        pm = wheel - eta * pe
        if pm < pm_min:                                     # the charge limit: the engine less
            pm = pm_min
            pe = (wheel - pm) / eta
        return (pe, pm), ''

    def _spend(self, wheel_w: float) -> bool:
        """Whether a surplus is spent at this wheel power: the engine alone would run below its sweet spot."""
        return self.spend_surplus and wheel_w / self.params.vehicle.cvt_efficiency < self._sweet_w

    def stats(self) -> dict:
        """The share of steps the split drove (``pulse_glide_fraction``: SOC pulse and glide), of those on the motor
        alone outside it (``electric_fraction``: the minimum off time, a surplus spent) and why the ACC's own
        command drove the others; no plans (the follower plans nothing: its keys are there, empty)."""
        steps = sum(self.mode_steps.values())
        return {'plans': 0, 'replans': 0, 'probes': 0,
                'pulse_glide_fraction': (self.mode_steps[SOC_PULSE] + self.mode_steps[SOC_GLIDE]) / steps
                if steps else 0.0,
                'eco_follow_fraction': 0.0, 'soc_pulse_fraction': self.mode_steps[SOC_PULSE] / steps if steps else 0.0,
                'electric_fraction': self.mode_steps[ELECTRIC] / steps if steps else 0.0,
                'follow_reasons': dict(self.follow_reasons), 'replan_time_ms': time_stats_ms([]),
                'probe_time_ms': time_stats_ms([])}
