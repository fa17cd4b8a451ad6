"""The node's work off the executor thread, as pure functions of their inputs: one periodic plan
(:func:`plan_job`) or one closed-loop plan (:func:`closed_loop_job`), each resampled, with every message
built and the reply written (no rcl call), and what a request gives back (:class:`Outcome`).

The kinds of failure are :class:`ErrorKind` members, each its own wire name (the reply's ``error_kind``);
the node decides on the member, never on the message text, which is for people.
"""

from __future__ import annotations

import dataclasses
import enum
import time

import numpy as np

from .. import jsonio
from ..errors import InvalidRequest, PlanningError
from ..planning.closed_loop import ClosedLoop, PlanKept, plan_summary
from ..planning.periodic import CruisePlanner
from ..planning.receding import HorizonPlanner
from ..sim.drive import Measurement
from ..vehicle.road import GradeProfile
from .wire import SEQUENCES, to_multiarray


class ErrorKind(enum.StrEnum):
    """Why a request (or a re-plan) published nothing: the reply's ``error_kind``."""

    NO_INPUT = 'no_input'                   # an input never arrived
    STALE_INPUT = 'stale_input'             # an input is older than its age limit
    INVALID_REQUEST = 'invalid_request'     # the inputs are out of range (the core's InvalidRequest)
    PLAN_KEPT = 'plan_kept'                 # closed loop: the pulse-and-glide plan being followed stays
    PLANNING_ERROR = 'planning_error'       # the core found no plan (PlanningError, time-out)
    BUSY = 'busy'                           # another solve is running
    INACTIVE = 'inactive'                   # the lifecycle node is not active
    INTERNAL = 'internal'                   # an unexpected exception (a bug)

    @property
    def is_fault(self) -> bool:
        """The planner failed (ERROR on /diagnostics, an error in the log); the other kinds are refusals."""
        return self in (ErrorKind.PLANNING_ERROR, ErrorKind.INTERNAL)


class Family(enum.StrEnum):
    """Which problem a plan solves: the reply's ``family``."""

    PERIODIC = 'periodic'            # ~/solve without re-planning: the paper's periodic problem
    CLOSED_LOOP = 'closed_loop'      # the receding-horizon plan from the measured state
    FOLLOWING = 'following'          # closed loop with a lead or a speed limit: the pulse-and-glide follower


class PlanTrigger(enum.StrEnum):
    """What asked for a closed-loop plan: the reply's ``trigger``."""

    TIMER = 'timer'
    SERVICE = 'service'


CLOCK_ZERO_WARNING = ('the node clock reads 0 (use_sim_time is true and no /clock received?): '
                      'plans are stamped stamp_ns=0')
BUSY_ERROR = 'busy: a solve is already running; call ~/solve again when it has answered'
INACTIVE_ERROR = 'inactive: the lifecycle node is not active; activate it to plan'
# Keys every ~/solve reply carries (null when there is no plan).
REPLY_KEYS = ('strategy', 'fuel_l_per_100km', 'cs_fuel_l_per_100km', 'fuel_saving_percent', 'solve_time_s')


@dataclasses.dataclass
class Outcome:
    """What a job hands back: a plan ready to publish (``error_kind`` None), or an error kind and its
    one-line reason."""

    error_kind: ErrorKind | None = None
    error: str = ''
    elapsed_s: float = 0.0
    input: str = ''                 # the input topic a refusal is about (no_input, stale_input)
    messages: dict | None = None    # sequence key -> Float64MultiArray
    info: dict | None = None        # the reply (== ~/plan_info content)
    info_json: str = ''

    @property
    def ok(self) -> bool:
        return self.error_kind is None

    @property
    def family(self) -> Family | None:
        return None if self.info is None else Family(self.info['family'])

    def mark_clock_zero(self, stamp_ns: int) -> Outcome:
        """A plan stamped 0 (use_sim_time without /clock) says so in its reply."""
        if self.ok and stamp_ns == 0:
            self.info['warning'] = 'node clock is 0 (use_sim_time without /clock): stamp_ns is 0'
            self.info_json = jsonio.dumps(self.info)
        return self


def one_line(text) -> str:
    return ' '.join(str(text).split())


def internal_error(exc: Exception) -> Outcome:
    return Outcome(ErrorKind.INTERNAL, f'internal error: {type(exc).__name__}: {one_line(exc)}')


def failure_reply(kind: ErrorKind, error: str, target, soc, elapsed_s: float) -> dict:
    """The ~/solve reply when nothing was published."""
    reply = {key: None for key in REPLY_KEYS}
    reply.update({'error': one_line(error), 'error_kind': kind, 'target_speed_mps': target, 'soc0': soc,
                  'solve_time_s': elapsed_s})
    return reply


def _messages(samples: dict, period_s: float, plan_id: int, stamp_ns: int) -> dict:
    return {key: to_multiarray(samples[key], period_s, plan_id, unit, stamp_ns)
            for key, (_topic, unit) in SEQUENCES.items()}


