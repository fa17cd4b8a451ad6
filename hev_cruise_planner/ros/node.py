"""The ROS 2 planner node: topics in, solve on request, setpoint sequences out, health on /diagnostics.

A thin adapter over :class:`hev_cruise_planner.planning.periodic.CruisePlanner` (see ``docs/node.md``):

- subscribes ``target_speed`` (std_msgs/Float64, m/s) and ``soc`` (std_msgs/Float64, fraction 0..1), and
  for the closed loop ``vehicle_speed`` (std_msgs/Float64, m/s, the measured speed) and ``road_grade``
  (std_msgs/Float64MultiArray, per cent over distance ahead, :func:`hev_cruise_planner.vehicle.road.layout_label`);
- serves ``~/solve`` (std_srvs/Trigger): plans for the latest target speed and SOC; ``success`` says
  whether a new plan was published, ``message`` is one line of strict JSON (:func:`jsonio.dumps`);
- with ``replan_period_s`` > 0, re-plans on a timer (node clock) from the latest measured speed and SOC with
  the receding-horizon planner (:class:`hev_cruise_planner.planning.receding.HorizonController`) and publishes each
  plan without a service call; ``~/solve`` then makes a closed-loop plan at once;
- publishes the plan resampled every ``setpoint_period_s`` seconds from the plan's start on the six
  sequence topics of :data:`SEQUENCES` (std_msgs/Float64MultiArray, one dimension labelled by
  :func:`layout_label`, with the plan's start time ``stamp_ns``) and ``~/plan_info`` (std_msgs/String,
  JSON); all plan topics are reliable, transient local, depth 1: a late subscriber gets the latest plan;
- publishes its health on ``/diagnostics`` once per second and after every request.

Execution model: one executor thread (a SingleThreadedExecutor) runs every ROS callback; the solve runs
in one worker thread (:class:`SolveWorker`). ``~/solve`` is an async callback that hands the request to
the worker and awaits it, so inputs, parameters, diagnostics and ``busy`` refusals are served during a
solve. Only the executor thread touches rcl; the worker computes plain Python/NumPy objects.

Bad input, a busy planner or a solver failure answer ``success=false`` with a reason and publish
nothing: the last good plan stays latched.
"""

from __future__ import annotations

import array
import dataclasses
import math
import os
import queue
import signal
import sys
import threading
import time

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import Float64, Float64MultiArray, MultiArrayDimension, String
from std_srvs.srv import Trigger

from .. import jsonio
from ..errors import InvalidRequest, PlanningError
from ..planning.closed_loop import ClosedLoop, PlanKept, plan_summary
from ..planning.periodic import HORIZON_RANGE_S, NODES_PER_PHASE_RANGE, PERIODIC_HORIZON_S, CruisePlanner
from ..planning.receding import CLOSED_LOOP_HORIZON_RANGE_S as REPLAN_HORIZON_RANGE_S
from ..planning.receding import CLOSED_LOOP_HORIZON_S, LONGEST_PLAN_FRACTION, HorizonPlanner
from ..planning.receding import DEFAULT_MAX_WALL_TIME_S as CLOSED_LOOP_MAX_WALL_TIME_S
from ..planning.receding import DEFAULT_NODES as CLOSED_LOOP_NODES
from ..sim.drive import Measurement
from ..vehicle.loader import default_config_path, load_params
from ..vehicle.road import MAX_GRADE_PERCENT, GradeProfile, parse_layout_label
from .diagnostics import Health, to_array, to_status

NODE_NAME = 'hev_cruise_planner'

# Plan topics: reliable, transient local, depth 1 -> a controller that starts late still gets the plan.
PLAN_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)
# Inputs: reliable, volatile, keep the last one. Volatile matches both volatile and transient-local
# publishers; reliable does not match best-effort publishers (see docs/node.md).
INPUT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
# ~/solve: a deep history on both sides. With Fast DDS every client's response reader sees the answers to
# all clients of the service, so a shallow client history can lose its own answer when several clients
# call at once (docs/node.md, "Several clients"); clients should use SERVICE_QOS too.
SERVICE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
DIAGNOSTICS_TOPIC = '/diagnostics'
DIAGNOSTICS_PERIOD_S = 1.0
DIAGNOSTICS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.VOLATILE)

# Published sequences: plan key (Plan.resample) -> (topic, unit).
SEQUENCES = {
    'engine_power_w': ('engine_power_setpoints', 'W'),
    'motor_power_w': ('motor_power_setpoints', 'W'),
    'speed_mps': ('speed_setpoints', 'm/s'),
    'soc': ('soc_setpoints', '1'),
    'engine_speed_radps': ('engine_speed_setpoints', 'rad/s'),
    'cvt_ratio': ('cvt_ratio_setpoints', '1'),
}
PLAN_INFO_TOPIC = '~/plan_info'
SOLVE_SERVICE = '~/solve'
LAYOUT_NAME = 'time'
MAX_SAMPLES = 200_000        # horizon_s / setpoint_period_s + 1 may not exceed this (1.6 MB per message)
BUSY_ERROR = 'busy: a solve is already running; call ~/solve again when it has answered'
INACTIVE_ERROR = 'inactive: the lifecycle node is not active; activate it to plan'
WARN_THROTTLE_S = 5.0        # bad-input warnings are logged at most this often

# Parameters that change the CruisePlanner (rebuilt when one of them changes).
PLANNER_PARAMETERS = ('mode', 'vehicle_config', 'horizon_s', 'nodes_per_phase', 'max_iter', 'max_wall_time_s')
# Parameters that change the closed-loop HorizonPlanner (rebuilt, and the closed loop restarted, when one changes).
HORIZON_PARAMETERS = ('mode', 'vehicle_config', 'replan_horizon_s', 'replan_nodes_per_phase', 'max_iter',
                      'max_wall_time_s', 'replan_period_s')
REPLAN_BUDGET_FRACTION = 0.8               # a re-plan's wall-time budget: this share of the period, <= max_wall_time_s
# Keys every ~/solve reply carries (null when there is no plan).
REPLY_KEYS = ('strategy', 'fuel_l_per_100km', 'cs_fuel_l_per_100km', 'fuel_saving_percent', 'solve_time_s')


class ConfigError(ValueError):
    """Parameters that do not make a working planner (bad mode, vehicle file, grid size...)."""


# --- layout convention ---------------------------------------------------------------------------------

