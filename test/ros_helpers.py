"""Shared rclpy helpers for the node tests (real rclpy, real DDS, real solver; no mocks).

Every test gets its own rclpy Context, a ROS_DOMAIN_ID derived from the pytest process id, and a unique
namespace, so concurrent test runs on one machine do not see each other's planners.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import QoSProfile
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import Float64, Float64MultiArray, String
from std_srvs.srv import Trigger

from hev_cruise_planner.ros.vehicle_sim import STATE_FIELDS, STATE_QOS
from hev_cruise_planner.ros.wire import INPUT_QOS, NODE_NAME, PLAN_QOS, SEQUENCES, parse_layout

_counter = itertools.count()
# FastDDS on Linux: domain ids 0..101 keep the participant ports below the ephemeral range.
IN_PROCESS_DOMAIN_ID = 1 + os.getpid() % 50          # 1..50, this pytest process's in-process tests


def process_domain_id() -> int:
    """A fresh domain id in 51..101 for one test that starts processes."""
    return 51 + (os.getpid() + next(_counter)) % 51


def unique_namespace() -> str:
    return f'/t{os.getpid()}_{next(_counter)}'


def script(name: str) -> str:
    """A console script of the environment running the tests (never a hard-coded venv)."""
    return os.path.join(os.path.dirname(sys.executable), name)


def ros_env(domain_id: int, **extra) -> dict:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONUNBUFFERED='1')
    env.update(extra)
    return env


@contextlib.contextmanager
def ros_context(domain_id: int = IN_PROCESS_DOMAIN_ID):
    """An initialised rclpy Context, shut down afterwards."""
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain_id, signal_handler_options=SignalHandlerOptions.NO)
    try:
        yield ctx
    finally:
        rclpy.try_shutdown(context=ctx)


class Spinner:
    """An executor spinning some nodes in a background thread."""

    def __init__(self, ctx: Context, *nodes: Node):
        # Single-threaded, as the planner runs in production (node.run). (rclpy's MultiThreadedExecutor.shutdown()
        # destroys its guard condition without waiting for the callbacks still running on its thread pool; they
        # then fail with InvalidHandle, which rclpy prints at exit as "exception never retrieved".)
        self.executor = SingleThreadedExecutor(context=ctx)
        for node in nodes:
            self.executor.add_node(node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self):
        with contextlib.suppress(Exception):   # ExternalShutdownException at context shutdown
            self.executor.spin()

    def stop(self):
        self.executor.shutdown(timeout_sec=10.0)
        self.thread.join(timeout=10.0)


@contextlib.contextmanager
def node_starter(node_class, driver_class, ready_message: str | None = None):
    """Yield ``start(parameters, **node_kwargs) -> (node, driver)``: a ``node_class`` in a fresh namespace
    with ``parameters`` (a dict) as overrides, spun by a SingleThreadedExecutor (as in production), and a
    ``driver_class(ctx, namespace)`` for it (waited for with ``ready_message`` if given). ``start.ctx`` is
    the Context, ``start.spinner(node)`` the node's Spinner; everything started is closed in reverse order
    afterwards."""
    with ros_context() as ctx:
        started = []

        def start(parameters: dict, **node_kwargs):
            ns = unique_namespace()
            node = node_class(context=ctx, namespace=ns, **node_kwargs,
                              parameter_overrides=[Parameter(k, value=v) for k, v in parameters.items()])
            spinner = Spinner(ctx, node)
            driver = driver_class(ctx, ns)
            started.append((spinner, node, driver))
            if ready_message is not None:
                assert driver.wait_ready(), ready_message
            return node, driver
        start.ctx = ctx
        start.spinner = lambda node: next(spinner for spinner, started_node, _ in started if started_node is node)
        try:
            yield start
        finally:
            for spinner, node, driver in reversed(started):
                driver.close()
                spinner.stop()
                node.destroy_node()


def wait_until(predicate, timeout_s: float, period_s: float = 0.01) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(period_s)
    return bool(predicate())


class DriveRecorder(Node):
    """A driver's set speed, published every 0.2 s of wall time, and what a drive sends over the wire: the
    planner's plan_info, vehicle_sim's ``~/state`` (every sample) and the planner's /diagnostics (spun by a
    Spinner). Subclasses subscribe to more with ``self.deep`` (a queue of ``plan_depth``) and ``self._add``."""

    def __init__(self, ctx, ns, set_speed_mps: float, plan_depth: int):
        super().__init__('recorder', context=ctx)
        self.lock = threading.Lock()
        self.infos, self.states, self.diagnostics = [], [], []
        self.target_pub = self.create_publisher(Float64, f'{ns}/target_speed', INPUT_QOS)
        self.deep = QoSProfile(depth=plan_depth, reliability=PLAN_QOS.reliability, durability=PLAN_QOS.durability)
        self.create_subscription(String, f'{ns}/{NODE_NAME}/plan_info',
                                 lambda m: self._add(self.infos, json.loads(m.data)), self.deep)
        state_qos = QoSProfile(depth=10000, reliability=STATE_QOS.reliability, durability=STATE_QOS.durability)
        self.create_subscription(Float64MultiArray, f'{ns}/vehicle_sim/state',
                                 lambda m: self._add(self.states, np.asarray(m.data)), state_qos)
        name = f'{NODE_NAME}: {ns}/{NODE_NAME}'

        def on_diagnostics(msg):
            for status in msg.status:
                if status.name == name:
                    self._add(self.diagnostics, {kv.key: kv.value for kv in status.values})
        self.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics, 100)
        self.timer = self.create_timer(0.2, lambda: self.target_pub.publish(Float64(data=set_speed_mps)))

    def _add(self, where, item):
        with self.lock:
            where.append(item)

    def last(self, where):
        with self.lock:
            return where[-1] if where else None

    def sim_time(self) -> float:
        """vehicle_sim's time in its last ``~/state`` sample, s (-inf before the first)."""
        state = self.last(self.states)
        return -math.inf if state is None else float(state[STATE_FIELDS.index('t_s')])


