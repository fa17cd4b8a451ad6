"""The gap band and a safety filter that does not rest on any optimiser.

The gap band (:class:`GapBand`)
-------------------------------
``d0 + h_min v <= gap <= d0 + h_max v`` (gap: the lead's rear bumper to the ego's front bumper, m; v the ego's
speed). Defaults, the issue's, with where they stand among published values:

- ``d0 = 5 m``, the gap at standstill: openpilot's longitudinal MPC stops 6 m behind (``STOP_DISTANCE``),
  FASTSim's eco-cruise follower keeps a 10 m minimum gap, IDM's jam distance ``s0`` is 2 m (Treiber, Hennecke
  and Helbing, Phys. Rev. E 62, 2000) and SUMO's default ``minGap`` 2.5 m.
- ``h_min = 1.2 s``: above the shortest time gap an ACC may offer (ISO 15622: 0.8 s) and the 0.9 s below
  which German courts fine drivers ("halber Tacho" is 1.8 s), below openpilot's 1.45 s (``T_FOLLOW``) and
  FASTSim's 2.0 s.
- ``h_max = 3.0 s``: beyond it the car falls behind the traffic and invites cut-ins (the issue); it is a
  target of the planner, not a safety limit, and nothing here enforces it.

The safety filter (:class:`SafetyFilter`)
-----------------------------------------
Every step it is given the requested command (powers), the measured state and the measured lead (gap, speed);
it computes the acceleration the request gives (:func:`~.actuation.command_acceleration_mps2`) and the
largest acceleration it allows, and passes the request unchanged if it is within that bound (to
ALLOWED_TOLERANCE_MPS2), or overrides it with the bound, realised by the baseline's powertrain rule
(:func:`~.actuation.powers_for_acceleration`; braking: regeneration, then the friction brake). The bound is

``a_allowed = max(-b_ego, min(a_band, a_stop))``

- ``a_band``, the band's lower edge as a control barrier function (Ames, Grizzle and Tabuada, "Control barrier
  function based quadratic programs with application to adaptive cruise control", IEEE CDC 2014): with
  ``e = gap - d0 - h_min v``, ``de/dt = v_lead - v - h_min a``, and the condition ``de/dt >= -lambda e`` is
  ``a <= (v_lead - v + lambda e) / h_min``. It lets the car approach the edge no faster than ``e(t) >= e(0)
  exp(-lambda t)`` and pulls it back as fast when it is inside; ``lambda`` = DEFAULT_BARRIER_RATE_PER_S. It is
  also the constant-time-gap law (Rajamani, Vehicle Dynamics and Control, the chapter on ACC: ``a = -(1/h)
  (de_s/dt + lambda delta)``) at ``h = h_min``: the ACC baseline (:mod:`.acc`) follows with it.
- ``a_stop``, the worst case (:func:`stopping_acceleration_limit`): the largest acceleration for the next step
  such that if the lead brakes at ``b_lead`` to a stop from now on and the ego, after this step, brakes at
  ``b_ego`` to a stop, the gap never falls below ``d0`` (:func:`worst_case_min_gap_m`, exact for these
  piecewise-constant decelerations). If this holds now it holds at the next step with ``a = -b_ego``
  whatever the lead does within ``b_lead`` (the lead's position is then never behind its worst case, and the
  ego's braking continues the profile that was checked), and the plant under a held braking power decelerates
  at least as hard as predicted (the deceleration grows as the speed falls): so the gap stays >= d0 for every
  lead that brakes no harder than ``b_lead``, if it held at the start. ``b_ego = b_lead`` = 8 m/s^2
  (DEFAULT_MAX_DECEL_MPS2): a passenger car's full braking on dry asphalt (about 0.8 g); the lead braking at
  6 m/s^2 to a stop from 100 km/h, the issue's test, is inside it.

Where ``a_band < -b_ego`` (the lead braked harder than the band allows to follow), the car brakes at ``b_ego``
and the band is left; the hard bound is never left (``a_stop >= -b_ego`` while its condition holds). No lead:
every command passes. Pure Python, no ROS.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..vehicle.params import HEVParams
from .actuation import command_acceleration_mps2, powers_for_acceleration
from .lead import LeadState

DEFAULT_STANDSTILL_GAP_M = 5.0
DEFAULT_MIN_TIME_GAP_S = 1.2
DEFAULT_MAX_TIME_GAP_S = 3.0
DEFAULT_MAX_DECEL_MPS2 = 8.0
DEFAULT_BARRIER_RATE_PER_S = 0.4       # lambda: e decays no faster than with a 2.5 s time constant
ALLOWED_TOLERANCE_MPS2 = 1e-6          # a request this close to the bound passes (rounding)
MAX_ACCEL_MPS2 = 10.0                  # the bisection's upper end: beyond anything the powertrain can give
BISECTION_STEPS = 40


@dataclass(frozen=True)
class GapBand:
    """``d0 + h_min v <= gap <= d0 + h_max v`` (see the module docstring)."""

    standstill_gap_m: float = DEFAULT_STANDSTILL_GAP_M
    min_time_gap_s: float = DEFAULT_MIN_TIME_GAP_S
    max_time_gap_s: float = DEFAULT_MAX_TIME_GAP_S

    def __post_init__(self):
        d0, lo, hi = self.standstill_gap_m, self.min_time_gap_s, self.max_time_gap_s
        if not all(isinstance(x, (int, float)) and math.isfinite(x) for x in (d0, lo, hi)):
            raise ValueError('gap band: d0, h_min and h_max must be finite numbers')
        if not (d0 > 0 and 0 < lo < hi):
            raise ValueError(f'gap band: need d0 > 0 and 0 < h_min < h_max, got d0={d0:g} m, '
                             f'h_min={lo:g} s, h_max={hi:g} s')

    def min_gap_m(self, speed_mps: float) -> float:
        return self.standstill_gap_m + self.min_time_gap_s * speed_mps

    def max_gap_m(self, speed_mps: float) -> float:
        return self.standstill_gap_m + self.max_time_gap_s * speed_mps

    def initial_gap_m(self, speed_mps: float, given: float | None = None) -> float:
        """A drive's first gap, m: ``given``, or by default d0 plus the middle of the band's time gaps times the
        speed (d0 at rest); ValueError (one line) if it is not a number of at least d0."""
        gap = (self.standstill_gap_m + 0.5 * (self.min_time_gap_s + self.max_time_gap_s) * speed_mps
               if given is None else float(given))
        if not (math.isfinite(gap) and gap >= self.standstill_gap_m):
            raise ValueError(f'initial gap {given!r} m must be at least d0 = {self.standstill_gap_m:g} m')
        return gap


@dataclass(frozen=True)
class BrakingLimits:
    """The ego's full braking and the hardest braking assumed of the lead, m/s^2 (> 0)."""

    ego_max_decel_mps2: float = DEFAULT_MAX_DECEL_MPS2
    lead_max_decel_mps2: float = DEFAULT_MAX_DECEL_MPS2

    def __post_init__(self):
        for name in ('ego_max_decel_mps2', 'lead_max_decel_mps2'):
            x = getattr(self, name)
            if not (isinstance(x, (int, float)) and math.isfinite(x) and x > 0):
                raise ValueError(f'{name} must be a positive number, got {x!r}')