def layout_label(period_s: float, plan_id: int, unit: str, stamp_ns: int = 0) -> str:
    """Label of the one dimension of a setpoint array:
    ``time;period_s=0.1;t0_s=0.0;stamp_ns=1700000000000000000;plan_id=3;unit=W``.

    Sample ``k`` (``0 <= k < size``) is the value at ``t0_s + k * period_s`` seconds after the plan's
    start, which is ``stamp_ns`` nanoseconds on the node's clock (ROS time: wall time, or ``/clock`` with
    ``use_sim_time``). ``plan_id`` is the same on every sequence and on ``~/plan_info`` of one plan.
    """
    return (f'{LAYOUT_NAME};period_s={float(period_s)!r};t0_s=0.0;stamp_ns={int(stamp_ns)};'
            f'plan_id={int(plan_id)};unit={unit}')


def parse_layout(msg: Float64MultiArray) -> dict:
    """Inverse of :func:`layout_label` for a received array: period_s, t0_s, stamp_ns, plan_id, unit, size,
    stride, values."""
    if len(msg.layout.dim) != 1:
        raise ValueError(f'expected one dimension, got {len(msg.layout.dim)}')
    dim = msg.layout.dim[0]
    name, *items = dim.label.split(';')
    if name != LAYOUT_NAME:
        raise ValueError(f'dimension label {dim.label!r} does not start with {LAYOUT_NAME!r}')
    fields = dict(item.split('=', 1) for item in items)
    values = np.asarray(msg.data, dtype=float)[msg.layout.data_offset:]
    if values.size != dim.size:
        raise ValueError(f'dimension size {dim.size} but {values.size} values')
    return {'period_s': float(fields['period_s']), 't0_s': float(fields.get('t0_s', 0.0)),
            'stamp_ns': int(fields.get('stamp_ns', 0)), 'plan_id': int(fields['plan_id']),
            'unit': fields.get('unit', ''), 'size': int(dim.size), 'stride': int(dim.stride), 'values': values}


def to_multiarray(values: np.ndarray, period_s: float, plan_id: int, unit: str,
                  stamp_ns: int = 0) -> Float64MultiArray:
    msg = Float64MultiArray()
    values = np.ascontiguousarray(values, dtype=np.float64)
    n = int(values.size)
    msg.layout.dim = [MultiArrayDimension(label=layout_label(period_s, plan_id, unit, stamp_ns), size=n, stride=n)]
    msg.layout.data_offset = 0
    msg.data = array.array('d', values.tobytes())
    return msg


# --- parameters ---------------------------------------------------------------------------------------

def _descriptor(description: str, *, float_range=None, int_range=None, choices: str = '') -> ParameterDescriptor:
    d = ParameterDescriptor(description=description, additional_constraints=choices)
    if float_range is not None:
        d.floating_point_range = [FloatingPointRange(from_value=float(float_range[0]),
                                                     to_value=float(float_range[1]), step=0.0)]
    if int_range is not None:
        d.integer_range = [IntegerRange(from_value=int(int_range[0]), to_value=int(int_range[1]), step=1)]
    return d


# name -> (default, descriptor). config/planner.yaml repeats these defaults.
PARAMETERS = {
    'mode': ('free', _descriptor(
        "Cruise mode: 'free' (mean speed = target, speed may pulse: Speed-PnG) or 'fixed' (speed held at "
        'the target, the battery pulses: SOC-PnG).', choices="one of: free, fixed")),
    'horizon_s': (0.0, _descriptor(
        'Plan length t_f, s. 0 = the mode default (20 s free, 100 s fixed).', float_range=(0.0, HORIZON_RANGE_S[1]),
        choices=f'0 or {HORIZON_RANGE_S[0]:g}..{HORIZON_RANGE_S[1]:g} s')),
    'nodes_per_phase': (15, _descriptor(
        'LGL collocation points per phase (two phases, pulse and glide).', int_range=NODES_PER_PHASE_RANGE)),
    'setpoint_period_s': (0.1, _descriptor(
        'Sample period of the published setpoint sequences, s (also in each array\'s dimension label).',
        float_range=(0.001, 10.0), choices=f'horizon / period + 1 <= {MAX_SAMPLES} samples')),
    'vehicle_config': ('', _descriptor(
        'Path of the vehicle parameter file (YAML, see config/vehicle.yaml). Empty = the bundled file.',
        choices='a file that hev_cruise_planner.vehicle.loader.load_params accepts')),
    'max_iter': (3000, _descriptor('IPOPT iteration limit per start.', int_range=(1, 100000))),
    'max_wall_time_s': (30.0, _descriptor(
        'Wall-clock budget of one solve, s; a solve that exceeds it fails (success=false).',
        float_range=(0.001, 3600.0))),
    'max_input_age_s': (5.0, _descriptor(
        'Inputs older than this (s, steady clock) are refused as stale_input, and /diagnostics reports '
        'ERROR when no valid input arrived for this long. 0 = off.', float_range=(0.0, 3600.0))),
    'replan_period_s': (0.0, _descriptor(
        'Closed loop: re-plan every this many seconds of node time (ROS time, use_sim_time honoured) from the '
        'latest vehicle_speed and soc with the receding-horizon planner and publish each plan; ~/solve then '
        'makes a closed-loop plan at once. 0 = off: plan only on ~/solve, the periodic problem.',
        float_range=(0.0, 3600.0))),
    'replan_horizon_s': (CLOSED_LOOP_HORIZON_S, _descriptor(
        'Closed loop: nominal plan horizon, s (the plan holds round(horizon / period) pulse-glide cycles of '
        'the periodic orbit after the current phase; free mode lets it run 0.5..2 x this).',
        float_range=REPLAN_HORIZON_RANGE_S)),
    'replan_nodes_per_phase': (CLOSED_LOOP_NODES, _descriptor(
        'Closed loop: LGL collocation points per phase.', int_range=NODES_PER_PHASE_RANGE)),
    'road_grade_percent': (0.0, _descriptor(
        'Closed loop: constant road grade, per cent (positive uphill), used while no fresh road_grade '
        'preview is at hand (a preview wins while it is younger than max_input_age_s).',
        float_range=(-MAX_GRADE_PERCENT, MAX_GRADE_PERCENT))),
}


def horizon_of(cfg: dict) -> float:
    return float(cfg['horizon_s']) or PERIODIC_HORIZON_S[cfg['mode']]


