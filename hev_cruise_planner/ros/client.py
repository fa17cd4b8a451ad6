"""``plan_client``: request a plan from a running planner node and show what it published.

    plan_client --speed-kmh 20 --soc 0.5              # publish the inputs, call ~/solve, wait for setpoints
    plan_client --no-publish                          # solve for whatever the node last received
    plan_client --node /car1/hev_cruise_planner ...   # a planner in another namespace

It publishes ``target_speed`` and ``soc`` next to the planner node, calls its ``~/solve`` service, prints the
JSON reply on one line, then a summary of the six setpoint sequences of that plan. Exit status: 0 a plan was
published and received, 1 the planner answered ``success=false`` (the reason is in ``error``), 2 no planner
or a time-out.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from std_msgs.msg import Float64, Float64MultiArray, String
from std_srvs.srv import Trigger

from .wire import INPUT_QOS, NODE_NAME, PLAN_QOS, SEQUENCES, SERVICE_QOS, SOC_TOPIC, TARGET_SPEED_TOPIC, parse_layout

EXIT_OK, EXIT_FAILED, EXIT_UNAVAILABLE = 0, 1, 2
SPIN_SLICE_S = 0.1          # the longest single wait of spin_until_done (a wake-up that never came costs no more)


def spin_until_done(executor, future, timeout_s: float | None) -> None:
    """Spin ``executor`` until ``future`` is done or ``timeout_s`` seconds have passed (None: no limit).

    What ``rclpy.spin_until_future_complete`` does, without its cost that grows with every call: in the rclpy of
    ROS 2 Jazzy's wheels (7.1.x), each of its inner spins adds one more done callback to the future, and when the
    future completes each callback becomes a task, run one per spin of the next wait, which adds as many
    callbacks to the next future. The work per call grows with the number of calls made before: with
    ``bench/bench_node.py --client-wait both`` against the do-nothing node, the median response of a client's
    calls 1-100 is 11.7 ms and of its calls 901-1000 323 ms, against 2.4 and 2.3 ms with this loop
    (docs/performance.md, "Node"). This loop adds no callback: it spins once at a time, at most SPIN_SLICE_S
    each, and looks at the future.
    """
    deadline = None if timeout_s is None else time.monotonic() + timeout_s
    while not future.done():
        left = SPIN_SLICE_S if deadline is None else min(SPIN_SLICE_S, deadline - time.monotonic())
        if left <= 0.0:
            return
        executor.spin_once(timeout_sec=left)


def _same(sent: float, got) -> bool:
    """Did the planner use the value we sent? Replies are strict JSON (jsonio): numbers rounded to 12
    significant digits, non-finite numbers as null."""
    if got is None:
        return not math.isfinite(sent)
    try:
        return math.isclose(float(got), sent, rel_tol=1e-10, abs_tol=0.0)
    except (TypeError, ValueError):
        return False


class PlanClient(Node):
    """A node that drives one planner: publishes its inputs, calls ``~/solve``, collects the plan.

    ``planner`` is the planner's fully qualified node name; its topics are resolved in its namespace.
    ``**kwargs`` go to :class:`rclpy.node.Node` (e.g. ``context``).
    """

    def __init__(self, planner: str = '/' + NODE_NAME, node_name: str | None = None, **kwargs):
        super().__init__(node_name or f'plan_client_{id(self) % 100000}', **kwargs)
        planner = planner if planner.startswith('/') else '/' + planner
        namespace = planner.rsplit('/', 1)[0]
        self.planner = planner
        self.input_topic = {name: f'{namespace}/{name}' for name in (TARGET_SPEED_TOPIC, SOC_TOPIC)}
        # sequence key (engine_power_w, motor_power_w, speed_mps, soc) -> topic
        self.topic = {key: f'{namespace}/{topic}' for key, (topic, _unit) in SEQUENCES.items()}
        self.info_topic = f'{planner}/plan_info'
        self._speed_pub = self.create_publisher(Float64, self.input_topic['target_speed'], INPUT_QOS)
        self._soc_pub = self.create_publisher(Float64, self.input_topic['soc'], INPUT_QOS)
        self.latest: dict[str, dict] = {}     # sequence key -> parse_layout(...) of the last message
        self.received_at: dict[str, float] = {}   # sequence key -> time.perf_counter() at arrival
        self.plan_info: dict | None = None
        for key in SEQUENCES:
            self.create_subscription(Float64MultiArray, self.topic[key],
                                     lambda msg, key=key: self._on_sequence(key, msg), PLAN_QOS)
        self.create_subscription(String, self.info_topic, self._on_info, PLAN_QOS)
        # A deep response history: with several clients, answers to the others share it (docs/node.md).
        self.solve_client = self.create_client(Trigger, f'{planner}/solve', qos_profile=SERVICE_QOS)
        self.executor_ = SingleThreadedExecutor(context=self.context)
        self.executor_.add_node(self)

    def _on_sequence(self, key: str, msg: Float64MultiArray) -> None:
        self.latest[key] = parse_layout(msg)
        self.received_at[key] = time.perf_counter()

    def _on_info(self, msg: String) -> None:
        self.plan_info = json.loads(msg.data)

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor_.spin_once(timeout_sec=max(0.0, min(0.02, end - time.monotonic())))

    def wait_for_planner(self, timeout_s: float) -> bool:
        """Wait until the service is there and the planner's input subscriptions are matched."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if (self.solve_client.service_is_ready() and self._speed_pub.get_subscription_count() > 0
                    and self._soc_pub.get_subscription_count() > 0):
                return True
            self.spin_for(0.02)
        return False

    def publish_inputs(self, speed_mps: float, soc: float) -> None:
        self._speed_pub.publish(Float64(data=float(speed_mps)))
        self._soc_pub.publish(Float64(data=float(soc)))

    def call_solve(self, timeout_s: float) -> tuple[bool, dict] | None:
        """(success, reply dict), or None on time-out."""
        future = self.solve_client.call_async(Trigger.Request())
        spin_until_done(self.executor_, future, timeout_s)
        if not future.done():
            self.solve_client.remove_pending_request(future)
            return None
        response = future.result()
        return response.success, json.loads(response.message)

    def wait_for_plan(self, plan_id: int, timeout_s: float) -> bool:
        """Wait until every sequence of plan ``plan_id`` is received."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if all(self.latest.get(key, {}).get('plan_id') == plan_id for key in SEQUENCES):
                return True
            self.executor_.spin_once(timeout_sec=0.01)
        return False

    def request(self, speed_mps: float | None, soc: float | None, timeout_s: float = 60.0,
                attempts: int = 5) -> tuple[bool, dict] | None:
        """Publish the inputs (unless None), solve, wait for the setpoints; None on time-out.

        Inputs and the service call travel on different channels: if the reply shows the planner had not
        yet received the values sent, publish again and repeat (``attempts`` times).
        """
        for _ in range(attempts):
            if speed_mps is not None:
                self.publish_inputs(speed_mps, soc)
                self.spin_for(0.01)
            result = self.call_solve(timeout_s)
            if result is None:
                return None
            success, reply = result
            if speed_mps is None or (_same(speed_mps, reply.get('target_speed_mps'))
                                     and _same(soc, reply.get('soc0'))):
                break
            self.spin_for(0.1)
        if success and not self.wait_for_plan(reply['plan_id'], timeout_s):
            return None
        return success, reply

    def summary(self) -> str:
        lines = []
        for key, (topic, _unit) in SEQUENCES.items():
            seq = self.latest.get(key)
            if seq is None:
                lines.append(f'{self.topic[key]}: nothing received')
                continue
            v = seq['values']
            first = ', '.join(f'{x:.4g}' for x in v[:5])
            lines.append(f"{self.topic[key]}: plan {seq['plan_id']}, {seq['size']} samples every "
                         f"{seq['period_s']:g} s [{seq['unit']}], min {v.min():.4g}, max {v.max():.4g}, "
                         f'first: {first}{", ..." if v.size > 5 else ""}')
        return '\n'.join(lines)


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog='plan_client', description=__doc__.split('\n\n')[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    speed = ap.add_mutually_exclusive_group()
    speed.add_argument('--speed-kmh', type=float, help='target speed, km/h')
    speed.add_argument('--speed-mps', type=float, help='target speed, m/s')
    ap.add_argument('--soc', type=float, default=0.5, help='initial state of charge, fraction (default 0.5)')
    ap.add_argument('--no-publish', action='store_true',
                    help="don't publish target_speed/soc; solve for the planner's latest inputs")
    ap.add_argument('--node', default='/' + NODE_NAME, help='planner node name (default %(default)s)')
    ap.add_argument('--timeout', type=float, default=60.0, help='seconds to wait for the planner, its answer '
                    'and the setpoints (default 60)')
    ap.add_argument('--json-only', action='store_true', help='print only the JSON reply')
    return ap


def main(args=None) -> int:
    argv = sys.argv[1:] if args is None else list(args)
    ros_args = argv[argv.index('--ros-args'):] if '--ros-args' in argv else []
    opts = _parser().parse_args(argv[:len(argv) - len(ros_args)])
    if opts.no_publish:
        speed = None
    elif opts.speed_mps is not None:
        speed = opts.speed_mps
    elif opts.speed_kmh is not None:
        speed = opts.speed_kmh / 3.6
    else:
        _parser().error('give --speed-kmh or --speed-mps (or --no-publish)')
    rclpy.init(args=['plan_client'] + ros_args)
    client = PlanClient(opts.node)
    try:
        if not client.wait_for_planner(opts.timeout):
            print(f'no planner at {opts.node} (service {opts.node}/solve) after {opts.timeout:g} s; is it '
                  'running, in the same ROS_DOMAIN_ID?', file=sys.stderr)
            return EXIT_UNAVAILABLE
        result = client.request(speed, opts.soc, opts.timeout)
        if result is None:
            print(f'timed out after {opts.timeout:g} s waiting for the answer or the setpoints', file=sys.stderr)
            return EXIT_UNAVAILABLE
        success, reply = result
        print(json.dumps(reply, separators=(',', ':')))
        if not success:
            print(f"planner refused: {reply.get('error')}", file=sys.stderr)
            return EXIT_FAILED
        if not opts.json_only:
            print(client.summary())
        return EXIT_OK
    except (KeyboardInterrupt, ExternalShutdownException):
        return EXIT_UNAVAILABLE
    finally:
        client.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    raise SystemExit(main())
