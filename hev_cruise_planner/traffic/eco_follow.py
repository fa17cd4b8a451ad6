"""Eco-following: pulse and glide inside the gap band, with no optimiser, where the lead's speed keeps changing.

:class:`EcoFollowLaw` is the follow law of :class:`~.pg_follower.PulseGlideFollower` behind a lead (the ACC law
stays for the free road, a lead faster than the set speed and a crawl). It uses the whole band
``[d0 + h_min v, d0 + h_max v]`` as a store of distance, so that the car's kinetic energy, not the battery, carries
the engine from one efficient pulse to the next (the speed pulse and glide of the paper, realised by a switching
law instead of a plan). Two phases, with hysteresis:

- **glide**: engine off, motor off: the car coasts (the road load alone, ``-F_r(v) / M``). Where the lead slows
  down harder than that, the law brakes as the ACC does, regenerating, to the gap's lower threshold: the more
  braking of the constant-time-gap law ``(v_lead - v + lambda (gap - G_lo)) / h_lo`` and the constant deceleration
  that meets the lead's speed at ``G_lo`` (``-(v - v_lead)^2 / (2 (gap - G_lo))``: early and gentle, so that the
  motor rather than the friction brake takes it), where it decelerates more than coasting. Where no pulse fits
  (below), it follows smoothly at the upper threshold instead (the constant-time-gap law at ``G_hi``);
- **pulse**: the engine at its most efficient power (:func:`~hev_cruise_planner.vehicle.model.best_efficiency_point`,
  18.5 kW for the paper's car: the fuel this law saves is the engine's low-load efficiency it avoids), with the
  baseline's charge-sustaining motor share, the acceleration capped at +1 m/s^2 (the baseline's comfort limit:
  below about 15 km/h the cap, not the engine's sweet spot, sets the power). Where the lead pulls away faster
  than the pulse, the law accelerates as the ACC does to the gap's upper threshold (the constant-time-gap law at
  ``G_hi``, where it accelerates more than the pulse, within +1 m/s^2).

The switches look ahead with the lead at constant speed (:mod:`.lead`): glide -> pulse when, were the pulse to
start now, the gap would peak at the upper threshold (``gap + (v_lead - v)^2 / (2 a_pulse) >= G_hi``, the lead not
slower than the car: no pulse while the gap closes) or when even gliding it would not come down to it, and only if
the shortest pulse (``min_on_s``) and the glide after it keep the gap above ``G_lo`` (:meth:`EcoFollowLaw.
pulse_fits`; where the band is too narrow for it, at low speed, the law follows smoothly instead); pulse ->
glide when, were the glide to start now, the gap would bottom out at the lower threshold (``gap - (v - v_lead)^2 /
(2 a_coast) <= G_lo``). So the gap swings between the thresholds, ``G_lo = d0 + h_lo v`` and ``G_hi = min(d0 + h_hi
v, (h_max - margin) v)`` (the second keeps the time gap ``gap / v`` inside ``h_max`` at low speed), with ``h_lo =
h_min + margin`` and ``h_hi = h_max - margin``, margin DEFAULT_MARGIN_S: the whole band, less a margin that keeps
the car off the safety filter's barrier (:mod:`.safety`) and the time gap inside the band. The wider the swing,
the fewer engine starts; the engine stays on (off) at least DEFAULT_MIN_ON_S (DEFAULT_MIN_OFF_S), the planner's
minimum on and off times, unless a threshold is crossed (the gap law's demand wins at once). The defaults and
how they were calibrated, once for every lead: docs/traffic.md, "Eco-following".

Safety is not here: every command still passes the harness's safety filter, which rests on no law or plan.
Pure Python, no ROS.
"""

from __future__ import annotations

import math

from ..planning.reference import DEFAULT_MIN_OFF_S, DEFAULT_MIN_ON_S
from ..sim.baseline import BASELINE_K_SOC_W, BASELINE_MAX_ACCEL_MPS2
from ..sim.drive import Measurement
from ..vehicle import model
from ..vehicle.params import HEVParams
from .actuation import command_acceleration_mps2, limits_w, powers_for_acceleration
from .lead import LeadState
from .safety import DEFAULT_BARRIER_RATE_PER_S, GapBand

DEFAULT_MARGIN_S = 0.3                 # the thresholds this far inside the band's edges (time gap, s)
GLIDE, PULSE = 'glide', 'pulse'
MIN_RELATIVE_ACCEL_MPS2 = 0.05         # the look-ahead's deceleration floor (a pulse that barely accelerates)