def check_config(cfg: dict) -> None:
    """The checks that need no planner: mode, horizon range, sample count. :class:`ConfigError` if bad."""
    if cfg['mode'] not in PERIODIC_HORIZON_S:
        raise ConfigError(f"mode must be 'free' or 'fixed', got {cfg['mode']!r}")
    horizon = horizon_of(cfg)
    if not HORIZON_RANGE_S[0] <= horizon <= HORIZON_RANGE_S[1]:
        raise ConfigError(f'horizon_s must be 0 (the mode default) or in [{HORIZON_RANGE_S[0]:g}, '
                          f'{HORIZON_RANGE_S[1]:g}] s, got {horizon:g}')
    period = float(cfg['setpoint_period_s'])
    samples = math.floor(horizon / period + 1e-9) + 1
    if samples > MAX_SAMPLES:
        raise ConfigError(f'horizon {horizon:g} s / setpoint_period_s {period:g} s gives {samples} samples, '
                          f'more than {MAX_SAMPLES}; raise setpoint_period_s or shorten horizon_s')
    if float(cfg['replan_period_s']) > 0:
        longest = LONGEST_PLAN_FRACTION * float(cfg['replan_horizon_s'])     # a free-mode plan's longest
        samples = math.floor(longest / period + 1e-9) + 1
        if samples > MAX_SAMPLES:
            raise ConfigError(f'closed-loop plans up to {longest:g} s / setpoint_period_s {period:g} s give {samples} '
                              f'samples, more than {MAX_SAMPLES}; raise setpoint_period_s or shorten replan_horizon_s')


def _load_vehicle(cfg: dict):
    path = cfg['vehicle_config']
    try:
        return load_params(path or default_config_path())
    except (OSError, ValueError) as exc:
        raise ConfigError(f"vehicle_config {path or '(bundled)'!r} cannot be loaded: {exc}") from None


def replan_budget_s(cfg: dict) -> float:
    """Wall-time budget of one closed-loop plan, s: REPLAN_BUDGET_FRACTION of the re-plan period (the
    horizon planner's own 0.8 s when re-planning is off), at most max_wall_time_s. On time: when the budget
    runs out the planner returns its hold plan, so a re-plan always gives setpoints."""
    period = float(cfg['replan_period_s'])
    share = REPLAN_BUDGET_FRACTION * period if period > 0 else CLOSED_LOOP_MAX_WALL_TIME_S
    return min(float(cfg['max_wall_time_s']), share)


def build_horizon_planner(cfg: dict) -> HorizonPlanner:
    """The closed-loop HorizonPlanner from node parameter values (cheap: its NLPs are built per target
    speed by :class:`ClosedLoop`); :class:`ConfigError` with a reason if they do not work."""
    check_config(cfg)
    vehicle = _load_vehicle(cfg)
    try:
        return HorizonPlanner(vehicle, cfg['mode'], float(cfg['replan_horizon_s']),
                              nodes_per_phase=int(cfg['replan_nodes_per_phase']), max_iter=int(cfg['max_iter']),
                              max_wall_time_s=replan_budget_s(cfg))
    except InvalidRequest as exc:
        raise ConfigError(str(exc)) from None


def build_planner(cfg: dict) -> CruisePlanner:
    """A CruisePlanner from node parameter values; :class:`ConfigError` with a reason if they do not work."""
    check_config(cfg)
    vehicle = _load_vehicle(cfg)
    try:
        return CruisePlanner(vehicle, mode=cfg['mode'], horizon_s=float(cfg['horizon_s']) or None,
                             nodes_per_phase=int(cfg['nodes_per_phase']), max_iter=int(cfg['max_iter']),
                             max_wall_time_s=float(cfg['max_wall_time_s']))
    except InvalidRequest as exc:
        raise ConfigError(str(exc)) from None


BUILD_TIMEOUT_S = 30.0       # a planner that takes longer to build is rejected (normal: 0.2-1 s)


def guarded_build(factory, cfg: dict, timeout_s: float = BUILD_TIMEOUT_S) -> CruisePlanner:
    """``factory(cfg)`` with every failure as :class:`ConfigError`: no parameter value may kill the node.

    ``build_planner`` raises ConfigError for everything it knows; anything else is a vehicle file or value
    the core did not foresee, reported with its type so it can be fixed. A build that takes more than
    ``timeout_s`` (the seed solves of a degenerate vehicle can run for minutes) is rejected too; its thread
    is left to finish in the background and its result is dropped.
    """
    result = {}

    def build():
        try:
            result['planner'] = factory(cfg)
        except Exception as exc:  # noqa: BLE001 - last-resort guard, see docstring
            result['error'] = exc

    thread = threading.Thread(target=build, name='hev_cruise_planner_build', daemon=True)
    thread.start()
    thread.join(timeout_s)
    if thread.is_alive():
        raise ConfigError(f'building the planner took more than {timeout_s:g} s (a vehicle file that makes no '
                          'physical sense?); the configuration is unchanged')
    exc = result.get('error')
    if isinstance(exc, ConfigError):
        raise exc
    if exc is not None:
        raise ConfigError(f'these parameters do not make a working planner ({type(exc).__name__}: '
                          f'{" ".join(str(exc).split())})') from None
    return result['planner']


# --- the solve, off the executor thread ----------------------------------------------------------------

@dataclasses.dataclass
class Outcome:
    """What the worker hands back: a plan ready to publish, or an error kind and its one-line reason."""
    kind: str                       # 'plan' or an error_kind
    error: str = ''
    elapsed_s: float = 0.0
    messages: dict | None = None    # sequence key -> Float64MultiArray
    info: dict | None = None        # the reply (== ~/plan_info content)
    info_json: str = ''


def plan_job(planner: CruisePlanner, target: float, soc: float, period_s: float, plan_id: int,
             stamp_ns: int, topics: dict) -> Outcome:
    """Solve, resample and build every message of one plan (pure computation: no rcl call)."""
    start = time.perf_counter()
    try:
        plan = planner.solve(target, soc)
    except InvalidRequest as exc:
        return Outcome('invalid_request', str(exc), time.perf_counter() - start)
    except PlanningError as exc:
        return Outcome('planning_error', f'{exc}; raise max_wall_time_s or max_iter, or check the vehicle file; '
                                         'the last plan stays latched', time.perf_counter() - start)
    samples = plan.resample(period_s)
    if not all(np.all(np.isfinite(samples[key])) for key in SEQUENCES):
        return Outcome('planning_error', 'the plan has non-finite samples; nothing published',
                       time.perf_counter() - start)
    messages = {key: to_multiarray(samples[key], period_s, plan_id, unit, stamp_ns)
                for key, (_topic, unit) in SEQUENCES.items()}
    info = plan.to_dict(include_trajectory=False)
    info.update({'family': 'periodic', 'plan_id': plan_id, 'setpoint_period_s': period_s,
                 'num_samples': int(samples['t_s'].size), 'stamp_s': stamp_ns * 1e-9, 'stamp_ns': stamp_ns,
                 'topics': topics})
    return Outcome('plan', elapsed_s=time.perf_counter() - start, messages=messages, info=info,
                   info_json=jsonio.dumps(info))


# --- the closed loop (worker thread) -------------------------------------------------------------------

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
    trigger: str                     # 'timer' or 'service'