# --- the worst case ------------------------------------------------------------------------------------

def _motion(x0: float, v0: float, phases) -> list[tuple[float, float, float, float, float]]:
    """Segments (t0, t1, x0, v0, a) of a vehicle that starts at (x0, v0) and runs ``phases`` (duration or
    inf, acceleration) in turn, its speed held at 0 once it reaches 0 under braking; a final segment at rest
    to t = inf."""
    segs, t, x, v = [], 0.0, x0, v0
    for duration, a in phases:
        if v <= 0.0 and a <= 0.0:
            continue
        end = duration
        if a < 0.0 and v + a * duration < 0.0:
            end = v / -a                       # stops within the phase
        if end > 0.0:
            segs.append((t, t + end, x, v, a))
            x += v * end + 0.5 * a * end * end
            v = 0.0 if end < duration else v + a * end
            t += end
        if end < duration:                      # stopped: the rest is standing
            break
    if v > 0.0:
        raise ValueError('a vehicle profile must end at rest')
    segs.append((t, math.inf, x, 0.0, 0.0))
    return segs


def _at(segs, t: float) -> tuple[float, float, float]:
    """(x, v, a) of a :func:`_motion` profile at time t."""
    for t0, t1, x0, v0, a in segs:
        if t < t1 or t1 == math.inf:
            dt = t - t0
            return x0 + v0 * dt + 0.5 * a * dt * dt, v0 + a * dt, a
    raise AssertionError('unreachable')