class Driver(Node):
    """The test's side of the wire: publishes inputs, calls ~/solve, records every plan message.

    Spun by its own :class:`Spinner`; every method here is called from the test thread.
    """

    def __init__(self, ctx: Context, namespace: str, node_name: str = 'driver', subscribe: bool = True):
        super().__init__(node_name, context=ctx)
        self.planner = f'{namespace}/{NODE_NAME}'
        self.speed_pub = self.create_publisher(Float64, f'{namespace}/target_speed', INPUT_QOS)
        self.soc_pub = self.create_publisher(Float64, f'{namespace}/soc', INPUT_QOS)
        self.lock = threading.Lock()
        self.messages = {key: [] for key in SEQUENCES}   # key -> [(parse_layout dict, raw msg)]
        self.infos = []
        if subscribe:
            for key, (topic, _unit) in SEQUENCES.items():
                self.create_subscription(Float64MultiArray, f'{namespace}/{topic}',
                                         lambda msg, key=key: self._record(key, msg), PLAN_QOS)
            self.create_subscription(String, f'{self.planner}/plan_info', self._on_info, PLAN_QOS)
        self.solve_client = self.create_client(Trigger, f'{self.planner}/solve')
        self.params = AsyncParameterClient(self, self.planner)
        self.spinner = Spinner(ctx, self)

    def _record(self, key, msg):
        with self.lock:
            self.messages[key].append((parse_layout(msg), msg))

    def _on_info(self, msg):
        with self.lock:
            self.infos.append(json.loads(msg.data))

    def count(self) -> int:
        """Plan messages received so far (all topics)."""
        with self.lock:
            return sum(len(v) for v in self.messages.values()) + len(self.infos)

    def latest(self, key):
        with self.lock:
            return self.messages[key][-1][0] if self.messages[key] else None

    def wait_ready(self, timeout_s: float = 20.0) -> bool:
        return wait_until(lambda: self.solve_client.service_is_ready()
                          and self.speed_pub.get_subscription_count() > 0
                          and self.soc_pub.get_subscription_count() > 0
                          and self.params.services_are_ready(), timeout_s)

    def publish_inputs(self, speed_mps=None, soc=None) -> None:
        """Publish (reliable, matched first). Inputs and ~/solve travel on different channels: callers
        wait for a condition (the node's latest inputs, or the reply's target) rather than a time."""
        if speed_mps is not None:
            self.speed_pub.publish(Float64(data=float(speed_mps)))
        if soc is not None:
            self.soc_pub.publish(Float64(data=float(soc)))

    def mark(self) -> dict:
        """Number of messages received so far on each plan topic (for :meth:`since`)."""
        with self.lock:
            return {**{key: len(v) for key, v in self.messages.items()}, 'info': len(self.infos)}

    def since(self, mark: dict) -> dict:
        """Plan ids received on each plan topic after ``mark``."""
        with self.lock:
            out = {key: [m[0]['plan_id'] for m in v[mark[key]:]] for key, v in self.messages.items()}
            out['info'] = [i['plan_id'] for i in self.infos[mark['info']:]]
        return out

    def call_async(self):
        return self.solve_client.call_async(Trigger.Request())

    def solve(self, timeout_s: float = 60.0) -> tuple[bool, dict]:
        """Call ~/solve and wait for the answer; (success, reply dict)."""
        future = self.call_async()
        assert wait_until(future.done, timeout_s), 'no answer from ~/solve'
        response = future.result()
        return response.success, json.loads(response.message)   # strict JSON: json.loads must accept it

    def wait_for_plan(self, plan_id: int, timeout_s: float = 10.0) -> dict:
        """Every sequence and the plan_info of plan ``plan_id``."""
        def have():
            with self.lock:
                return (all(v and v[-1][0]['plan_id'] == plan_id for v in self.messages.values())
                        and self.infos and self.infos[-1]['plan_id'] == plan_id)
        assert wait_until(have, timeout_s), f'plan {plan_id} not received on all topics'
        with self.lock:
            out = {key: v[-1][0] for key, v in self.messages.items()}
            out['info'] = self.infos[-1]
            out['raw'] = {key: v[-1][1] for key, v in self.messages.items()}
        return out

    def set_parameters(self, timeout_s: float = 30.0, **values):
        """Through the planner's parameter services; one SetParametersResult per parameter."""
        future = self.params.set_parameters([Parameter(k, value=v) for k, v in values.items()])
        assert wait_until(future.done, timeout_s), 'no answer from set_parameters'
        return future.result().results

    def set_parameters_atomically(self, timeout_s: float = 120.0, **values):
        """All or nothing, through the planner's set_parameters_atomically service; one SetParametersResult."""
        future = self.params.set_parameters_atomically([Parameter(k, value=v) for k, v in values.items()])
        assert wait_until(future.done, timeout_s), 'no answer from set_parameters_atomically'
        return future.result().result

    def get_parameters(self, *names, timeout_s: float = 10.0) -> dict:
        future = self.params.get_parameters(list(names))
        assert wait_until(future.done, timeout_s), 'no answer from get_parameters'
        return {n: parameter_value_to_python(v) for n, v in zip(names, future.result().values)}

    def close(self):
        self.spinner.stop()
        self.destroy_node()


# --- processes ----------------------------------------------------------------------------------------

class NodeProcess:
    """A planner (or any ROS) process in its own session, stopped by a signal to its pid."""

    def __init__(self, argv: list[str], env: dict, cwd: str | None = None):
        self.proc = subprocess.Popen(argv, env=env, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True, start_new_session=True)

    def stop(self, sig=signal.SIGINT, timeout_s: float = 20.0) -> tuple[int, str, str]:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            out, err = self.proc.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            out, err = self.proc.communicate()
            raise AssertionError(f'process did not exit after {sig!r}; stderr:\n{err}') from None
        return self.proc.returncode, out, err

    def kill(self):
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.communicate()
