"""The followers as a re-planning host publishes them: every call a plan of setpoints, with the gap it predicts.

:class:`PlanningFollower` is a :class:`~.pg_follower.PulseGlideFollower` (same arguments, same decisions) whose
:meth:`~PlanningFollower.plan_step` returns, besides the command for now, the plan a host (the ROS node) hands to
the vehicle: samples every ``replan_period_s`` from the measurement on, with the keys of
:meth:`~hev_cruise_planner.planning.plan.Plan.resample` (``t_s``, ``engine_power_w``, ``motor_power_w``,
``speed_mps``, ``soc``, ``engine_speed_radps``, ``cvt_ratio``) and ``gap_m``, the gap to the lead it predicts
(the lead at constant speed, :func:`~.pg_follower.predicted_gap_m`; NaN without a lead):

- **pulse and glide**: the rest of the plan being followed, from the sample in force now, and its predicted gap:
  all of it when this call re-planned (normally: every ``replan_period_s``), else from sample k of the plan made
  earlier; ``sample0_offset_s`` (<= 0) is then the time of the first published sample relative to the
  measurement (``plan time + k period - t``), and ``replanned`` says which;
- **follow**: the ACC law's command for this period, two samples (now and one period later, the same powers:
  the vehicle holds the last sample until the next plan); speed, SOC and gap one period ahead from the model's
  acceleration and SOC rate under that command at the measured state (constant over the period).

:class:`FixedPlanningFollower` is the fixed-mode follower (:class:`~.fixed_follow.FixedModeFollower`: the ACC's
speed law, the SOC pulse-and-glide power split) the same way: it plans nothing, so every call publishes the
command for this period as the two samples of **follow** above.

The vehicle's safety filter, not this plan, keeps the minimum gap (:mod:`.safety`). Pure Python, no ROS.
"""

from __future__ import annotations

import math

import numpy as np

from ..planning.plan import ENGINE_ON_THRESHOLD_W
from ..sim.drive import Measurement
from ..vehicle import model
from ..vehicle.params import HEVParams
from .actuation import command_acceleration_mps2
from .fixed_follow import FixedModeFollower
from .lead import LeadState
from .pg_follower import PNG, PulseGlideFollower

PLAN_KEYS = ('t_s', 'engine_power_w', 'motor_power_w', 'speed_mps', 'soc', 'engine_speed_radps', 'cvt_ratio',
             'gap_m')


class PlanningFollower(PulseGlideFollower):
    """See the module docstring; ``last_reason`` is why the latest call followed (None: pulse and glide)."""

    name = 'planning_follower'

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.last_reason: str | None = None
        self.replanned = False           # the latest plan_step's plan was made at that step
        self.sample0_offset_s = 0.0      # its first sample's time relative to the measurement, s (<= 0)

    def plan_step(self, measurement: Measurement, lead: LeadState | None, grade_percent: float,
                  dt_s: float) -> dict:
        """One step of the follower (:meth:`__call__`) and the plan from now on (module docstring)."""
        before, plans = dict(self.follow_reasons), self.plans
        command = self(measurement, lead, grade_percent, dt_s)
        changed = [k for k, n in self.follow_reasons.items() if n != before.get(k, 0)]
        if self.mode == PNG:
            self.last_reason = None
            self.replanned = self.plans > plans and self._plan_t == measurement.t_s
            return self._rest_of_plan(measurement)
        if changed:
            self.last_reason = changed[-1]
        self.replanned, self.sample0_offset_s = True, 0.0
        return held_command_plan(self.params, measurement, lead, grade_percent, dt_s, self.replan_period_s, command)

    def _rest_of_plan(self, measurement: Measurement) -> dict:
        sp, period = self._setpoints, self.replan_period_s
        k = min(int(math.floor((measurement.t_s - self._plan_t) / period + 1e-9)), sp['t_s'].size - 1)
        self.sample0_offset_s = min(self._plan_t + k * period - measurement.t_s, 0.0)
        out = {key: np.asarray(sp[key], dtype=float)[k:] for key in PLAN_KEYS if key not in ('t_s', 'gap_m')}
        n = out['engine_power_w'].size
        out['t_s'] = np.arange(n) * period
        gap = self.planned_gap_m
        out['gap_m'] = np.full(n, math.nan) if gap is None else np.asarray(gap, dtype=float)[k:k + n]
        return out



