"""The ROS 2 planner node: topics in, solve on request, power setpoint sequences out.

A thin adapter over :class:`hev_cruise_planner.planner.CruisePlanner` (see ``docs/node.md``):

- subscribes ``target_speed`` (std_msgs/Float64, m/s) and ``soc`` (std_msgs/Float64, fraction 0..1);
- serves ``~/solve`` (std_srvs/Trigger): plans for the latest target speed and SOC; ``success`` says
  whether a new plan was published, ``message`` is one line of JSON (:func:`reply_json`);
- publishes the plan resampled every ``setpoint_period_s`` seconds from the plan's start on
  ``engine_power_setpoints``, ``motor_power_setpoints`` (W), ``speed_setpoints`` (m/s) and
  ``soc_setpoints`` (fraction), each a std_msgs/Float64MultiArray with one dimension labelled by
  :func:`layout_label`, plus ``~/plan_info`` (std_msgs/String, JSON). All plan topics are reliable,
  transient local, depth 1: a late subscriber gets the latest plan.

Bad input, a busy planner or a solver failure answer ``success=false`` with a reason and publish
nothing: the last good plan stays latched.
"""

from __future__ import annotations

import json
import math
import os
import signal
import sys
import threading
import time

import numpy as np
import rclpy
import yaml
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType,
                                SetParametersResult)
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64, Float64MultiArray, MultiArrayDimension, String
from std_srvs.srv import Trigger

from .params import default_config_path, load_params
from .planner import DEFAULT_HORIZON_S, CruisePlanner, InvalidRequest, PlanningError

NODE_NAME = 'hev_cruise_planner'

# Plan topics: reliable, transient local, depth 1 -> a controller that starts late still gets the plan.
PLAN_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)
# Inputs: reliable, volatile, keep the last one. Volatile matches both volatile and transient-local
# publishers; reliable does not match best-effort publishers (see docs/node.md).
INPUT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)

# Published sequences: plan key (Plan.resample) -> (topic, unit).
SEQUENCES = {
    'engine_power_w': ('engine_power_setpoints', 'W'),
    'motor_power_w': ('motor_power_setpoints', 'W'),
    'speed_mps': ('speed_setpoints', 'm/s'),
    'soc': ('soc_setpoints', '1'),
}
PLAN_INFO_TOPIC = '~/plan_info'
SOLVE_SERVICE = '~/solve'
LAYOUT_NAME = 'time'
MAX_SAMPLES = 200_000        # horizon_s / setpoint_period_s + 1 may not exceed this (1.6 MB per message)
BUSY_ERROR = 'busy: a solve is already running; call ~/solve again when it has answered'

# Parameters that change the CruisePlanner (rebuilt when one of them changes).
PLANNER_PARAMETERS = ('mode', 'vehicle_config', 'horizon_s', 'nodes_per_phase', 'max_iter', 'max_wall_time_s')
# Keys every ~/solve reply carries (null when there is no plan).
REPLY_KEYS = ('strategy', 'fuel_l_per_100km', 'cs_fuel_l_per_100km', 'fuel_saving_percent', 'solve_time_s')


class ConfigError(ValueError):
    """Parameters that do not make a working planner (bad mode, vehicle file, grid size...)."""


# --- layout convention ---------------------------------------------------------------------------------

def layout_label(period_s: float, plan_id: int, unit: str) -> str:
    """Label of the one dimension of a setpoint array: ``time;period_s=0.1;t0_s=0.0;plan_id=3;unit=W``.

    Sample ``k`` (``0 <= k < size``) is the value at ``t0_s + k * period_s`` seconds after the plan's
    start (``stamp_s`` in ``~/plan_info``). ``plan_id`` is the same on the four sequences and on
    ``~/plan_info`` of one plan.
    """
    return f'{LAYOUT_NAME};period_s={float(period_s)!r};t0_s=0.0;plan_id={int(plan_id)};unit={unit}'


def parse_layout(msg: Float64MultiArray) -> dict:
    """Inverse of :func:`layout_label` for a received array: period_s, t0_s, plan_id, unit, size, values."""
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
            'plan_id': int(fields['plan_id']), 'unit': fields.get('unit', ''), 'size': int(dim.size),
            'stride': int(dim.stride), 'values': values}


def to_multiarray(values: np.ndarray, period_s: float, plan_id: int, unit: str) -> Float64MultiArray:
    msg = Float64MultiArray()
    n = int(values.size)
    msg.layout.dim = [MultiArrayDimension(label=layout_label(period_s, plan_id, unit), size=n, stride=n)]
    msg.layout.data_offset = 0
    msg.data = np.asarray(values, dtype=float).tolist()
    return msg


