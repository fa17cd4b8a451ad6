"""The ROS 2 planner node (docs/node.md): it declares, subscribes, publishes and calls the core. Names, QoS
and layouts: :mod:`.wire`; parameters: :mod:`.parameters`, :mod:`.configuration`, their services
:mod:`.parameter_services`; inputs: :mod:`.inputs`; the closed loop: :mod:`.replanning`; the work off the
executor thread: :mod:`.jobs`, :mod:`.worker`; health: :mod:`.diagnostics`; the process: :mod:`.runner`.
Bad input, a busy planner or a solver failure answer ``success=false`` with a reason and publish nothing:
the last good plan stays latched.
"""

from __future__ import annotations

import math
import time

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from std_msgs.msg import Float64, Float64MultiArray, String
from std_srvs.srv import Trigger

from .. import jsonio
from ..planning.closed_loop import ClosedLoop
from . import jobs, parameters, wire
from .configuration import Configuration
from .diagnostics import Health, to_array, to_status
from .following import FollowingMixin
from .inputs import Inputs
from .jobs import ErrorKind, Outcome, PlanTrigger
from .parameter_services import ParameterServices
from .replanning import ReplanningMixin
from .runner import run
from .worker import InputPacer, SolveWorker

DIAGNOSTICS_PERIOD_S = 1.0
WARN_THROTTLE_S = 5.0        # bad-input warnings are logged at most this often