def worst_case_min_gap_m(gap_m: float, speed_mps: float, lead_speed_mps: float, accel_mps2: float, dt_s: float,
                         limits: BrakingLimits) -> float:
    """The smallest gap over all future time (m) if the ego accelerates at ``accel_mps2`` for ``dt_s`` and
    then brakes at the ego's limit to a stop, while the lead brakes at its limit to a stop from now on."""
    v, vl = max(float(speed_mps), 0.0), max(float(lead_speed_mps), 0.0)
    ego = _motion(0.0, v, ((float(dt_s), float(accel_mps2)), (math.inf, -limits.ego_max_decel_mps2)))
    lead = _motion(float(gap_m), vl, ((math.inf, -limits.lead_max_decel_mps2),))
    times = sorted({s[0] for s in ego} | {s[0] for s in lead})
    best = math.inf
    for k, ta in enumerate(times):
        xe, ve, ae = _at(ego, ta)
        xl, vlt, al = _at(lead, ta)
        dx, dv, da = xl - xe, vlt - ve, al - ae
        best = min(best, dx)
        tb = times[k + 1] if k + 1 < len(times) else math.inf
        if da > 0.0 and dv < 0.0:               # the gap has its lowest point where the speeds are equal
            tau = min(-dv / da, tb - ta)
            best = min(best, dx + dv * tau + 0.5 * da * tau * tau)
    return best


def stopping_acceleration_limit(gap_m: float, speed_mps: float, lead_speed_mps: float, dt_s: float,
                                standstill_gap_m: float, limits: BrakingLimits) -> float:
    """The largest acceleration over the next step (m/s^2) that keeps :func:`worst_case_min_gap_m` >= d0,
    within [-b_ego, MAX_ACCEL_MPS2]; -b_ego if even that does not (the state is already unsafe)."""
    def safe(a):
        return worst_case_min_gap_m(gap_m, speed_mps, lead_speed_mps, a, dt_s, limits) >= standstill_gap_m
    lo, hi = -limits.ego_max_decel_mps2, MAX_ACCEL_MPS2
    if safe(hi):
        return hi
    if not safe(lo):
        return lo
    for _ in range(BISECTION_STEPS):
        mid = 0.5 * (lo + hi)
        if safe(mid):
            lo = mid
        else:
            hi = mid
    return lo


def band_acceleration_limit(gap_m: float, speed_mps: float, lead_speed_mps: float, band: GapBand,
                            rate_per_s: float = DEFAULT_BARRIER_RATE_PER_S) -> float:
    """``(v_lead - v + lambda (gap - d0 - h_min v)) / h_min``, m/s^2 (the band's edge as a barrier)."""
    e = gap_m - band.min_gap_m(speed_mps)
    return (lead_speed_mps - speed_mps + rate_per_s * e) / band.min_time_gap_s


# --- the filter ----------------------------------------------------------------------------------------

@dataclass(frozen=True)
class FilterDecision:
    """What the filter let through: the command (W), whether it overrode the request and why (``pass``,
    ``band`` or ``stopping``: which bound was the lower; ``no_command``: there was no request), the request's
    acceleration (nan without one) and the bound (m/s^2; inf without a lead)."""

    engine_power_w: float
    motor_power_w: float
    overridden: bool
    reason: str
    requested_accel_mps2: float
    allowed_accel_mps2: float