def closed_loop_job(loop: ClosedLoop, req: ClosedLoopRequest) -> Outcome:
    """One closed-loop plan, resampled, with every message built (pure computation: no rcl call)."""
    start = time.perf_counter()
    try:
        result, samples, built = loop.plan(req.planner, req.periodic, req.target_speed_mps, req.measurement,
                                           req.road, req.generation, req.period_s)
    except InvalidRequest as exc:
        return Outcome('invalid_request', str(exc), time.perf_counter() - start)
    except PlanningError as exc:
        return Outcome('planning_error', f'{exc}; the last plan stays latched', time.perf_counter() - start)
    except PlanKept as exc:
        return Outcome('plan_kept', str(exc), time.perf_counter() - start)
    m = req.measurement
    messages = {key: to_multiarray(samples[key], req.period_s, req.plan_id, unit, req.stamp_ns)
                for key, (_topic, unit) in SEQUENCES.items()}
    info = plan_summary(result, req.planner.mode, req.target_speed_mps, m.soc)
    info.update({
        'family': 'closed_loop', 'trigger': req.trigger, 'build_time_s': loop.build_time_s if built else 0.0,
        'measured_speed_mps': m.speed_mps, 'measured_soc': m.soc, 'odometer_m': m.distance_m,
        'grade_source': req.grade_source, 'plan_id': req.plan_id, 'setpoint_period_s': req.period_s,
        'num_samples': int(samples['t_s'].size), 'stamp_s': req.stamp_ns * 1e-9, 'stamp_ns': req.stamp_ns,
        'topics': req.topics})
    return Outcome('plan', elapsed_s=time.perf_counter() - start, messages=messages, info=info,
                   info_json=jsonio.dumps(info))


JOB_POLL_S = 0.01      # an executor callback awaiting a worker job sleeps this long at most between checks, s


class PendingJob:
    """A job submitted to :class:`SolveWorker`, awaited by an executor callback (``await worker.submit(job)``).

    rclpy's executor (Jazzy) resumes every coroutine that awaits an unfinished future at each turn of its
    loop, and with such a task pending the loop does not block: in the node it turned 10,000 times a second,
    spent a whole core and took the GIL from the worker (a closed-loop build of 1.2 s took 4-9 s in the node, a
    re-plan 170-180 ms instead of a few). Each time the executor resumes this one, it first waits up to
    JOB_POLL_S for the job to finish, with the GIL released, so the executor thread sleeps while the worker
    runs; the other callbacks are served between these waits, at most JOB_POLL_S late."""

    def __init__(self):
        self._outcome = None
        self._finished = threading.Event()

    def finish(self, outcome) -> None:
        self._outcome = outcome
        self._finished.set()

    def __await__(self):
        while not self._finished.wait(JOB_POLL_S):
            yield
        return self._outcome


class SolveWorker:
    """One thread that runs jobs in order; ``submit`` returns a :class:`PendingJob`, finished by the thread,
    which then calls ``wake`` (a guard-condition trigger) so the executor resumes the awaiting callback."""

    def __init__(self, wake):
        self._wake = wake
        self._jobs: queue.SimpleQueue = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._run, name='hev_cruise_planner_solver', daemon=True)
        self._thread.start()

    def submit(self, job) -> PendingJob:
        pending = PendingJob()
        self._jobs.put((job, pending))
        return pending

    def _run(self) -> None:
        while True:
            item = self._jobs.get()
            if item is None:
                return
            job, pending = item
            try:
                outcome = job()
            except Exception as exc:  # noqa: BLE001 - a bug in a solve must not end the worker
                outcome = Outcome('internal', f'internal error: {type(exc).__name__}: {" ".join(str(exc).split())}')
            pending.finish(outcome)
            try:
                self._wake()
            except Exception:  # noqa: BLE001 - the node is being destroyed: nobody waits for the answer
                pass

    def stop(self, timeout_s: float = 1.0) -> None:
        self._jobs.put(None)
        self._thread.join(timeout=timeout_s)


# --- the node ------------------------------------------------------------------------------------------

INPUT_PERIOD_DURING_SOLVE_S = 0.1   # during a solve each input topic is taken at most this often


class InputGroup(ReentrantCallbackGroup):
    """The input subscriptions' group: while a solve runs, each input is taken at most every
    INPUT_PERIOD_DURING_SOLVE_S (the executor leaves it out of the wait set in between, and the depth-1
    reader keeps only the latest sample), so a flood of messages cannot starve the solver of the GIL.
    Between solves every message is taken at once. The latest value always wins."""

    def __init__(self, solving):
        super().__init__()
        self._solving = solving
        self._last: dict[int, float] = {}

    def can_execute(self, entity) -> bool:
        return (not self._solving() or
                time.monotonic() - self._last.get(id(entity), -math.inf) >= INPUT_PERIOD_DURING_SOLVE_S)

    def beginning_execution(self, entity) -> bool:
        self._last[id(entity)] = time.monotonic()
        return super().beginning_execution(entity)


