"""``vehicle_sim``'s traffic: a lead vehicle on a drive cycle, and the ego car under the safety filter.

:class:`LeadScene` drives the lead (:class:`~..traffic.lead.LeadVehicle`) along a cycle (``hwfet``, ``udds``
or a ``time_s,speed_mps`` CSV file, :mod:`..traffic.cycles`) from ``start_s`` of the cycle, its rear bumper
``initial_gap_m`` ahead of the ego's front bumper at the start. The ego is the core's
:class:`~..traffic.following.Ego`: the stop-and-go plant (the model's plant, and below 2 m/s the force model),
and every command it is given (the plan's sample) passes the safety filter
(:class:`~..traffic.safety.SafetyFilter`) against the lead as measured now, every plant step: the car's last
word, which rests neither on the planner nor on any message arriving. Collisions are counted (the gap going
from > 0 to <= 0, after each step), with the smallest gap and the steps the filter overrode.

No ROS here: the node (:mod:`.vehicle_sim`) steps it and publishes what it measures.
"""

from __future__ import annotations

from ..traffic.cycles import STANDARD_CYCLES, read_trace_csv, standard_cycle
from ..traffic.following import Ego
from ..traffic.lead import LeadState, LeadVehicle
from ..traffic.safety import GapBand
from ..vehicle.params import HEVParams
from ..vehicle.road import GradeProfile


def load_cycle(name: str):
    """A standard cycle by name or a CSV trace by path; ValueError with one line otherwise."""
    return standard_cycle(name) if name in STANDARD_CYCLES else read_trace_csv(name)


class PlanCommand:
    """The ego's controller in vehicle_sim: ``command(dt_s)``, the plan's sample in force (or the hold before a
    plan); ``target_speed_mps`` is the set speed of the Ego's fallback law."""

    def __init__(self, command, target_speed_mps: float):
        self.command, self.target_speed_mps = command, float(target_speed_mps)
        self.name = 'plan'

    def __call__(self, measurement, lead, grade_percent, dt_s):
        return self.command(dt_s)


class LeadScene:
    """See the module docstring. ``command(dt_s) -> (engine W, motor W)`` is what the ego is asked to do."""

    def __init__(self, params: HEVParams, cycle: str, command, *, initial_speed_mps: float, soc0: float,
                 start_s: float = 0.0, initial_gap_m: float = 0.0, road: GradeProfile | None = None,
                 mass_error_percent: float = 0.0, step_s: float = 0.01):
        trace = load_cycle(cycle)
        band = GapBand()
        v0 = float(initial_speed_mps)
        try:
            gap0 = band.initial_gap_m(v0, float(initial_gap_m) or None)       # 0: the default
        except ValueError:
            raise ValueError(f'lead_initial_gap_m {initial_gap_m!r} must be at least d0 = '
                             f'{band.standstill_gap_m:g} m') from None
        start = float(start_s)
        if not trace.t_s[0] <= start < trace.t_s[-1]:
            raise ValueError(f'lead_cycle_start_s {start:g} s is outside the cycle {trace.name} '
                             f'({trace.t_s[0]:g}..{trace.t_s[-1]:g} s)')
        self.start_s = start
        self.lead = LeadVehicle(trace, position_m=gap0 - LeadVehicle(trace).position_m(start))
        self.name = trace.name
        self.ego = Ego(params, PlanCommand(command, v0), initial_speed_mps=v0, soc0=soc0, road=road,
                       mass_error_percent=mass_error_percent, band=band, step_s=step_s)
        self.elapsed_s = 0.0
        self.collisions = 0
        self.overrides = 0
        self.steps = 0
        self.min_gap_m = gap0

    @property
    def car(self):
        return self.ego.car

    def measured(self) -> LeadState:
        """What the ego's sensor reads now."""
        return self.lead.measured(self.start_s + self.elapsed_s, self.ego.state.distance_m)

    def step(self) -> tuple[float, float, float]:
        """One plant step: (engine, motor, brake) power applied, W."""
        before = self.measured()
        self.ego.step(before)
        self.elapsed_s += self.ego.step_s
        applied = self.ego.steps[-1]
        for records in (self.ego.states, self.ego.steps, self.ego.call_times_s):   # the node runs for hours
            del records[:-1]
        after = self.measured().gap_m
        self.collisions += int(before.gap_m > 0.0 >= after)
        self.min_gap_m = min(self.min_gap_m, after)
        self.overrides += int(bool(applied[4]))
        self.steps += 1
        return float(applied[0]), float(applied[1]), float(applied[2])