def _json_safe(value):
    """JSON-able copy: numpy scalars to Python, non-finite floats to the strings 'nan', 'inf', '-inf'."""
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [_json_safe(v) for v in value]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        value = float(value)
        return value if math.isfinite(value) else str(value)
    return value


def reply_json(data: dict) -> str:
    """One line of strict JSON (no NaN literals, no newlines in strings)."""
    return json.dumps(_json_safe(data), allow_nan=False, separators=(',', ':')).replace('\\n', ' ')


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
        'Plan length t_f, s. 0 = the mode default (20 s free, 100 s fixed).', float_range=(0.0, 3600.0))),
    'nodes_per_phase': (15, _descriptor(
        'LGL collocation points per phase (two phases, pulse and glide).', int_range=(3, 60))),
    'setpoint_period_s': (0.1, _descriptor(
        'Sample period of the published setpoint sequences, s (also in each array\'s dimension label).',
        float_range=(0.001, 10.0), choices=f'horizon / period + 1 <= {MAX_SAMPLES} samples')),
    'vehicle_config': ('', _descriptor(
        'Path of the vehicle parameter file (YAML, see config/vehicle.yaml). Empty = the bundled file.',
        choices='a file that hev_cruise_planner.params.load_params accepts')),
    'max_iter': (3000, _descriptor('IPOPT iteration limit per start.', int_range=(1, 100000))),
    'max_wall_time_s': (30.0, _descriptor(
        'Wall-clock budget of one solve, s; a solve that exceeds it fails (success=false).',
        float_range=(0.001, 3600.0))),
}


def build_planner(cfg: dict) -> CruisePlanner:
    """A CruisePlanner from node parameter values; :class:`ConfigError` with a reason if they do not work."""
    if cfg['mode'] not in DEFAULT_HORIZON_S:
        raise ConfigError(f"mode must be 'free' or 'fixed', got {cfg['mode']!r}")
    horizon = float(cfg['horizon_s']) or DEFAULT_HORIZON_S[cfg['mode']]
    period = float(cfg['setpoint_period_s'])
    if not (math.isfinite(period) and period > 0):
        raise ConfigError(f'setpoint_period_s must be a positive number of seconds, got {period}')
    samples = math.floor(horizon / period + 1e-9) + 1
    if samples > MAX_SAMPLES:
        raise ConfigError(f'horizon {horizon:g} s / setpoint_period_s {period:g} s gives {samples} samples, '
                          f'more than {MAX_SAMPLES}; raise setpoint_period_s or shorten horizon_s')
    path = cfg['vehicle_config']
    try:
        vehicle = load_params(path or default_config_path())
    except (OSError, ValueError, TypeError, KeyError, AttributeError, yaml.YAMLError) as exc:
        raise ConfigError(f"vehicle_config {path or '(bundled)'!r} cannot be loaded: {exc}") from None
    try:
        return CruisePlanner(vehicle, mode=cfg['mode'], horizon_s=float(cfg['horizon_s']) or None,
                             nodes_per_phase=int(cfg['nodes_per_phase']), max_iter=int(cfg['max_iter']),
                             max_wall_time_s=float(cfg['max_wall_time_s']))
    except InvalidRequest as exc:
        raise ConfigError(str(exc)) from None