class PlannerInterfaceMixin:
    """Everything the plain and the lifecycle node share: parameters, inputs, ~/solve, publishing, health.

    The host class is an rclpy Node; it calls :meth:`_init_interface` in its constructor, then
    :meth:`_open` (build the planner, create the ROS entities) and :meth:`_close` (release them).
    """

    def _init_interface(self, planner_factory=None, horizon_factory=None) -> None:
        self._planner_factory = planner_factory or build_planner
        self._horizon_factory = horizon_factory or build_horizon_planner
        for name, (default, descriptor) in PARAMETERS.items():
            self.declare_parameter(name, default, descriptor)
        self._cfg = {name: self.get_parameter(name).value for name in PARAMETERS}
        self._planner: CruisePlanner | None = None
        self._pending_planner: CruisePlanner | None = None
        self._horizon: HorizonPlanner | None = None
        self._pending_horizon: HorizonPlanner | None = None
        # closed loop: the latest measured speed (node clock at arrival, ns), the odometer (integral of the
        # measured speed over the node clock, m), the latest road_grade preview (a profile in odometer
        # distance), the controller (worker thread only) and its generation
        self._speed_mps: float | None = None
        self._speed_at = None
        self._speed_stamp_ns: int | None = None
        self._odometer_m = 0.0
        self._grade: GradeProfile | None = None
        self._grade_at = None
        self._loop = ClosedLoop()
        self._generation = 0
        self._prepared = None              # (planner id, target, generation) the last preparation was for
        self._replan_timer = None
        self._state_lock = threading.Lock()   # latest inputs and configuration (read by tests from outside)
        self._target_speed_mps: float | None = None
        self._soc: float | None = None
        self._target_at = self._soc_at = None  # time.monotonic() at arrival
        self.inputs_taken = 0                  # input messages taken (both topics), for tests and health
        self._plan_id = 0
        self._solving = False
        self._active = True
        self._warned_at: dict[str, float] = {}
        self._worker: SolveWorker | None = None
        self.health = Health(self._cfg['mode'])
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)

    # --- lifetime ------------------------------------------------------------------------------------

    def _open(self) -> None:
        """Build the planner (ConfigError if the parameters do not work) and create the ROS entities."""
        self._planner = guarded_build(self._planner_factory, dict(self._cfg))
        self._horizon = guarded_build(self._horizon_factory, dict(self._cfg))
        self.health = Health(self._cfg['mode'])
        self.health.replan_period_s = float(self._cfg['replan_period_s'])
        # One executor thread runs everything; the group is reentrant so that the ~/solve callback awaiting
        # the worker does not lock out the inputs, the wake-up, the timer or a second (busy) request, as a
        # mutually exclusive group would for the whole solve.
        group = ReentrantCallbackGroup()
        self._wake = self.create_guard_condition(lambda: None, callback_group=group)
        self._worker = SolveWorker(self._wake.trigger)
        inputs = InputGroup(lambda: self._solving)
        self._subs = [self.create_subscription(Float64, 'target_speed', self._on_target_speed, INPUT_QOS,
                                               callback_group=inputs),
                      self.create_subscription(Float64, 'soc', self._on_soc, INPUT_QOS, callback_group=inputs),
                      self.create_subscription(Float64, 'vehicle_speed', self._on_vehicle_speed, INPUT_QOS,
                                               callback_group=inputs),
                      self.create_subscription(Float64MultiArray, 'road_grade', self._on_road_grade, INPUT_QOS,
                                               callback_group=inputs)]
        self._publishers_by_key = {key: self.create_publisher(Float64MultiArray, topic, PLAN_QOS)
                                   for key, (topic, _unit) in SEQUENCES.items()}
        self._info_pub = self.create_publisher(String, PLAN_INFO_TOPIC, PLAN_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, DIAGNOSTICS_QOS)
        self._service = self.create_service(Trigger, SOLVE_SERVICE, self._on_solve, qos_profile=SERVICE_QOS,
                                            callback_group=group)
        # Steady clock: health keeps being reported when use_sim_time is on and /clock is silent.
        self._diag_timer = self.create_timer(DIAGNOSTICS_PERIOD_S, self.publish_diagnostics, callback_group=group,
                                             clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._topics = {key: self.resolve_topic_name(topic) for key, (topic, _unit) in SEQUENCES.items()}
        self._diag_name = f'{NODE_NAME}: {self.get_fully_qualified_name()}'
        self._group = group
        self._set_replan_timer()

    def _set_replan_timer(self) -> None:
        """(Re)create the re-plan timer for replan_period_s (node clock: /clock with use_sim_time); none if 0."""
        if self._replan_timer is not None:
            self.destroy_timer(self._replan_timer)
            self._replan_timer = None
        period = float(self._cfg['replan_period_s'])
        if period > 0:
            self._replan_timer = self.create_timer(period, self._on_replan_tick, callback_group=self._group)

    def _close(self) -> None:
        if self._worker is not None:
            self._worker.stop(timeout_s=0.0 if self._solving else 1.0)
            self._worker = None
        if self._planner is None:
            return
        for sub in self._subs:
            self.destroy_subscription(sub)
        for pub in (*self._publishers_by_key.values(), self._info_pub, self._diag_pub):
            self.destroy_publisher(pub)
        self.destroy_service(self._service)
        self.destroy_timer(self._diag_timer)
        if self._replan_timer is not None:
            self.destroy_timer(self._replan_timer)
            self._replan_timer = None
        self.destroy_guard_condition(self._wake)
        self._planner = self._horizon = None
        self._loop = ClosedLoop()
        self._prepared = None

    @property
    def latest_inputs(self) -> tuple[float | None, float | None]:
        """(target speed m/s, SOC) as last received, None if nothing yet; may be invalid values."""
        with self._state_lock:
            return self._target_speed_mps, self._soc

    @property
    def latest_measurement(self) -> tuple[float | None, float]:
        """(measured speed m/s as last accepted, None if nothing yet; odometer m)."""
        with self._state_lock:
            return self._speed_mps, self._odometer_m

    @property
    def replanning(self) -> bool:
        """True when replan_period_s > 0 (closed loop)."""
        return float(self._cfg['replan_period_s']) > 0

    @property
    def solving(self) -> bool:
        """True while a solve runs (a ~/solve request now is refused as busy)."""
        return self._solving

    @property
    def planner(self) -> CruisePlanner | None:
        return self._planner

    # --- inputs: cheap, so that a flood of messages costs the solver little --------------------------

    def _warn_throttled(self, key: str, text: str) -> None:
        now = time.monotonic()
        if now - self._warned_at.get(key, -math.inf) >= WARN_THROTTLE_S:
            self._warned_at[key] = now
            self.get_logger().warning(text)

    def _inputs_valid(self, planner: CruisePlanner) -> tuple[bool, bool]:
        v, s = self._target_speed_mps, self._soc
        b = planner.params.battery
        return (v is not None and planner.min_target_speed_mps <= v <= planner.max_target_speed_mps,
                s is not None and b.soc_min <= s <= b.soc_max)     # NaN compares False

    def _note_valid_input(self) -> None:
        """A valid input set is complete: target speed and SOC, and in the closed loop a measured speed."""
        if not self.replanning or self._speed_mps is not None:
            self.health.valid_input()

    def _on_target_speed(self, msg: Float64) -> None:
        # The latest value is kept even if it is bad: planning for an older target than the one asked for
        # would be wrong. The next solve then fails with the reason (warned here already).
        with self._state_lock:
            self._target_speed_mps = msg.data
            self._target_at = time.monotonic()
            self.inputs_taken += 1
        planner = self._planner
        v_ok, s_ok = self._inputs_valid(planner)
        if not v_ok:
            self._warn_throttled('target_speed', (
                f'target_speed {msg.data} m/s is outside [{planner.min_target_speed_mps:.3f}, '
                f'{planner.max_target_speed_mps:.3f}] m/s; solves fail until a valid one arrives'))
            return
        if s_ok:
            self._note_valid_input()
        self._maybe_prepare()

    def _on_soc(self, msg: Float64) -> None:
        with self._state_lock:
            self._soc = msg.data
            self._soc_at = time.monotonic()
            self.inputs_taken += 1
        planner = self._planner
        v_ok, s_ok = self._inputs_valid(planner)
        if not s_ok:
            b = planner.params.battery
            self._warn_throttled('soc', f'soc {msg.data} is outside [{b.soc_min}, {b.soc_max}] (a fraction, not %); '
                                        'solves fail until a valid one arrives')
        elif v_ok:
            self._note_valid_input()

    def _on_vehicle_speed(self, msg: Float64) -> None:
        """The measured speed: a bad value is refused (warned, nothing changes); a good one also advances the
        odometer (trapezoidal integral of the measured speed over the node clock)."""
        v = msg.data
        p = self._planner.params
        if not (math.isfinite(v) and p.vehicle.min_speed < v <= p.max_speed):
            self._warn_throttled('vehicle_speed', f'vehicle_speed {v} m/s refused: outside ({p.vehicle.min_speed:g}, '
                                                  f'{p.max_speed:.3f}] m/s, the vehicle\'s range; the last '
                                                  'measured speed stays')
            return
        now_ns = self.get_clock().now().nanoseconds
        with self._state_lock:
            if self._speed_stamp_ns is not None:
                if now_ns < self._speed_stamp_ns:    # the clock went backwards (a simulation restarted)
                    self._odometer_m = 0.0
                    self._generation += 1
                    self._grade = None
                else:
                    self._odometer_m += 0.5 * (v + self._speed_mps) * (now_ns - self._speed_stamp_ns) * 1e-9
            self._speed_mps, self._speed_stamp_ns, self._speed_at = v, now_ns, time.monotonic()
            self.inputs_taken += 1
        if all(self._inputs_valid(self._planner)):
            self.health.valid_input()

    def _on_road_grade(self, msg: Float64MultiArray) -> None:
        """A grade preview ahead of the vehicle (per cent, road.layout_label); kept as a profile in odometer
        distance, placed where the vehicle is now. A bad array is refused (warned) and changes nothing."""
        try:
            if len(msg.layout.dim) != 1:
                raise ValueError(f'expected one dimension, got {len(msg.layout.dim)}')
            dim = msg.layout.dim[0]
            values = np.asarray(msg.data, dtype=float)[msg.layout.data_offset:]
            if values.size != dim.size:
                raise ValueError(f'dimension size {dim.size} but {values.size} values')
            if values.size < 2:
                raise ValueError(f'need at least two samples, got {values.size}')
            preview = parse_layout_label(dim.label, values)
            with self._state_lock:
                origin = self._odometer_m
            profile = preview.to_profile(origin)
        except ValueError as exc:
            self._warn_throttled('road_grade', f'road_grade refused, the grade in use is unchanged: '
                                               f'{" ".join(str(exc).split())}')
            return
        with self._state_lock:
            self._grade, self._grade_at = profile, time.monotonic()
            self.inputs_taken += 1

    # --- parameters ----------------------------------------------------------------------------------

    def _validate_parameters(self, parameters) -> SetParametersResult:
        """On-set: types and ranges were checked by rclpy from the descriptors; check the rest by building
        the planners the new values would give (only the cheap checks while no planner is configured).
        Applied in :meth:`_apply_parameters`. Never raises: any failure is a rejected change."""
        names = ', '.join(p.name for p in parameters)
        try:
            cfg = dict(self._cfg)
            for p in parameters:
                if p.name in cfg:
                    cfg[p.name] = p.value
            self._pending_planner = self._pending_horizon = None
            changed = {p.name for p in parameters}
            check_config(cfg)
            if self._planner is not None:
                if changed & set(PLANNER_PARAMETERS):
                    self._pending_planner = guarded_build(self._planner_factory, cfg)
                if changed & set(HORIZON_PARAMETERS):
                    self._pending_horizon = guarded_build(self._horizon_factory, cfg)
        except Exception as exc:  # noqa: BLE001 - ConfigError, or a value the checks did not foresee
            self._pending_planner = self._pending_horizon = None
            reason = str(exc) if isinstance(exc, ConfigError) else f'{type(exc).__name__}: {exc}'
            self.get_logger().warning(f'rejected parameter change ({names}): {reason}')
            return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def _apply_parameters(self, parameters) -> None:
        old_period = float(self._cfg['replan_period_s'])
        with self._state_lock:
            for p in parameters:
                if p.name in self._cfg:
                    self._cfg[p.name] = p.value
            if self._pending_planner is not None:
                self._planner = self._pending_planner
                self._pending_planner = None
            if self._pending_horizon is not None:
                self._horizon = self._pending_horizon      # a new planner: the closed loop starts afresh
                self._pending_horizon = None
                self._generation += 1
        self.health.mode = self._cfg['mode']
        self.health.replan_period_s = float(self._cfg['replan_period_s'])
        if self._planner is not None and float(self._cfg['replan_period_s']) != old_period:
            self._set_replan_timer()
        changes = ', '.join(f'{p.name}={p.value!r}' for p in parameters)
        self.get_logger().info(f'parameters set: {changes}; they take effect for the next solve')
        self._maybe_prepare()

    # --- closed loop: preparation and the re-plan timer -------------------------------------------

    def _maybe_prepare(self) -> None:
        """In the closed loop, build the controller for a new valid target speed in the worker (its NLPs
        take about a second each) so that the first re-plan does not pay for it. Skipped while a solve
        runs (the next plan then builds it)."""
        if not (self.replanning and self._active and self._planner is not None) or self._solving:
            return
        with self._state_lock:
            target, horizon, generation = self._target_speed_mps, self._horizon, self._generation
            period = float(self._cfg['setpoint_period_s'])
        if not self._inputs_valid(self._planner)[0]:
            return
        key = (id(horizon), float(target), generation, period)
        if key == self._prepared or self.executor is None:
            return
        self._prepared = key
        self.executor.create_task(self._prepare, horizon, float(target), generation, period)

    async def _prepare(self, horizon, target, generation, period) -> None:
        if self._solving:
            self._prepared = None
            return
        self._solving = True
        try:
            started = time.perf_counter()
            outcome = await self._worker.submit(lambda: self._loop.prepare(horizon, target, generation, period))
        finally:
            self._solving = False
        if isinstance(outcome, Outcome):          # the worker's report of an exception
            self._prepared = None
            self.get_logger().error(f'closed loop: preparing for {target:.3f} m/s failed: {outcome.error}')
            return
        self.health.closed_loop_target_mps = target
        self.get_logger().info(f'closed loop ready for {target:.3f} m/s ({time.perf_counter() - started:.2f} s)')

    async def _on_replan_tick(self) -> None:
        """Timer: a closed-loop plan from the latest measurement, published without a request. A tick while
        a solve (or a preparation) runs is skipped and counted, not queued."""
        if not self._active:
            return
        if self._solving:
            self.health.replan_ticks_skipped += 1
            return
        self._solving = True
        try:
            outcome, target, soc = await self._solve_closed_loop('timer')
        finally:
            self._solving = False
        self._conclude(outcome, target, soc, request=False)

    # --- solve ---------------------------------------------------------------------------------------

    async def _on_solve(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        if not self._active:
            return self._refuse(response, 'inactive', INACTIVE_ERROR)
        if self._solving:
            return self._refuse(response, 'busy', BUSY_ERROR)
        self._solving = True
        try:
            if self.replanning:
                outcome, target, soc = await self._solve_closed_loop('service')
            else:
                outcome, target, soc = await self._solve()
        finally:
            self._solving = False
        response.success, response.message = self._conclude(outcome, target, soc, request=True)
        return response

    def _conclude(self, outcome: Outcome, target, soc, request: bool) -> tuple[bool, str]:
        """Publish a plan or report why there is none; log, health, diagnostics. -> (success, reply JSON)."""
        closed_loop = outcome.info is not None and outcome.info.get('family') == 'closed_loop'
        if outcome.kind != 'plan':
            text = f'no plan published ({outcome.kind}): {outcome.error}'
            # one log call site per severity: rclpy refuses a call site at two severities
            if request and outcome.kind in ('planning_error', 'internal'):
                self.get_logger().error(text)
            elif request:
                self.get_logger().warning(text)
            else:                                # a timer failing every period would flood the log
                self._warn_throttled(f'replan:{outcome.kind}', f're-plan: {text}')
                if outcome.kind == 'plan_kept':
                    self.health.replans_kept += 1
                else:
                    self.health.replan_failures += 1
            reply = self._failure(outcome.kind, outcome.error, target, soc, outcome.elapsed_s)
            self.health.record(outcome.kind, f'last {"request" if request else "re-plan"} failed ({outcome.kind}): '
                                             f'{outcome.error}',
                               outcome.elapsed_s if outcome.kind == 'planning_error' else None, request=request)
            self.publish_diagnostics()
            return False, jsonio.dumps(reply)
        info = outcome.info
        self._plan_id = info['plan_id']
        for key, pub in self._publishers_by_key.items():
            pub.publish(outcome.messages[key])
        self._info_pub.publish(String(data=outcome.info_json))
        if closed_loop:
            self.health.replans += not request
            self.health.last_replan_stamp_s = info['stamp_s']
            self.health.closed_loop_target_mps = target
            text = (f"plan {info['plan_id']} ({info['trigger']}, closed loop, {info['plan_kind']}): "
                    f"{info['corrected_fuel_l_per_100km']:.3f} l/100km corrected (hold "
                    f"{info['hold_corrected_fuel_l_per_100km']:.3f}) for {target:.3f} m/s from "
                    f"{info['measured_speed_mps']:.3f} m/s, SOC {soc:.3f}; solved in {info['solve_time_s']:.3f} s")
            if request:
                self.get_logger().info(text)
            else:
                self.get_logger().debug(text)
        else:
            self.get_logger().info(
                f"plan {info['plan_id']}: {info['strategy']} {info['fuel_l_per_100km']:.3f} l/100km "
                f"(CS {info['cs_fuel_l_per_100km']:.3f}, saving {info['fuel_saving_percent']:.1f} %) for "
                f"{target:.3f} m/s, SOC {soc:.3f}; solved in {info['solve_time_s']:.3f} s; "
                f"{info['num_samples']} samples every {info['setpoint_period_s']:g} s")
        self.health.record('plan', f"plan {info['plan_id']} published: {info['strategy']}, "
                                   f"{info['fuel_l_per_100km']:.3f} l/100km", info['solve_time_s'], request=request)
        self.publish_diagnostics()
        return True, outcome.info_json

    def _take_inputs(self):
        """(target, soc, Outcome of a refusal or None): the checks that need no solver."""
        now = time.monotonic()
        with self._state_lock:
            target, soc = self._target_speed_mps, self._soc
            ages = {'target_speed': self._target_at, 'soc': self._soc_at}
            if self.replanning:
                ages['vehicle_speed'] = self._speed_at
            max_age = float(self._cfg['max_input_age_s'])
        units = {'target_speed': 'm/s', 'soc': 'fraction 0..1', 'vehicle_speed': 'm/s, the measured speed'}
        words = {'target_speed': 'target speed', 'soc': 'SOC', 'vehicle_speed': 'measured vehicle speed'}
        for name, at in ages.items():
            if at is None:
                return target, soc, Outcome('no_input', f"no {words[name]} received yet: publish "
                                                        f"std_msgs/Float64 ({units[name]}) on "
                                                        f"{self.resolve_topic_name(name)} first")
        if max_age > 0:
            which = min(ages, key=ages.get)
            age = now - ages[which]
            if age > max_age:
                return target, soc, Outcome('stale_input', f'the latest {which} is {age:.2f} s old, more than '
                                                           f'max_input_age_s = {max_age:g} s: publish fresh inputs')
        return target, soc, None

    async def _solve(self):
        """Take the inputs, refuse what needs no solver, else await the worker. -> (Outcome, target, soc)."""
        stamp = self.get_clock().now()
        target, soc, refusal = self._take_inputs()
        if refusal is not None:
            return refusal, target, soc
        with self._state_lock:
            planner = self._planner
            period = float(self._cfg['setpoint_period_s'])
        self._warn_clock_zero(stamp.nanoseconds)
        outcome = await self._worker.submit(
            lambda: plan_job(planner, target, soc, period, self._plan_id + 1, stamp.nanoseconds, self._topics))
        return self._mark_clock_zero(outcome, stamp.nanoseconds), target, soc

    async def _solve_closed_loop(self, trigger: str):
        """The closed-loop plan from the latest measurement (its arrival time is the plan's stamp)."""
        target, soc, refusal = self._take_inputs()
        if refusal is not None:
            return refusal, target, soc
        with self._state_lock:
            measurement = Measurement(self._speed_stamp_ns * 1e-9, self._odometer_m, self._speed_mps, soc)
            stamp_ns = self._speed_stamp_ns
            max_age = float(self._cfg['max_input_age_s'])
            fresh = self._grade is not None and (max_age == 0 or time.monotonic() - self._grade_at <= max_age)
            constant = float(self._cfg['road_grade_percent'])
            road, source = ((self._grade, 'road_grade') if fresh else
                            (GradeProfile.constant(constant), 'road_grade_percent'))
            req = ClosedLoopRequest(self._horizon, self._planner, float(target), measurement, road, source,
                                    self._generation, float(self._cfg['setpoint_period_s']), self._plan_id + 1,
                                    stamp_ns, self._topics, trigger)
        if self._grade is not None and not fresh:
            self._warn_throttled('grade_stale', f'the latest road_grade is older than max_input_age_s = {max_age:g} s: '
                                                f'planning on road_grade_percent = {constant:g} %')
        self.health.grade_source = source
        self._warn_clock_zero(stamp_ns)
        outcome = await self._worker.submit(lambda: closed_loop_job(self._loop, req))
        return self._mark_clock_zero(outcome, stamp_ns), target, soc

    def _warn_clock_zero(self, stamp_ns: int) -> None:
        if stamp_ns == 0:
            self._warn_throttled('clock', 'the node clock reads 0 (use_sim_time is true and no /clock received?): '
                                          'plans are stamped stamp_ns=0')

    @staticmethod
    def _mark_clock_zero(outcome: Outcome, stamp_ns: int) -> Outcome:
        if outcome.kind == 'plan' and stamp_ns == 0:
            outcome.info['warning'] = 'node clock is 0 (use_sim_time without /clock): stamp_ns is 0'
            outcome.info_json = jsonio.dumps(outcome.info)
        return outcome

    def _refuse(self, response, kind: str, error: str):
        self.get_logger().warning(f'solve request refused ({kind})')
        with self._state_lock:
            target, soc = self._target_speed_mps, self._soc
        self.health.record(kind, f'last request refused ({kind})')
        response.success = False
        response.message = jsonio.dumps(self._failure(kind, error, target, soc, 0.0))
        self.publish_diagnostics()
        return response

    @staticmethod
    def _failure(kind: str, error: str, target, soc, elapsed_s: float) -> dict:
        reply = {key: None for key in REPLY_KEYS}
        reply.update({'error': ' '.join(error.split()), 'error_kind': kind, 'target_speed_mps': target,
                      'soc0': soc, 'solve_time_s': elapsed_s})
        return reply

    # --- health --------------------------------------------------------------------------------------

    def publish_diagnostics(self) -> None:
        self.health.active = self._active
        status = to_status(self.health, self._diag_name, float(self._cfg['max_input_age_s']))
        self._diag_pub.publish(to_array(status, self.get_clock().now().to_msg()))


class CruisePlannerNode(PlannerInterfaceMixin, Node):
    """ROS 2 adapter of :class:`CruisePlanner`. ``planner_factory(cfg) -> CruisePlanner`` replaces
    :func:`build_planner` and ``horizon_factory(cfg) -> HorizonPlanner`` :func:`build_horizon_planner`
    (tests use them to gate a real planner); ``**kwargs`` go to
    :class:`rclpy.node.Node` (``context``, ``namespace``, ``parameter_overrides``, ``cli_args``...).

    Raises :class:`ConfigError` if the initial parameters do not make a working planner.
    """

    def __init__(self, node_name: str = NODE_NAME, planner_factory=None, horizon_factory=None, **kwargs):
        super().__init__(node_name, **kwargs)
        self._init_interface(planner_factory, horizon_factory)
        self._open()
        self.get_logger().info(
            f"ready: mode={self._cfg['mode']} horizon={self._planner.horizon_s:g} s "
            f"nodes_per_phase={self._cfg['nodes_per_phase']} setpoint_period={self._cfg['setpoint_period_s']:g} s; "
            f"call {self.resolve_service_name(SOLVE_SERVICE)} after publishing "
            f"{self.resolve_topic_name('target_speed')} and {self.resolve_topic_name('soc')}")

    def destroy_node(self):
        self._close()
        return super().destroy_node()


# --- process entry points -------------------------------------------------------------------------------

def run(make_node, logger_name: str, args=None, start_errors=(ConfigError, ParameterException)) -> int:
    """Run one node on a SingleThreadedExecutor until SIGINT or SIGTERM; the exit status (the planner's,
    the lifecycle node's and vehicle_sim's processes).

    ``start_errors``: what ``make_node`` raises for a bad parameter or file (one line "cannot start: ...",
    status 1; any other exception is logged with its type, also status 1).

    The process's own handlers take the signals (rclpy's are not installed): during start-up the process
    exits at once (status 0, one line); afterwards they only set a flag that the spin loop checks every
    SPIN_SLICE_S, so the context is shut down by this function alone, after the executor has stopped (no
    RCLError race). A signal during a solve exits at once without waiting for the solver, whose plan nobody
    will receive.
    """
    state = {'spinning': False, 'stop': None}

    def on_signal(signum, _frame):
        state['stop'] = signal.Signals(signum).name
        if not state['spinning']:
            # Start-up (imports done, rclpy and the planner being built): nothing to hand over and no
            # safe point to unwind to inside rclpy or CasADi, so leave at once.
            sys.stderr.write(f"{state['stop']} during start-up: exiting\n")
            sys.stderr.flush()
            os._exit(0)

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    logger = rclpy.logging.get_logger(logger_name)
    node = executor = None
    status = 0
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
        try:
            node = make_node()
        except start_errors as exc:   # a bad --params-file / -p value: say which
            logger.fatal(f'cannot start: {" ".join(str(exc).split())}')
            status = 1
        except Exception as exc:  # noqa: BLE001 - e.g. malformed --ros-args: one line, no traceback
            logger.fatal(f'cannot start: {type(exc).__name__}: {" ".join(str(exc).split())}')
            status = 1
        if node is not None:
            executor = SingleThreadedExecutor()
            executor.add_node(node)
            state['spinning'] = True
            while state['stop'] is None:
                try:
                    executor.spin_once(timeout_sec=SPIN_SLICE_S)
                except ExternalShutdownException:
                    break
                except Exception as exc:  # noqa: BLE001 - a failing callback (e.g. in rclpy's parameter service)
                    if not rclpy.ok():
                        break
                    node.get_logger().error(f'callback failed, node keeps running: {type(exc).__name__}: '
                                            f'{" ".join(str(exc).split())}')
    finally:
        for sig in previous:                     # a second signal while cleaning up changes nothing
            signal.signal(sig, signal.SIG_IGN)
    abandoned = node is not None and getattr(node, 'solving', False)    # a planner in a solve
    if state['stop']:
        logger.info(f"{state['stop']}: exiting" + (' during a solve: its plan is discarded, nothing is published'
                                                   if abandoned else ''))
    try:
        if executor is not None:
            executor.shutdown(timeout_sec=0.0)
        if node is not None:
            node.destroy_node()
    finally:
        rclpy.try_shutdown()
    if abandoned:
        # The solver cannot be interrupted; don't make a Ctrl-C or SIGTERM wait up to max_wall_time_s for
        # a plan nobody will receive. Exit without joining the solver thread.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(0)
    return status


SPIN_SLICE_S = 0.1          # how often the spin loop looks at the stop flag (the exit latency on a signal)


def main(args=None) -> int:
    """Console script ``planner`` (and ``ros2 run hev_cruise_planner planner``)."""
    return run(CruisePlannerNode, 'planner', args)


if __name__ == '__main__':
    raise SystemExit(main())
