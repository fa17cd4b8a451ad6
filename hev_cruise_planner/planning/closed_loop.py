"""The closed loop's re-plan policy for a host that re-plans on a clock (the ROS node's worker thread).

:class:`ClosedLoop` keeps one :class:`~.controller.HorizonController` per (planner, target speed, generation,
period) and answers each re-plan with a plan to publish, or :class:`PlanKept` when the pulse-and-glide plan
being followed should stay. :func:`plan_summary` is the plan's reply (fuel per 100 km, strategy, ...). The
host only adds its own fields (stamps, topics) and publishes.
"""

from __future__ import annotations

import numpy as np

from ..errors import PlanningError
from ..kinds import Strategy
from ..sim.drive import Measurement
from ..vehicle.model import constant_speed_fuel
from ..vehicle.road import GradeProfile
from .controller import HorizonController
from .outcomes import HorizonPlan, PlanKind, Start
from .periodic import CruisePlanner
from .receding import HorizonPlanner

# what every published plan carries, sampled on the setpoint grid (the keys of Plan.resample)
SETPOINT_KEYS = ('engine_power_w', 'motor_power_w', 'speed_mps', 'soc', 'engine_speed_radps', 'cvt_ratio')


class PlanKept(Exception):
    """A re-plan found no pulse-and-glide plan in its budget, and the plan being followed still runs."""


class ClosedLoop:
    """The receding-horizon controller of a re-planning host, used from one thread.

    One :class:`~.controller.HorizonController` per (planner, target speed, generation, period): it keeps what
    a vehicle controller knows between re-plans (the engine state it commanded and since when, the SOC to
    sustain, the virtual vehicle at the target that the gap is measured to) and warm-starts each plan from
    the last one. Making one builds its NLPs (about a second per structure): :meth:`prepare`.
    """

    def __init__(self):
        self.controller: HorizonController | None = None
        self.key = None
        self.build_time_s = 0.0
        self.following: tuple[float, PlanKind] | None = None   # (end on the host's clock s, kind) of the last plan

    def prepare(self, planner: HorizonPlanner, target: float, generation: int, period_s: float) -> bool:
        """Make the controller for this key if it is not the current one; True if one was made."""
        key = (id(planner), float(target), generation, float(period_s))
        if self.key == key:
            return False
        self.controller, self.key, self.following = None, None, None
        # this host decides itself what to do with a fallback (PlanKept), from the plan's own kind
        controller = HorizonController(planner, target, period_s, keep_previous=False)
        self.controller, self.key, self.build_time_s = controller, key, controller.build_time_s
        return True

    def plan(self, planner: HorizonPlanner, periodic: CruisePlanner, target_speed_mps: float,
             measurement: Measurement, road: GradeProfile, generation: int, period_s: float):
        """(HorizonPlan, setpoints dict, built now) for one re-plan; raises InvalidRequest, PlanningError or
        :class:`PlanKept`.

        ``measurement``: time (host clock, s), odometer distance, speed and SOC; ``road``: the grade in the
        same odometer distance. A hold plan that the planner fell back to (no pulse-and-glide point confirmed
        in its budget: IPOPT or the forward simulation refused every start, or time ran out) is not handed
        out while the pulse-and-glide plan being followed still runs: switching to cruise-control powers
        would be a jump that only the computer's speed caused. The controller is put back on the plan being
        followed, and the next re-plan starts warm from it. A hold plan chosen because it is cheaper is
        handed out.
        """
        periodic.validate(target_speed_mps, measurement.soc)     # target and SOC in range
        built = self.prepare(planner, target_speed_mps, generation, period_s)
        controller, t = self.controller, measurement.t_s
        length = planner.preview_length_m(target_speed_mps) + 2.0 * planner.preview_step_m
        ahead = road.preview(measurement.distance_m, length)
        checkpoint = controller.checkpoint()
        samples = controller.plan(measurement, ahead)
        result = controller.plans[-1]
        del controller.plans[:-1]               # the controller keeps every plan of a drive; the host the last
        finite = all(key in samples and np.all(np.isfinite(samples[key])) for key in SETPOINT_KEYS)
        if (result.fallback or not finite) and self.following is not None \
                and self.following[1] is PlanKind.PULSE_GLIDE and t < self.following[0]:
            controller.restore(checkpoint)
            why = '; '.join(f'{k}: {v}' for k, v in result.rejected.items()) if finite else 'non-finite samples'
            raise PlanKept(f'no pulse-and-glide plan confirmed within {planner.budget_text} ({why}); '
                           'the plan being followed stays')
        if not finite:
            controller.restore(checkpoint)
            raise PlanningError('the plan has missing or non-finite samples; nothing published')
        self.following = (t + float(samples['t_s'][-1]), result.kind)
        return result, samples, built


def plan_summary(result: HorizonPlan, mode: str, target_speed_mps: float, measured_soc: float) -> dict:
    """The reply of one closed-loop plan: the NLP plan's own summary, or the hold plan's (cruise-control
    powers) in the same keys; plus the plan's kind and its corrected fuel and that of holding the target."""
    if result.plan is not None:
        info = result.plan.to_dict(include_trajectory=False)
    else:                                   # holding the target was cheaper: cruise-control powers
        cs_fuel = float(constant_speed_fuel(result.params, target_speed_mps)[1])
        fuel = result.hold.fuel_l / result.hold.distance_m * 1e5
        info = {'mode': mode, 'strategy': Strategy.HOLD, 'target_speed_mps': target_speed_mps,
                'target_speed_kmh': target_speed_mps * 3.6, 'soc0': measured_soc, 'horizon_s': result.horizon_s,
                'fuel_l_per_100km': fuel, 'cs_fuel_l_per_100km': cs_fuel,
                'fuel_saving_percent': (cs_fuel - fuel) / cs_fuel * 100.0, 'converged': True,
                'iterations': result.iterations, 'start': Start.HOLD}
    info.update({'plan_kind': result.kind, 'solve_time_s': result.solve_time_s,
                 'corrected_fuel_l_per_100km': result.corrected_l_per_100km,
                 'hold_corrected_fuel_l_per_100km': result.hold_corrected_l_per_100km,
                 'engine_starts': result.engine_starts})
    return info
