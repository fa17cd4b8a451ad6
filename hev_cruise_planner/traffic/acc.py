"""The ACC baseline: what the car does in traffic without the planner.

An adaptive cruise control on the same plant and powertrain rule as the cruise-control baseline
(:class:`~hev_cruise_planner.sim.drive.BaselineCruiseController`), which it contains: every step it forms two
commands and applies the one that accelerates less (a min-selector, as production ACCs arbitrate between
their speed and distance controllers):

- the **speed controller**: the baseline's own command (:func:`~hev_cruise_planner.sim.drive.baseline_command`
  with its PI on speed, feed-forward, regeneration and charge-sustaining rule, imported, not copied); its
  integral moves only on the steps where the speed controller is the one applied;
- the **gap controller**, a constant-time-gap law (Rajamani, Vehicle Dynamics and Control, the chapter on ACC):
  ``a = (v_lead - v + lambda (gap - d0 - h v)) / h``, so that the gap error ``e = gap - d0 - h v`` decays as
  ``de/dt = -lambda e`` where the demand is not limited; ``h`` = the band's ``h_min`` (1.2 s: the same minimum
  gap as the planner's, :class:`~.safety.GapBand`), ``lambda`` = the safety filter's barrier rate (0.4 1/s), so
  that the ACC's law and the filter's band bound are the same function and the filter overrides the ACC only
  where the ACC's own limits bind. The demand is limited to [-ACC_MAX_DECEL_MPS2, +1 m/s^2]: -3.5 m/s^2 is the
  deceleration ISO 15622 allows an ACC (harder braking is the emergency brake's: here the safety filter's,
  which the harness applies to every controller alike), +1 m/s^2 the baseline's comfort limit. It is realised
  by the baseline's powertrain rule (:func:`~.actuation.powers_for_acceleration`).

Without a lead it is the cruise-control baseline, step for step. Called like every following controller
(:mod:`.following`): ``acc(measurement, lead, grade_percent, dt_s) -> (engine W, motor W)``. Pure Python, no ROS.
"""

from __future__ import annotations

import math

from ..sim.baseline import BASELINE_MAX_ACCEL_MPS2, BaselineCruiseController, baseline_command
from ..sim.drive import Measurement
from ..vehicle.params import HEVParams
from .actuation import command_acceleration_mps2, limits_w, powers_for_acceleration
from .lead import LeadState
from .safety import DEFAULT_BARRIER_RATE_PER_S, GapBand

ACC_MAX_DECEL_MPS2 = 3.5


class AccController:
    """The ACC of the module docstring. ``time_gap_s`` None: the band's ``h_min``."""

    name = 'acc'

    def __init__(self, params: HEVParams, target_speed_mps: float, band: GapBand | None = None, *,
                 time_gap_s: float | None = None, gap_rate_per_s: float = DEFAULT_BARRIER_RATE_PER_S,
                 soc_reference: float | None = None):
        self.params = params
        self.band = band or GapBand()
        h = self.band.min_time_gap_s if time_gap_s is None else float(time_gap_s)
        rate = float(gap_rate_per_s)
        if not (math.isfinite(h) and h > 0 and math.isfinite(rate) and rate > 0):
            raise ValueError(f'time_gap_s and gap_rate_per_s must be positive, got {time_gap_s!r}, {gap_rate_per_s!r}')
        self.time_gap_s = h
        self.gap_rate_per_s = rate
        self.cruise = BaselineCruiseController(params, target_speed_mps, soc_reference)
        self.following = False          # whether the gap controller was applied at the last step

    @property
    def target_speed_mps(self) -> float:
        return self.cruise.target_speed_mps

    def gap_acceleration(self, lead: LeadState, speed_mps: float) -> float:
        """The gap controller's demand, m/s^2, within [-ACC_MAX_DECEL_MPS2, BASELINE_MAX_ACCEL_MPS2]."""
        e = lead.gap_m - self.band.standstill_gap_m - self.time_gap_s * speed_mps
        a = (lead.speed_mps - speed_mps + self.gap_rate_per_s * e) / self.time_gap_s
        return min(max(a, -ACC_MAX_DECEL_MPS2), BASELINE_MAX_ACCEL_MPS2)

    def __call__(self, measurement: Measurement, lead: LeadState | None, grade_percent: float,
                 dt_s: float) -> tuple[float, float]:
        p, c = self.params, self.cruise
        v, soc = measurement.speed_mps, measurement.soc
        if c.soc_reference is None:
            c.soc_reference = soc
        pe, pm, integral = baseline_command(p, (c.kp, c.ki, c.k_soc), c.target_speed_mps, c.soc_reference, v, soc,
                                            c.integral_m, grade_percent if grade_percent != 0.0 else None, dt_s,
                                            limits_w(p, v, soc, dt_s))
        pe, pm = float(pe), float(pm)
        if lead is not None:
            a_gap = self.gap_acceleration(lead, v)
            if a_gap < command_acceleration_mps2(p, v, soc, pe, pm, grade_percent, dt_s):
                self.following = True
                return powers_for_acceleration(p, a_gap, v, soc, c.soc_reference, grade_percent, dt_s, c.k_soc)
        self.following = False
        c.integral_m = float(integral)
        return pe, pm
