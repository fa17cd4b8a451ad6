"""The receding-horizon planner as a vehicle controller: :class:`HorizonController` re-plans from each measurement.

It is the :class:`~hev_cruise_planner.sim.drive.RecedingHorizonController` of
:func:`~hev_cruise_planner.sim.drive.drive` and the controller a re-planning host keeps
(:class:`~.closed_loop.ClosedLoop`): it keeps what a vehicle controller knows between re-plans (when it last
planned, the engine state it commanded and since when, the SOC to sustain, a virtual vehicle at the target)
and asks :class:`~.receding.HorizonPlanner` for each plan, warm from the last one. Pure Python, no ROS.
"""

from __future__ import annotations

import math
import time

import numpy as np

from ..errors import InvalidRequest, PlanningError
from ..sim.drive import Measurement, RecedingHorizonController
from ..sim.plant import PlantError
from ..vehicle.road import GradePreview
from .outcomes import HorizonPlan, PlanKind
from .plan import ENGINE_ON_THRESHOLD_W
from .receding import HorizonPlanner


def engine_state(engine_power_w, t0_s: float, period_s: float, t_s: float, switch_t_s: float) -> tuple[bool, float]:
    """(engine on at t_s, how long it has been in that state, s) for a vehicle that follows engine power setpoints
    sampled at ``period_s`` from ``t0_s`` (sample and hold: sample k is in force on [t_k, t_k+1); at a sample's
    time, that sample's state). A switch the setpoints schedule for now is taken as made, so that a re-plan
    then starts in the new state (the setpoints kept the minimum durations) rather than with a phase of no
    length before it. ``switch_t_s``: the last switch before these setpoints (if they have none up to t_s)."""
    on = np.asarray(engine_power_w) > ENGINE_ON_THRESHOLD_W
    k = max(min(int(math.floor((t_s - t0_s) / period_s + 1e-9)), on.size - 1), 0)
    changes = np.flatnonzero(on[1:k + 1] != on[:k])
    since = t0_s + (changes[-1] + 1) * period_s if changes.size else switch_t_s
    return bool(on[k]), t_s - since


# a re-plan that found no pulse-and-glide point in its budget keeps following the previous one if at least this
# much of it is left, s (HorizonController(keep_previous=True)); else it holds the target
MIN_KEPT_S = 2.0


class HorizonController(RecedingHorizonController):
    """:class:`HorizonPlanner` in the drive harness: re-plans from each measurement, warm from the last plan.

    It keeps what a vehicle controller knows: when it last planned, the engine state it commanded and since
    when (for the minimum on/off durations), the SOC to sustain (the first measurement's) and a virtual
    vehicle at the target that started with it (the gap closes the mean speed: s(T) = v_e T + gap).
    """

    name = 'receding_horizon'

    def __init__(self, planner: HorizonPlanner, target_speed_mps: float, setpoint_period_s: float = 0.1, *,
                 keep_previous: bool = True):
        self.planner = planner
        self.keep_previous = bool(keep_previous)
        self.kept = 0                     # re-plans that kept following the previous plan (see plan)
        self.target_speed_mps = float(target_speed_mps)
        self.setpoint_period_s = float(setpoint_period_s)
        started = time.perf_counter()
        planner.prepare(self.target_speed_mps)
        self.build_time_s = time.perf_counter() - started
        self.plans: list[HorizonPlan] = []
        self._origin = None               # (t, s) of the first measurement
        self._soc_ref = None
        self._last_t = None
        self._setpoints = None
        self._switch_t = 0.0              # when the commanded engine state last changed
        self._following_pulse_glide = False
        self._previous_last = None        # the planner's warm start when the setpoints being followed were made

    def _engine_state(self, t: float) -> tuple[bool, float]:
        """(engine on now, how long it has been in that state) from the setpoints being followed
        (:func:`engine_state`)."""
        if self._setpoints is None:
            return False, math.inf
        return engine_state(self._setpoints['engine_power_w'], self._last_t, self.setpoint_period_s, t,
                            self._switch_t)

    def checkpoint(self) -> tuple:
        """What :meth:`plan` changes in the controller and its planner (the setpoints being followed, when
        they started, the engine's last switch, the warm-start point), for :meth:`restore`."""
        return self._setpoints, self._last_t, self._switch_t, self.planner.checkpoint()

    def restore(self, checkpoint: tuple) -> None:
        """Back to a :meth:`checkpoint`: for a vehicle that keeps following the previous plan instead of the
        one just made (the next plan then starts warm from the plan being followed)."""
        self._setpoints, self._last_t, self._switch_t, planned = checkpoint
        self.planner.restore(planned)

    def plan(self, measurement: Measurement, road_ahead: GradePreview) -> dict:
        t = measurement.t_s
        if self._origin is None:
            self._origin = (t, measurement.distance_m)
            self._soc_ref = measurement.soc
        engine_on, age = self._engine_state(t)
        if self._setpoints is not None:
            self._switch_t = t - age
        minimum = self.planner.min_on_s if engine_on else self.planner.min_off_s
        gap = self._origin[1] + self.target_speed_mps * (t - self._origin[0]) - measurement.distance_m
        elapsed = None if self._last_t is None else t - self._last_t
        try:
            result = self.planner.plan(measurement.speed_mps, measurement.soc, self.target_speed_mps, road_ahead,
                                       gap, soc_reference=self._soc_ref, engine_on=engine_on,
                                       first_min_s=max(0.0, minimum - age), elapsed_s=elapsed)
        except (InvalidRequest, PlantError) as exc:
            raise PlanningError(str(exc)) from None
        self.plans.append(result)
        if self.keep_previous and result.fallback and self._following_pulse_glide:
            kept = self._previous_shifted(t)
            if kept is not None:
                # no pulse-and-glide point confirmed (the budget ran out, or IPOPT or the check refused every start):
                # the plan being followed, shifted to now, is a confirmed plan from a state a second ago, better
                # than holding (the cruise control's powers for a second and a jump back); the next re-plan
                # starts warm from it (planner.restore)
                self.planner.restore(self._previous_last)
                self.kept += 1
                return kept
        self._setpoints = result.resample(self.setpoint_period_s)
        self._last_t = t
        self._following_pulse_glide = result.kind is PlanKind.PULSE_GLIDE
        self._previous_last = self.planner.checkpoint()
        return self._setpoints

    def _previous_shifted(self, t: float) -> dict | None:
        """The setpoints being followed from ``t`` on (their samples before it dropped), or None if less than
        MIN_KEPT_S of them is left."""
        k = int(math.floor((t - self._last_t) / self.setpoint_period_s + 1e-9))
        left = self._setpoints['t_s'].size - k
        if left * self.setpoint_period_s < MIN_KEPT_S:
            return None
        out = {key: np.asarray(value)[k:] for key, value in self._setpoints.items() if key != 't_s'}
        out['t_s'] = np.arange(left) * self.setpoint_period_s
        return out