class SafetyFilter:
    """The filter of the module docstring for the model's vehicle ``params``.

    ``soc_reference``: the SOC of the charge-sustaining share in an overriding command (None: the SOC at the
    first call).
    """

    def __init__(self, params: HEVParams, band: GapBand | None = None, limits: BrakingLimits | None = None, *,
                 barrier_rate_per_s: float = DEFAULT_BARRIER_RATE_PER_S, soc_reference: float | None = None):
        rate = float(barrier_rate_per_s)
        if not (math.isfinite(rate) and rate > 0):
            raise ValueError(f'barrier_rate_per_s must be a positive number, got {barrier_rate_per_s!r}')
        self.params = params
        self.band = band or GapBand()
        self.limits = limits or BrakingLimits()
        self.barrier_rate_per_s = rate
        self.soc_reference = soc_reference

    def allowed_acceleration(self, lead: LeadState | None, speed_mps: float, dt_s: float) -> tuple[float, str]:
        """(the bound m/s^2, which bound: ``band`` or ``stopping``; ``none`` without a lead)."""
        if lead is None:
            return math.inf, 'none'
        a_band = band_acceleration_limit(lead.gap_m, speed_mps, lead.speed_mps, self.band, self.barrier_rate_per_s)
        a_stop = stopping_acceleration_limit(lead.gap_m, speed_mps, lead.speed_mps, dt_s,
                                             self.band.standstill_gap_m, self.limits)
        reason = 'band' if a_band <= a_stop else 'stopping'
        return max(-self.limits.ego_max_decel_mps2, min(a_band, a_stop)), reason

    def _passes(self, lead: LeadState, speed_mps: float, accel: float, dt_s: float) -> bool:
        tol = ALLOWED_TOLERANCE_MPS2
        if accel > band_acceleration_limit(lead.gap_m, speed_mps, lead.speed_mps, self.band,
                                           self.barrier_rate_per_s) + tol:
            return False
        return worst_case_min_gap_m(lead.gap_m, speed_mps, lead.speed_mps, accel, dt_s,
                                    self.limits) >= self.band.standstill_gap_m

    def override_powers(self, accel_mps2: float, speed_mps: float, soc: float, grade_percent: float,
                        dt_s: float) -> tuple[float, float]:
        """The command that realises ``accel_mps2`` by the baseline's rule, W."""
        if self.soc_reference is None:
            self.soc_reference = soc
        return powers_for_acceleration(self.params, accel_mps2, speed_mps, soc, self.soc_reference, grade_percent,
                                       dt_s)

    def check(self, command: tuple[float, float] | None, speed_mps: float, soc: float, lead: LeadState | None,
              grade_percent: float, dt_s: float) -> FilterDecision:
        """Pass ``command`` (engine W, motor W) or override it (module docstring). None (no request: the
        controller failed): the filter holds the speed, or brakes to its bound where that is below zero."""
        if self.soc_reference is None:
            self.soc_reference = soc
        if command is None:
            bound, _ = self.allowed_acceleration(lead, speed_mps, dt_s)
            accel = min(bound, 0.0)
            pe, pm = self.override_powers(accel, speed_mps, soc, grade_percent, dt_s)
            return FilterDecision(pe, pm, True, 'no_command', math.nan, bound)
        pe, pm = float(command[0]), float(command[1])
        if lead is None:
            return FilterDecision(pe, pm, False, 'pass', math.nan, math.inf)
        accel = command_acceleration_mps2(self.params, speed_mps, soc, pe, pm, grade_percent, dt_s)
        if self._passes(lead, speed_mps, accel, dt_s):
            return FilterDecision(pe, pm, False, 'pass', accel, math.nan)
        bound, reason = self.allowed_acceleration(lead, speed_mps, dt_s)
        pe_o, pm_o = self.override_powers(bound, speed_mps, soc, grade_percent, dt_s)
        return FilterDecision(pe_o, pm_o, True, reason, accel, bound)