class EcoFollowLaw:
    """The law of the module docstring. ``soc_reference``: the charge-sustaining reference (None: the SOC at the
    first call). Called like a following controller; :meth:`thresholds_m` gives ``(G_lo, G_hi)``."""

    name = 'eco_follow'

    def __init__(self, params: HEVParams, band: GapBand | None = None, *, margin_s: float = DEFAULT_MARGIN_S,
                 pulse_power_w: float | None = None, min_on_s: float = DEFAULT_MIN_ON_S,
                 min_off_s: float = DEFAULT_MIN_OFF_S, gap_rate_per_s: float = DEFAULT_BARRIER_RATE_PER_S,
                 soc_reference: float | None = None):
        self.params = params
        self.band = band or GapBand()
        m = float(margin_s)
        if not (math.isfinite(m) and 0 <= m < 0.5 * (self.band.max_time_gap_s - self.band.min_time_gap_s)):
            raise ValueError(f'margin_s must be in [0, half the band), got {margin_s!r}')
        self.margin_s = m
        self.h_lo = self.band.min_time_gap_s + m
        self.h_hi = self.band.max_time_gap_s - m
        pp = model.best_efficiency_point(params)[0] if pulse_power_w is None else float(pulse_power_w)
        if not (math.isfinite(pp) and 0 < pp <= params.engine.power_max):
            raise ValueError(f'pulse_power_w must be in (0, the engine\'s maximum], got {pulse_power_w!r}')
        self.pulse_power_w = pp
        self.min_on_s, self.min_off_s = float(min_on_s), float(min_off_s)
        self.gap_rate_per_s = float(gap_rate_per_s)
        self.soc_reference = soc_reference
        self.phase = GLIDE
        self._since = -math.inf
        self.phase_steps = {GLIDE: 0, PULSE: 0}
        self.switches = 0

    def reset(self) -> None:
        """Forget the phase (the next call starts gliding, its dwell free)."""
        self.phase, self._since = GLIDE, -math.inf

    def thresholds_m(self, speed_mps: float) -> tuple[float, float]:
        d0, v = self.band.standstill_gap_m, max(float(speed_mps), 0.0)
        lo = d0 + self.h_lo * v
        hi = max(lo, min(d0 + self.h_hi * v, (self.band.max_time_gap_s - self.margin_s) * v))
        return lo, hi

    def _pulse_command(self, v: float, soc: float, dt_s: float) -> tuple[float, float]:
        """The engine at the pulse power (no more than +1 m/s^2 needs), the baseline's charge-sustaining motor
        share."""
        p = self.params
        pe_max, pm_min, pm_max = limits_w(p, v, soc, dt_s)
        pm = min(max(BASELINE_K_SOC_W * (soc - self.soc_reference), pm_min), pm_max)
        wheel_cap = float(model.cruise_wheel_power(p, v)) + p.vehicle.mass * v * BASELINE_MAX_ACCEL_MPS2
        eta = p.vehicle.cvt_efficiency
        pe = min(self.pulse_power_w, pe_max, max((wheel_cap - pm) / eta, 0.0))
        return pe, pm

    def __call__(self, measurement: Measurement, lead: LeadState, grade_percent: float,
                 dt_s: float) -> tuple[float, float]:
        p = self.params
        t, v, soc = measurement.t_s, measurement.speed_mps, measurement.soc
        if self.soc_reference is None:
            self.soc_reference = soc
        lo, hi = self.thresholds_m(v)
        dv = lead.speed_mps - v                       # > 0: the lead pulls away
        pulse = self._pulse_command(v, soc, dt_s)
        a_pulse = command_acceleration_mps2(p, v, soc, *pulse, grade_percent, dt_s)
        a_coast = command_acceleration_mps2(p, v, soc, 0.0, 0.0, grade_percent, dt_s)
        dwell = t - self._since
        a_push = min((dv + self.gap_rate_per_s * (lead.gap_m - hi)) / self.h_hi, BASELINE_MAX_ACCEL_MPS2)
        peak = lead.gap_m + max(dv, 0.0) ** 2 / (2.0 * max(a_pulse, MIN_RELATIVE_ACCEL_MPS2))
        bottom = lead.gap_m - max(-dv, 0.0) ** 2 / (2.0 * max(-a_coast, MIN_RELATIVE_ACCEL_MPS2))
        fits = self.pulse_fits(lead.gap_m, dv, a_pulse, a_coast, lo)
        if self.phase == GLIDE:
            # pulse where the gap would peak at the upper threshold were the pulse to start now (the lead not
            # slower), or where it would not come down to it even gliding, and the shortest pulse fits the band
            if fits and ((dv >= 0.0 and peak >= hi) or bottom >= hi) and \
                    (dwell >= self.min_off_s - 1e-9 or bottom >= hi):
                self._switch(PULSE, t)
        elif bottom <= lo and (dwell >= self.min_on_s - 1e-9 or lead.gap_m <= lo):
            self._switch(GLIDE, t)
        self.phase_steps[self.phase] += 1
        if self.phase == GLIDE:
            room = lead.gap_m - lo
            a_brake = (dv + self.gap_rate_per_s * room) / self.h_lo
            if dv < 0.0 and room > 0.0:
                a_brake = min(a_brake, -dv * dv / (2.0 * room))
            if a_brake < a_coast:
                return powers_for_acceleration(p, a_brake, v, soc, self.soc_reference, grade_percent, dt_s)
            if not fits and a_push > a_coast:         # no pulse fits: follow smoothly at the upper threshold
                return powers_for_acceleration(p, a_push, v, soc, self.soc_reference, grade_percent, dt_s)
            return 0.0, 0.0
        if a_push > a_pulse:
            return powers_for_acceleration(p, a_push, v, soc, self.soc_reference, grade_percent, dt_s)
        return pulse

    def pulse_fits(self, gap_m: float, dv_mps: float, a_pulse: float, a_coast: float, lo_m: float) -> bool:
        """Whether the shortest pulse (``min_on_s`` at ``a_pulse``) started now, and the glide after it, keep the
        gap above ``lo_m`` behind a lead at constant speed (``dv_mps``: the lead's speed less the ego's)."""
        T = self.min_on_s
        gap = gap_m + dv_mps * T - 0.5 * a_pulse * T * T       # after the pulse
        dv = dv_mps - a_pulse * T
        return gap - max(-dv, 0.0) ** 2 / (2.0 * max(-a_coast, MIN_RELATIVE_ACCEL_MPS2)) >= lo_m

    def _switch(self, phase: str, t: float) -> None:
        self.phase, self._since = phase, t
        self.switches += 1