def plan_job(planner: CruisePlanner, target: float, soc: float, period_s: float, plan_id: int,
             stamp_ns: int, topics: dict) -> Outcome:
    """Solve, resample and build every message of one periodic plan (pure computation: no rcl call)."""
    start = time.perf_counter()
    try:
        plan = planner.solve(target, soc)
    except InvalidRequest as exc:
        return Outcome(ErrorKind.INVALID_REQUEST, str(exc), time.perf_counter() - start)
    except PlanningError as exc:
        return Outcome(ErrorKind.PLANNING_ERROR, f'{exc}; raise max_wall_time_s or max_iter, or check the vehicle '
                                                 'file; the last plan stays latched', time.perf_counter() - start)
    samples = plan.resample(period_s)
    if not all(np.all(np.isfinite(samples[key])) for key in SEQUENCES):
        return Outcome(ErrorKind.PLANNING_ERROR, 'the plan has non-finite samples; nothing published',
                       time.perf_counter() - start)
    info = plan.to_dict(include_trajectory=False)
    info.update({'family': Family.PERIODIC, 'plan_id': plan_id, 'setpoint_period_s': period_s,
                 'num_samples': int(samples['t_s'].size), 'stamp_s': stamp_ns * 1e-9, 'stamp_ns': stamp_ns,
                 'topics': topics})
    return Outcome(elapsed_s=time.perf_counter() - start, messages=_messages(samples, period_s, plan_id, stamp_ns),
                   info=info, info_json=jsonio.dumps(info))


@dataclasses.dataclass(frozen=True)
class ClosedLoopRequest:
    """What the executor thread hands to a closed-loop plan: the inputs as taken, SI units.

    ``measurement``: time (node clock, s) and odometer distance of the latest ``vehicle_speed``, that speed,
    the latest SOC. ``road``: the grade in absolute odometer distance (a received preview placed where the
    vehicle was when it arrived, or the constant ``road_grade_percent``); ``generation`` changes when the
    closed loop must start afresh (new target, planner rebuilt, clock went backwards).
    """

    planner: HorizonPlanner
    periodic: CruisePlanner
    target_speed_mps: float
    measurement: Measurement
    road: GradeProfile
    grade_source: str
    generation: int
    period_s: float
    plan_id: int
    stamp_ns: int
    topics: dict
    trigger: PlanTrigger


def closed_loop_job(loop: ClosedLoop, req: ClosedLoopRequest) -> Outcome:
    """One closed-loop plan, resampled, with every message built (pure computation: no rcl call)."""
    start = time.perf_counter()
    try:
        result, samples, built = loop.plan(req.planner, req.periodic, req.target_speed_mps, req.measurement,
                                           req.road, req.generation, req.period_s)
    except InvalidRequest as exc:
        return Outcome(ErrorKind.INVALID_REQUEST, str(exc), time.perf_counter() - start)
    except PlanningError as exc:
        return Outcome(ErrorKind.PLANNING_ERROR, f'{exc}; the last plan stays latched', time.perf_counter() - start)
    except PlanKept as exc:
        return Outcome(ErrorKind.PLAN_KEPT, str(exc), time.perf_counter() - start)
    m = req.measurement
    info = plan_summary(result, req.planner.mode, req.target_speed_mps, m.soc)
    info.update({
        'family': Family.CLOSED_LOOP, 'trigger': req.trigger, 'build_time_s': loop.build_time_s if built else 0.0,
        'measured_speed_mps': m.speed_mps, 'measured_soc': m.soc, 'odometer_m': m.distance_m,
        'grade_source': req.grade_source, 'plan_id': req.plan_id, 'setpoint_period_s': req.period_s,
        'num_samples': int(samples['t_s'].size), 'stamp_s': req.stamp_ns * 1e-9, 'stamp_ns': req.stamp_ns,
        'topics': req.topics})
    return Outcome(elapsed_s=time.perf_counter() - start,
                   messages=_messages(samples, req.period_s, req.plan_id, req.stamp_ns), info=info,
                   info_json=jsonio.dumps(info))


def plan_log_line(info: dict, target: float, soc: float) -> str:
    """One log line for a published plan."""
    if info['family'] == Family.FOLLOWING:
        lead = ('no lead' if info['lead_gap_m'] is None
                else f"lead {info['lead_gap_m']:.1f} m at {info['lead_speed_mps']:.2f} m/s")
        return (f"plan {info['plan_id']} ({info['trigger']}, following, {info['follower_mode']}): {lead}, "
                f"from {info['measured_speed_mps']:.3f} m/s for {target:.3f} m/s, SOC {soc:.3f}; "
                f"{info['solve_time_s']:.3f} s")
    if info['family'] == Family.CLOSED_LOOP:
        return (f"plan {info['plan_id']} ({info['trigger']}, closed loop, {info['plan_kind']}): "
                f"{info['corrected_fuel_l_per_100km']:.3f} l/100km corrected (hold "
                f"{info['hold_corrected_fuel_l_per_100km']:.3f}) for {target:.3f} m/s from "
                f"{info['measured_speed_mps']:.3f} m/s, SOC {soc:.3f}; solved in {info['solve_time_s']:.3f} s")
    return (f"plan {info['plan_id']}: {info['strategy']} {info['fuel_l_per_100km']:.3f} l/100km "
            f"(CS {info['cs_fuel_l_per_100km']:.3f}, saving {info['fuel_saving_percent']:.1f} %) for "
            f"{target:.3f} m/s, SOC {soc:.3f}; solved in {info['solve_time_s']:.3f} s; "
            f"{info['num_samples']} samples every {info['setpoint_period_s']:g} s")