class FixedPlanningFollower(FixedModeFollower):
    """The fixed-mode follower as a host publishes it (module docstring); the attributes a host reads of
    :class:`PlanningFollower` (``replanned``, ``sample0_offset_s``, ``plans``, ``max_replan_wall_s``: None, it has no
    deadline) and ``mode``, the kind of the latest step (``soc_pulse``, ``soc_glide``, ``electric``, ``acc``)."""

    name = 'fixed_planning_follower'
    replanned = True
    sample0_offset_s = 0.0
    plans = 0
    max_replan_wall_s = None
    planned_gap_m = None
    planner = None                       # no NLP planner (PlanningFollower's, whose speed band a host resets)

    def __init__(self, params: HEVParams, target_speed_mps: float, *, replan_period_s: float, **kwargs):
        super().__init__(params, target_speed_mps, replan_period_s=replan_period_s, **kwargs)

    @property
    def mode(self) -> str:
        return self.last_kind

    @property
    def set_speed_mps(self) -> float:
        return self.target_speed_mps

    @property
    def speed_limit(self):
        return self.acc.speed_limit

    @speed_limit.setter
    def speed_limit(self, limit) -> None:
        self.acc.speed_limit = limit

    def cap_mps(self, measurement: Measurement) -> float:
        return self.acc.cap_mps(measurement)

    def prepare(self, measurement: Measurement, lead: LeadState | None) -> None:
        """Nothing to build: the split's table fills as it goes."""

    def plan_step(self, measurement: Measurement, lead: LeadState | None, grade_percent: float,
                  dt_s: float) -> dict:
        """One step of the follower and its command for this period as a two-sample plan."""
        command = self(measurement, lead, grade_percent, dt_s)
        return held_command_plan(self.params, measurement, lead, grade_percent, dt_s, self.replan_period_s, command)


def held_command_plan(p: HEVParams, measurement: Measurement, lead: LeadState | None, grade_percent: float,
                      dt_s: float, period: float, command: tuple[float, float]) -> dict:
    """A command held for one period as a plan of two samples (now and ``period`` later: **follow** of the module
    docstring)."""
    v, soc = float(measurement.speed_mps), float(measurement.soc)
    pe, pm = float(command[0]), float(command[1])
    a = command_acceleration_mps2(p, v, soc, pe, pm, grade_percent, dt_s)
    v1 = max(v + a * period, 0.0)
    soc_rate = float(model.soc_rate(p, float(model.battery_power_any_sign(p, v, pm))))
    t = np.array([0.0, period])
    speed = np.array([v, v1])
    engine = np.array([pe, pe])
    on = pe > ENGINE_ON_THRESHOLD_W
    engine_speed = float(model.engine_speed_radps(p, pe)) if on else 0.0
    ratios = [float(model.cvt_ratio(p, x, pe)) if on and x > 0 else 0.0 for x in speed]
    if lead is None:
        gap = np.full(2, math.nan)
    else:
        gap = np.array([lead.gap_m, lead.gap_m + (lead.speed_mps - v) * period - 0.5 * a * period ** 2])
    return {'t_s': t, 'engine_power_w': engine, 'motor_power_w': np.array([pm, pm]), 'speed_mps': speed,
            'soc': np.array([soc, soc + soc_rate * period]),
            'engine_speed_radps': np.full(2, engine_speed), 'cvt_ratio': np.array(ratios),
            'gap_m': gap}