class CruisePlannerNode(Node):
    """ROS 2 adapter of :class:`CruisePlanner`. ``**kwargs`` go to :class:`rclpy.node.Node`
    (``context``, ``namespace``, ``parameter_overrides``, ``cli_args``...).

    Raises :class:`ConfigError` if the initial parameters do not make a working planner.
    """

    def __init__(self, node_name: str = NODE_NAME, **kwargs):
        super().__init__(node_name, **kwargs)
        for name, (default, descriptor) in PARAMETERS.items():
            self.declare_parameter(name, default, descriptor)
        self._cfg = {name: self.get_parameter(name).value for name in PARAMETERS}
        self._planner = build_planner(self._cfg)     # ConfigError -> the node cannot start
        self._pending_planner: CruisePlanner | None = None

        self._state_lock = threading.Lock()   # latest inputs, configuration, planner reference
        self._solve_lock = threading.Lock()   # held while a solve runs; non-blocking acquire -> busy
        self._target_speed_mps: float | None = None
        self._soc: float | None = None
        self._plan_id = 0

        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)

        # Subscriptions and parameter services stay in the node's default (mutually exclusive) group;
        # the solve has its own reentrant group, so a second request runs in another executor thread
        # and is refused at once instead of waiting behind the first.
        self._solve_group = ReentrantCallbackGroup()
        self._input_group = MutuallyExclusiveCallbackGroup()
        self.create_subscription(Float64, 'target_speed', self._on_target_speed, INPUT_QOS,
                                 callback_group=self._input_group)
        self.create_subscription(Float64, 'soc', self._on_soc, INPUT_QOS, callback_group=self._input_group)
        self._publishers_by_key = {key: self.create_publisher(Float64MultiArray, topic, PLAN_QOS)
                                   for key, (topic, _unit) in SEQUENCES.items()}
        self._info_pub = self.create_publisher(String, PLAN_INFO_TOPIC, PLAN_QOS)
        self._service = self.create_service(Trigger, SOLVE_SERVICE, self._on_solve,
                                            callback_group=self._solve_group)
        self.get_logger().info(
            f"ready: mode={self._cfg['mode']} horizon={self._planner.horizon_s:g} s "
            f"nodes_per_phase={self._cfg['nodes_per_phase']} setpoint_period={self._cfg['setpoint_period_s']:g} s; "
            f"call {self.resolve_service_name(SOLVE_SERVICE)} after publishing {self._topic('target_speed')} and {self._topic('soc')}")

    @property
    def latest_inputs(self) -> tuple[float | None, float | None]:
        """(target speed m/s, SOC) as last received, None if nothing yet; may be invalid values."""
        with self._state_lock:
            return self._target_speed_mps, self._soc

    @property
    def solving(self) -> bool:
        """True while a solve runs (a ~/solve request now is refused as busy)."""
        return self._solve_lock.locked()

    # --- inputs --------------------------------------------------------------------------------------

    def _topic(self, name: str) -> str:
        return self.resolve_topic_name(name)

    def _on_target_speed(self, msg: Float64) -> None:
        # The latest value is kept even if it is bad: planning for an older target than the one asked for
        # would be wrong. The next solve then fails with the reason (warned here already).
        with self._state_lock:
            self._target_speed_mps = msg.data
            planner = self._planner
        v = msg.data
        if not (math.isfinite(v) and planner.min_target_speed_mps <= v <= planner.max_target_speed_mps):
            self.get_logger().warning(
                f'target_speed {v} m/s is outside [{planner.min_target_speed_mps:.3f}, '
                f'{planner.max_target_speed_mps:.3f}] m/s; solves fail until a valid one arrives',
                throttle_duration_sec=5.0)
        else:
            self.get_logger().debug(f'target_speed {v} m/s')

    def _on_soc(self, msg: Float64) -> None:
        with self._state_lock:
            self._soc = msg.data
            battery = self._planner.params.battery
        s = msg.data
        if not (math.isfinite(s) and battery.soc_min <= s <= battery.soc_max):
            self.get_logger().warning(
                f'soc {s} is outside [{battery.soc_min}, {battery.soc_max}] (a fraction, not %); '
                'solves fail until a valid one arrives', throttle_duration_sec=5.0)
        else:
            self.get_logger().debug(f'soc {s}')

    # --- parameters ----------------------------------------------------------------------------------

    def _validate_parameters(self, parameters) -> SetParametersResult:
        """On-set: types and ranges were checked by rclpy from the descriptors; check the rest by building
        the planner the new values would give. Applied in :meth:`_apply_parameters`."""
        with self._state_lock:
            cfg = dict(self._cfg)
        for p in parameters:
            if p.name in cfg:
                cfg[p.name] = p.value
        try:
            if any(p.name in PLANNER_PARAMETERS for p in parameters):
                self._pending_planner = build_planner(cfg)
            else:
                build_planner_check_grid(cfg, self._planner.horizon_s)
        except ConfigError as exc:
            self._pending_planner = None
            names = ', '.join(p.name for p in parameters)
            self.get_logger().warning(f'rejected parameter change ({names}): {exc}')
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _apply_parameters(self, parameters) -> None:
        with self._state_lock:
            for p in parameters:
                if p.name in self._cfg:
                    self._cfg[p.name] = p.value
            if self._pending_planner is not None:
                self._planner = self._pending_planner
                self._pending_planner = None
        changes = ', '.join(f'{p.name}={p.value!r}' for p in parameters)
        self.get_logger().info(f'parameters set: {changes}; they take effect for the next solve')

    # --- solve ---------------------------------------------------------------------------------------

    def _on_solve(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        if not self._solve_lock.acquire(blocking=False):
            self.get_logger().warning('solve request refused: a solve is already running')
            response.success = False
            response.message = reply_json(self._failure('busy', BUSY_ERROR, None, None, 0.0))
            return response
        try:
            response.success, reply = self._solve_and_publish()
        except Exception as exc:  # noqa: BLE001 - the node must keep answering; report, publish nothing
            if self.context.ok():
                self.get_logger().error(f'solve failed unexpectedly: {type(exc).__name__}: {exc}')
            else:
                self.get_logger().debug('shutting down: the plan being solved is discarded')
            response.success = False
            reply = self._failure('internal', f'internal error: {type(exc).__name__}: {exc}', None, None, 0.0)
        finally:
            self._solve_lock.release()
        response.message = reply_json(reply)
        return response

    @staticmethod
    def _failure(kind: str, error: str, target, soc, elapsed_s: float) -> dict:
        reply = {key: None for key in REPLY_KEYS}
        reply.update({'error': error, 'error_kind': kind, 'target_speed_mps': target, 'soc0': soc,
                      'solve_time_s': elapsed_s})
        return reply

    def _solve_and_publish(self) -> tuple[bool, dict]:
        start = time.perf_counter()
        stamp = self.get_clock().now()
        with self._state_lock:
            target, soc, planner = self._target_speed_mps, self._soc, self._planner
            period = float(self._cfg['setpoint_period_s'])

        def fail(kind, error, level='warning'):
            elapsed = time.perf_counter() - start
            getattr(self.get_logger(), level)(f'no plan published ({kind}): {error}')
            return False, self._failure(kind, error, target, soc, elapsed)

        if target is None:
            return fail('no_input', f"no target speed received yet: publish std_msgs/Float64 (m/s) on "
                                    f"{self._topic('target_speed')} first")
        if soc is None:
            return fail('no_input', f"no SOC received yet: publish std_msgs/Float64 (fraction 0..1) on "
                                    f"{self._topic('soc')} first")
        try:
            plan = planner.solve(target, soc)
        except InvalidRequest as exc:
            return fail('invalid_request', str(exc))
        except PlanningError as exc:
            return fail('planning_error', f'{exc}; raise max_wall_time_s or max_iter, or check the vehicle '
                                          f'file; the last plan stays latched', level='error')
        samples = plan.resample(period)
        if not all(np.all(np.isfinite(samples[key])) for key in SEQUENCES):
            return fail('planning_error', 'the plan has non-finite samples; nothing published', level='error')

        with self._state_lock:
            self._plan_id += 1
            plan_id = self._plan_id
        info = plan.to_dict(include_trajectory=False)
        info.update({'plan_id': plan_id, 'setpoint_period_s': period, 'num_samples': int(samples['t_s'].size),
                     'stamp_s': stamp.nanoseconds * 1e-9,
                     'topics': {key: self._topic(topic) for key, (topic, _unit) in SEQUENCES.items()}})
        for key, (_topic, unit) in SEQUENCES.items():
            self._publishers_by_key[key].publish(to_multiarray(samples[key], period, plan_id, unit))
        self._info_pub.publish(String(data=reply_json(info)))
        self.get_logger().info(
            f"plan {plan_id}: {plan.strategy} {plan.fuel_l_per_100km:.3f} l/100km "
            f"(CS {plan.cs_fuel_l_per_100km:.3f}, saving {plan.fuel_saving_percent:.1f} %) for "
            f"{target:.3f} m/s, SOC {soc:.3f}; solved in {plan.solve_time_s:.3f} s; "
            f"{info['num_samples']} samples every {period:g} s")
        return True, info


def build_planner_check_grid(cfg: dict, horizon_s: float) -> None:
    """The sample-count check of :func:`build_planner` alone (a period change does not rebuild)."""
    samples = math.floor(horizon_s / float(cfg['setpoint_period_s']) + 1e-9) + 1
    if samples > MAX_SAMPLES:
        raise ConfigError(f"horizon {horizon_s:g} s / setpoint_period_s {cfg['setpoint_period_s']:g} s "
                          f'gives {samples} samples, more than {MAX_SAMPLES}; raise setpoint_period_s')


def main(args=None) -> int:
    """Console script ``planner`` (and ``ros2 run hev_cruise_planner planner``)."""
    rclpy.init(args=args)   # installs rclpy's SIGINT and SIGTERM handlers: they shut the context down
    try:
        node = CruisePlannerNode()
    except (ConfigError, ParameterException) as exc:   # a bad --params-file / -p value: say which, no traceback
        rclpy.logging.get_logger(NODE_NAME).fatal(f'cannot start: {exc}')
        rclpy.try_shutdown()
        return 1
    executor = MultiThreadedExecutor(num_threads=4)
    executor.add_node(node)
    try:
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        # A second Ctrl-C while cleaning up must not print a traceback either.
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        executor.shutdown(timeout_sec=1.0)
        abandoned = node.solving
        if abandoned:   # (the context is already shut down: a logger that does not publish to /rosout)
            rclpy.logging.get_logger('planner').info(
                'exiting during a solve: its plan is discarded, nothing is published')
        else:
            node.destroy_node()
        rclpy.try_shutdown()
    if abandoned:
        # The solver cannot be interrupted; don't make a Ctrl-C or SIGTERM wait up to max_wall_time_s for
        # a plan nobody will receive. Exit without joining the solver thread.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(0)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