class PlannerInterfaceMixin(FollowingMixin, ReplanningMixin):
    """Everything the plain and the lifecycle node share: parameters, inputs, ~/solve, publishing, health.

    The host class is an rclpy Node; it calls :meth:`_init_interface` in its constructor, then
    :meth:`_open` (build the planners, create the ROS entities) and :meth:`_close` (release them).
    """

    def _init_interface(self, planner_factory=None, horizon_factory=None) -> None:
        for name, declaration in parameters.PARAMETERS.items():
            self.declare_parameter(name, declaration.default, declaration.descriptor())
        self.config = Configuration({name: self.get_parameter(name).value for name in parameters.PARAMETERS},
                                    planner_factory, horizon_factory)
        self.inputs = Inputs()
        self._init_following()
        self._parameter_services = ParameterServices(self, self._wake_executor)
        self._loop = ClosedLoop()          # the closed loop's controller (used in the worker thread only)
        self._prepared = None              # (planner id, target, generation, period) of the last preparation
        self._replan_timer = self._worker = None
        self._plan_id = 0
        self._last_info = None             # the reply of the latest plan published, and whether marked stale
        self._last_stale = False
        self._active = True
        self._warned_at: dict[str, float] = {}
        self.health = Health(self.config.cfg['mode'])
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)

    # --- lifetime ------------------------------------------------------------------------------------

    def _open(self) -> None:
        """Build the planners (ConfigError if the parameters do not work) and create the ROS entities."""
        self.config.open()
        self.health = Health(self.config.cfg['mode'])
        self.health.replan_period_s = self.config.replan_period_s
        # One executor thread runs everything; the group is reentrant so that a callback awaiting the worker
        # does not lock out the inputs, the timers or a second (busy) request.
        self._group = group = ReentrantCallbackGroup()
        self._worker = SolveWorker(self._wake_executor)
        self._pacer = InputPacer(self._worker)
        self._subs = [self.create_subscription(msg_type, topic, callback, wire.INPUT_QOS, callback_group=group)
                      for msg_type, topic, callback in (
                          (Float64, wire.TARGET_SPEED_TOPIC, self._on_target_speed),
                          (Float64, wire.SOC_TOPIC, self._on_soc),
                          (Float64, wire.VEHICLE_SPEED_TOPIC, self._on_vehicle_speed),
                          (Float64MultiArray, wire.ROAD_GRADE_TOPIC, self._on_road_grade),
                          *self._traffic_subscriptions())]
        self._publishers_by_key = {key: self.create_publisher(Float64MultiArray, topic, wire.PLAN_QOS)
                                   for key, (topic, _unit) in wire.SEQUENCES.items()}
        gap_key, gap_topic, _unit = wire.GAP_SEQUENCE            # plans made with a lead only (.following)
        self._publishers_by_key[gap_key] = self.create_publisher(Float64MultiArray, gap_topic, wire.PLAN_QOS)
        self._info_pub = self.create_publisher(String, wire.PLAN_INFO_TOPIC, wire.PLAN_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, wire.DIAGNOSTICS_TOPIC, wire.DIAGNOSTICS_QOS)
        self._service = self.create_service(Trigger, wire.SOLVE_SERVICE, self._on_solve,
                                            qos_profile=wire.SERVICE_QOS, callback_group=group)
        # Steady clock: health keeps being reported when use_sim_time is on and /clock is silent.
        self._diag_timer = self.create_timer(DIAGNOSTICS_PERIOD_S, self.publish_diagnostics, callback_group=group,
                                             clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._topics = {key: self.resolve_topic_name(topic) for key, (topic, _unit) in wire.SEQUENCES.items()}
        self._diag_name = f'{wire.NODE_NAME}: {self.get_fully_qualified_name()}'
        self._set_replan_timer()

    def _close(self) -> None:
        if self._worker is not None:
            self._worker.stop(timeout_s=0.0 if self.solving else 1.0)
            self._worker = None
        if not self.config.configured:
            return
        for sub in self._subs:
            self.destroy_subscription(sub)
        for pub in (*self._publishers_by_key.values(), self._info_pub, self._diag_pub):
            self.destroy_publisher(pub)
        self.destroy_service(self._service)
        for timer in (self._diag_timer, self._replan_timer):
            if timer is not None:
                self.destroy_timer(timer)
        self._replan_timer = None
        self.config.close()
        self._loop, self._prepared = ClosedLoop(), None

    def _wake_executor(self) -> None:
        """The worker's call when a job is done: the executor resumes the callback that awaits it at once."""
        executor = self.executor
        if executor is not None:
            executor.wake()

    @property
    def replanning(self) -> bool:
        """True when replan_period_s > 0 (closed loop)."""
        return self.config.replan_period_s > 0

    @property
    def solving(self) -> bool:
        """True while a solve runs (a ~/solve request now is refused as busy)."""
        return self._worker is not None and self._worker.busy

    @property
    def planner(self):
        """The CruisePlanner in use (None while the lifecycle node is unconfigured)."""
        return self.config.planner

    # --- inputs: cheap, so that a flood of messages costs the solver little --------------------------

    def _warn_throttled(self, key: str, text: str | None) -> None:
        now = time.monotonic()
        if text is not None and now - self._warned_at.get(key, -math.inf) >= WARN_THROTTLE_S:
            self._warned_at[key] = now
            self.get_logger().warning(text)

    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def _note_input(self) -> None:
        """The health clock: a valid input set is complete (target speed and SOC, in the closed loop also a
        fresh measured speed: a valid target does not make a stale measurement healthy)."""
        limit = self.config.measurement_max_age_s
        if (limit is None or self.inputs.measurement_fresh(self._now_ns(), limit)) and self.inputs.valid(self.planner):
            self.health.valid_input()

    def _on_target_speed(self, msg: Float64) -> None:
        self.inputs.set_target(msg.data)
        problem = self.inputs.target_problem(self.planner)
        self._warn_throttled(wire.TARGET_SPEED_TOPIC, problem)
        if problem is None:
            self._note_input()
            self._maybe_prepare()
        self._pacer.pace(wire.TARGET_SPEED_TOPIC)

    def _on_soc(self, msg: Float64) -> None:
        self.inputs.set_soc(msg.data)
        self._warn_throttled(wire.SOC_TOPIC, self.inputs.soc_problem(self.planner))
        self._note_input()
        self._pacer.pace(wire.SOC_TOPIC)

    def _on_vehicle_speed(self, msg: Float64) -> None:
        refused, gap_s = self.inputs.set_vehicle_speed(msg.data, self._now_ns(), self.planner,
                                                       self.config.measurement_max_age_s)
        self._warn_throttled(wire.VEHICLE_SPEED_TOPIC, refused)
        if gap_s is not None:
            self.get_logger().info(f'vehicle_speed back after {gap_s:.2f} s: the closed loop starts afresh')
            self._maybe_prepare()
        if refused is None:
            self._note_input()
        self._pacer.pace(wire.VEHICLE_SPEED_TOPIC)

    def _on_road_grade(self, msg: Float64MultiArray) -> None:
        self._warn_throttled(wire.ROAD_GRADE_TOPIC, self.inputs.set_grade(msg))
        self._pacer.pace(wire.ROAD_GRADE_TOPIC)

    # --- parameters ----------------------------------------------------------------------------------

    def _validate_parameters(self, params):
        result = self.config.validate(params)
        if not result.successful and self.config.deferred is None:          # (deferred: not refused yet)
            names = ', '.join(p.name for p in params)
            self.get_logger().warning(f'rejected parameter change ({names}): {result.reason}')
        return result

    def _apply_parameters(self, params) -> None:
        applied = self.config.apply(params)
        if applied.closed_loop:                # a new planner: the closed loop starts afresh
            self.inputs.new_generation()
        self.health.mode, self.health.replan_period_s = self.config.cfg['mode'], self.config.replan_period_s
        if self.config.configured and applied.period:
            self._set_replan_timer()
        changes = ', '.join(f'{p.name}={p.value!r}' for p in params)
        self.get_logger().info(f'parameters set: {changes}; they take effect for the next solve')
        self._maybe_prepare()

    # --- solve ---------------------------------------------------------------------------------------

    async def _on_solve(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        if not self._active or self.solving:
            kind = ErrorKind.BUSY if self._active else ErrorKind.INACTIVE
            error = jobs.BUSY_ERROR if self._active else jobs.INACTIVE_ERROR
            self.get_logger().warning(f'solve request refused ({kind})')
            reply = jobs.failure_reply(kind, error, *self.inputs.latest(), 0.0)
            self.health.record(kind, f'last request refused ({kind})')
            self.publish_diagnostics()
            response.success, response.message = False, jsonio.dumps(reply)
            return response
        solve = self._solve_closed_loop(PlanTrigger.SERVICE) if self.replanning else self._solve()
        outcome, target, soc = await solve
        response.success, response.message, text = self._publish_outcome(outcome, target, soc)
        # the reply goes out when this callback returns; the log, the health and the diagnostics follow it, as the
        # executor's next task (docs/performance.md, "Node": about 1.3 ms a request off the round trip)
        executor = self.executor
        if executor is None:
            self._report_outcome(outcome, target, soc, text, True)
        else:
            executor.create_task(self._report_outcome, outcome, target, soc, text, True)
        return response

    def _take_inputs(self):
        return self.inputs.take(self.replanning, self.config.max_input_age_s, self.resolve_topic_name, self._now_ns(),
                                self.config.measurement_max_age_s)

    async def _solve(self):
        """Take the inputs, refuse what needs no solver, else await the worker. -> (Outcome, target, soc)."""
        stamp_ns = self._now_ns()
        target, soc, refusal = self._take_inputs()
        if refusal is not None:
            return refusal, target, soc
        planner, period, plan_id = self.planner, self.config.setpoint_period_s, self._plan_id + 1
        self._warn_throttled('clock', jobs.CLOCK_ZERO_WARNING if stamp_ns == 0 else None)
        outcome = await self._worker.run(
            lambda: jobs.plan_job(planner, target, soc, period, plan_id, stamp_ns, self._topics))
        return outcome.mark_clock_zero(stamp_ns), target, soc

    def _conclude(self, outcome: Outcome, target, soc, request: bool) -> tuple[bool, str]:
        """Publish a plan or report why there is none; log, health, diagnostics. -> (success, reply JSON)."""
        success, reply, text = self._publish_outcome(outcome, target, soc)
        self._report_outcome(outcome, target, soc, text, request)
        return success, reply

    def _publish_outcome(self, outcome: Outcome, target, soc) -> tuple[bool, str, str]:
        """Publish a plan (or announce the stale input that stopped it). -> (success, reply JSON, log text)."""
        kind = outcome.error_kind
        if kind is None:
            self._plan_id, self._last_info, self._last_stale = outcome.info['plan_id'], outcome.info, False
            for key, pub in self._publishers_by_key.items():
                if key in outcome.messages:                  # gap_setpoints: with a lead only
                    pub.publish(outcome.messages[key])
            self._info_pub.publish(String(data=outcome.info_json))
            return True, outcome.info_json, jobs.plan_log_line(outcome.info, target, soc)
        if outcome.input == wire.VEHICLE_SPEED_TOPIC:
            self._announce_stale(outcome.error)
        reply = jsonio.dumps(jobs.failure_reply(kind, outcome.error, target, soc, outcome.elapsed_s))
        return False, reply, f'no plan published ({kind}): {outcome.error}'

    def _report_outcome(self, outcome: Outcome, target, soc, text: str, request: bool) -> None:
        """The log line, the health and the diagnostics of an outcome."""
        kind = outcome.error_kind
        # one log call site per severity: rclpy refuses a call site at two severities
        if kind is None and request:
            self.get_logger().info(text)
        elif kind is None:
            self.get_logger().debug(text)
        elif request and kind.is_fault:
            self.get_logger().error(text)
        elif request:
            self.get_logger().warning(text)
        else:                                # a timer failing every period would flood the log
            self._warn_throttled(f'replan:{kind}', f're-plan: {text}')
        self.health.note_outcome(outcome, target, request)
        self.publish_diagnostics()

    def publish_diagnostics(self) -> None:
        self.health.active = self._active
        self.health.measurement_max_age_s = self.config.measurement_max_age_s
        self.health.measurement_age_s = self.inputs.measurement_age_s(self._now_ns())
        if self.config.configured:
            self.note_lead()
        status = to_status(self.health, self._diag_name, self.config.max_input_age_s)
        self._diag_pub.publish(to_array(status, self.get_clock().now().to_msg()))


class CruisePlannerNode(PlannerInterfaceMixin, Node):
    """The planner node. ``planner_factory(cfg) -> CruisePlanner`` replaces :func:`.parameters.build_planner`
    and ``horizon_factory(cfg) -> HorizonPlanner`` :func:`.parameters.build_horizon_planner` (tests use them to
    gate a real planner); ``**kwargs`` go to :class:`rclpy.node.Node` (``context``, ``namespace``,
    ``parameter_overrides``, ``cli_args``...). Raises :class:`.parameters.ConfigError` if the initial
    parameters do not make a working planner.
    """

    def __init__(self, node_name: str = wire.NODE_NAME, planner_factory=None, horizon_factory=None, **kwargs):
        kwargs['start_parameter_services'] = False              # the node's own (.parameter_services)
        super().__init__(node_name, **kwargs)
        self._init_interface(planner_factory, horizon_factory)
        self._open()
        cfg = self.config.cfg
        self.get_logger().info(
            f"ready: mode={cfg['mode']} horizon={self.planner.horizon_s:g} s "
            f"nodes_per_phase={cfg['nodes_per_phase']} setpoint_period={cfg['setpoint_period_s']:g} s; "
            f"call {self.resolve_service_name(wire.SOLVE_SERVICE)} after publishing "
            f"{self.resolve_topic_name(wire.TARGET_SPEED_TOPIC)} and {self.resolve_topic_name(wire.SOC_TOPIC)}")

    def destroy_node(self):
        self._close()
        return super().destroy_node()


def main(args=None) -> int:
    """Console script ``planner`` (and ``ros2 run hev_cruise_planner planner``)."""
    return run(CruisePlannerNode, 'planner', args, start_errors=(parameters.ConfigError, ParameterException))


if __name__ == '__main__':
    raise SystemExit(main())
