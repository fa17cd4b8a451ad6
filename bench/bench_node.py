#!/usr/bin/env python3
"""Benchmark of the planner node over real DDS, from an ordinary rclpy client, next to a do-nothing node.

    python bench/bench_node.py                    # 1000 requests to the planner and to the do-nothing node
    python bench/bench_node.py --rclpy-defaults --timed   # the client on rclpy's default QoS; the node timed
    python bench/bench_node.py --requests 100 --mode fixed
    python bench/bench_node.py --clients 5 --requests 400   # 5 client processes at once: lost answers
    python bench/bench_node.py --client-wait both           # rclpy's wait and a plain spin_once loop, in one run

The client is what a new user writes: publish ``target_speed`` and ``soc`` a few times (``--publishes``),
call ``~/solve`` with ``call_async`` + ``rclpy.spin_until_future_complete``, back to back, alternating
between two targets (58 and 62 km/h by default), and wait for the last setpoint message of each plan.
``--client-wait loop`` waits for the reply with :func:`hev_cruise_planner.ros.client.spin_until_done` instead (a
``spin_once`` loop: rclpy 7.1's ``spin_until_future_complete`` costs more at every call a client has made, see
there), ``both`` runs the two kinds of client in turn against both nodes in the same run. It measures

- response: request sent -> reply received (what the issue's bound is about);
- round trip: request sent -> the reply and the last of the six setpoint messages of that plan received;
- solve: ``solve_time_s`` of the reply (the core's own time).

The same client measures a do-nothing node with the same interface (same topics, QoS, service and message
sizes; it answers at once with a constant plan) in the same run, one request to each in turn so that the
machine's load falls on both alike: the ratio and the difference of the medians are the node's cost over
the bare middleware (on a loaded machine only these within-run figures mean anything). Both nodes run as
separate processes (own ROS_DOMAIN_ID, LOCALHOST discovery). ``--clients K`` starts K client processes
against one planner at once and counts the answers that never came (time-out ``--timeout``). Not a test:
it asserts nothing about speed.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shlex
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile
from std_msgs.msg import Float64, Float64MultiArray, String
from std_srvs.srv import Trigger

from hev_cruise_planner import jsonio
from hev_cruise_planner.kinds import Mode
from hev_cruise_planner.planning.periodic import PERIODIC_HORIZON_S
from hev_cruise_planner.ros.client import spin_until_done
from hev_cruise_planner.ros.wire import (
    INPUT_QOS,
    NODE_NAME,
    PLAN_INFO_TOPIC,
    PLAN_QOS,
    SEQUENCES,
    SERVICE_QOS,
    SOLVE_SERVICE,
    parse_layout,
    to_multiarray,
)


class NullPlanner(Node):
    """The planner's interface doing no work: answers ~/solve at once with a constant plan of ``samples``
    samples on every sequence topic (same QoS, same message sizes)."""

    def __init__(self, samples: int, period_s: float):
        super().__init__(NODE_NAME)
        self.target = self.soc = None
        self.create_subscription(Float64, 'target_speed', lambda m: setattr(self, 'target', m.data), INPUT_QOS)
        self.create_subscription(Float64, 'soc', lambda m: setattr(self, 'soc', m.data), INPUT_QOS)
        self.pubs = {key: self.create_publisher(Float64MultiArray, topic, PLAN_QOS)
                     for key, (topic, _unit) in SEQUENCES.items()}
        self.info_pub = self.create_publisher(String, PLAN_INFO_TOPIC, PLAN_QOS)
        self.create_service(Trigger, SOLVE_SERVICE, self.on_solve, qos_profile=SERVICE_QOS)
        self.values = np.zeros(samples)
        self.period_s = period_s
        self.plan_id = 0
        self.get_logger().info('ready')

    def on_solve(self, request, response):
        self.plan_id += 1
        stamp = self.get_clock().now().nanoseconds
        for key, (_topic, unit) in SEQUENCES.items():
            self.pubs[key].publish(to_multiarray(self.values, self.period_s, self.plan_id, unit, stamp))
        info = {'plan_id': self.plan_id, 'target_speed_mps': self.target, 'soc0': self.soc, 'solve_time_s': 0.0}
        text = jsonio.dumps(info)
        self.info_pub.publish(String(data=text))
        response.success, response.message = True, text
        return response


TIMING_PREFIX = 'timing: '
STAGES = (('hand-off (callback -> worker starts the job)', 'handoff'),
          ('job (solve, resampling, messages built)', 'job'),
          ('solve inside the job (solve_time_s)', 'solve'),
          ('wake (job done -> callback resumed)', 'wake'),
          ('publish the 7 plan messages', 'publish_plan'),
          ('publish diagnostics', 'publish_diag'),
          ('rest of the callback (the reply built)', 'rest'),
          ('in the callback, in all', 'total'))
AFTER_REPLY = ('after the reply: log, health, diagnostics', 'after_reply')


def serve_timed() -> int:
    """The planner node itself (the console script's class and runner), with its ~/solve callback timed
    from outside: the job, the worker's hand-off and wake-up, each publication (one stderr line
    ``timing: {json}`` per request). Nothing the node does is changed; the wrappers only read the clock."""
    from rclpy.exceptions import ParameterException
    from rclpy.publisher import Publisher

    from hev_cruise_planner.ros import jobs, parameters
    from hev_cruise_planner.ros import node as node_module
    from hev_cruise_planner.ros.runner import run
    clock = time.perf_counter
    now: dict = {}
    plain_publish, plain_job = Publisher.publish, jobs.plan_job

    def publish(self, msg):
        t = clock()
        plain_publish(self, msg)
        key = 'publish_plan' if isinstance(msg, (Float64MultiArray, String)) else 'publish_diag'
        now[key] = now.get(key, 0.0) + clock() - t

    def plan_job(*args, **kwargs):
        now['job_start'] = clock()
        outcome = plain_job(*args, **kwargs)
        now['job_end'] = clock()
        return outcome
    Publisher.publish, jobs.plan_job = publish, plan_job

    class Timed(node_module.CruisePlannerNode):
        async def _on_solve(self, request, response):
            now.clear()
            now['enter'] = clock()
            response = await super()._on_solve(request, response)
            end = clock()
            if 'job_end' in now and 'resume' in now:
                info = json.loads(response.message)
                out = {'handoff': now['job_start'] - now['enter'], 'job': now['job_end'] - now['job_start'],
                       'solve': info.get('solve_time_s') or 0.0, 'wake': now['resume'] - now['job_end'],
                       'publish_plan': now.get('publish_plan', 0.0), 'publish_diag': now.get('publish_diag', 0.0),
                       'total': end - now['enter']}
                out['rest'] = end - now['resume'] - out['publish_plan'] - out['publish_diag']
                sys.stderr.write(TIMING_PREFIX + json.dumps(out) + '\n')
                sys.stderr.flush()
            return response

        def _publish_outcome(self, *args, **kwargs):
            now['resume'] = clock()
            return super()._publish_outcome(*args, **kwargs)

        def _report_outcome(self, *args, **kwargs):
            t = clock()
            plain_publish_diag = now.get('publish_diag', 0.0)
            super()._report_outcome(*args, **kwargs)
            if args[-1] is True:                             # a ~/solve request's report, after its reply
                sys.stderr.write(TIMING_PREFIX + json.dumps({'after_reply': clock() - t}) + '\n')
                sys.stderr.flush()
            now['publish_diag'] = plain_publish_diag
    return run(Timed, 'planner', start_errors=(parameters.ConfigError, ParameterException))


class OrdinaryClient(Node):
    """Publishes the inputs, calls ~/solve with rclpy.spin_until_future_complete, records the setpoints."""

    def __init__(self, namespace: str, name: str = 'bench_client', context=None, wait: str = 'rclpy'):
        super().__init__(name, context=context)
        self.wait = wait                  # 'rclpy': rclpy.spin_until_future_complete; 'loop': spin_until_done
        planner = f'{namespace}/{NODE_NAME}'
        # rclpy's defaults: depth 10, reliable, volatile (they match the node's QoS) and the services profile
        input_qos, plan_qos = (10, 10) if self.rclpy_defaults else (INPUT_QOS, PLAN_QOS)
        self.speed_pub = self.create_publisher(Float64, f'{namespace}/target_speed', input_qos)
        self.soc_pub = self.create_publisher(Float64, f'{namespace}/soc', input_qos)
        self.client = (self.create_client(Trigger, f'{planner}/solve') if self.rclpy_defaults
                       else self.create_client(Trigger, f'{planner}/solve', qos_profile=self.qos))
        self.arrivals: dict[str, tuple[int, float]] = {}
        for key, (topic, _unit) in SEQUENCES.items():
            self.create_subscription(Float64MultiArray, f'{namespace}/{topic}',
                                     lambda msg, key=key: self._on_sequence(key, msg), plan_qos)
        self.executor_ = SingleThreadedExecutor(context=context)
        self.executor_.add_node(self)

    qos = SERVICE_QOS
    rclpy_defaults = False

    def _on_sequence(self, key, msg):
        self.arrivals[key] = (parse_layout(msg)['plan_id'], time.perf_counter())

    def wait_ready(self, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if (self.client.service_is_ready() and self.speed_pub.get_subscription_count() > 0
                    and self.soc_pub.get_subscription_count() > 0):
                return True
            self.executor_.spin_once(timeout_sec=0.05)
        return False

    def request(self, speed_mps: float, soc: float, publishes: int, timeout_s: float):
        """-> (response_s, round_trip_s or None, reply dict) or None if no answer within timeout_s."""
        for _ in range(publishes):
            self.speed_pub.publish(Float64(data=speed_mps))
            self.soc_pub.publish(Float64(data=soc))
        t0 = time.perf_counter()
        future = self.client.call_async(Trigger.Request())
        if self.wait == 'loop':
            spin_until_done(self.executor_, future, timeout_s)
        else:
            rclpy.spin_until_future_complete(self, future, executor=self.executor_, timeout_sec=timeout_s)
        if not future.done():
            self.client.remove_pending_request(future)
            return None
        t_reply = time.perf_counter()
        reply = json.loads(future.result().message)
        last = None
        if future.result().success:
            plan_id = reply['plan_id']
            deadline = time.monotonic() + timeout_s
            while time.monotonic() < deadline:
                if all(self.arrivals.get(k, (None,))[0] == plan_id for k in SEQUENCES):
                    last = max([t_reply] + [self.arrivals[k][1] for k in SEQUENCES])
                    break
                self.executor_.spin_once(timeout_sec=0.01)
        return t_reply - t0, (None if last is None else last - t0), reply


def stats_ms(values) -> dict:
    v = np.asarray(values, dtype=float) * 1e3
    return {'median': float(np.median(v)), 'p90': float(np.percentile(v, 90)), 'p99': float(np.percentile(v, 99)),
            'max': float(v.max()), 'over_50ms': int(np.sum(v > 50)), 'over_150ms': int(np.sum(v > 150))}


def drive(namespace: str, requests: int, speeds_kmh, soc: float, publishes: int, timeout_s: float,
          name: str = 'bench_client', context=None, wait: str = 'rclpy') -> dict:
    """Run the ordinary client against the node in ``namespace`` (rclpy already initialised)."""
    return drive_alternating([(namespace, wait)], requests, speeds_kmh, soc, publishes, timeout_s, name,
                             context)[(namespace, wait)]


def drive_alternating(targets, requests: int, speeds_kmh, soc: float, publishes: int, timeout_s: float,
                      name: str = 'bench_client', context=None) -> dict:
    """One client per (namespace, wait) of ``targets`` against the node in that namespace, one request of each in
    turn (so that the machine's load falls on all of them alike); (namespace, wait) -> results."""
    clients = {(ns, wait): OrdinaryClient(ns, f'{name}_{k}', context, wait) for k, (ns, wait) in enumerate(targets)}
    results = {key: {'response': [], 'round_trip': [], 'solve': [], 'lost': 0, 'stale_target': 0} for key in clients}
    try:
        for (ns, _wait), client in clients.items():
            if not client.wait_ready(60.0):
                raise SystemExit(f'no node at {ns}')
            for _ in range(3):                        # warm-up: inputs in place, both targets solved once
                for v in speeds_kmh:
                    client.request(v / 3.6, soc, publishes, timeout_s)
        for i in range(requests):
            v = speeds_kmh[i % len(speeds_kmh)] / 3.6
            for key, client in clients.items():
                out = results[key]
                result = client.request(v, soc, publishes, timeout_s)
                if result is None:
                    out['lost'] += 1
                    continue
                resp_s, rt_s, reply = result
                out['response'].append(resp_s)
                if rt_s is not None:
                    out['round_trip'].append(rt_s)
                if reply.get('solve_time_s') is not None:
                    out['solve'].append(reply['solve_time_s'])
                got = reply.get('target_speed_mps')
                if got is None or not math.isclose(got, v, rel_tol=1e-9):
                    out['stale_target'] += 1
        return results
    finally:
        for client in clients.values():
            client.destroy_node()


def start_process(argv, domain: int, ready_text: str, timeout_s: float = 60.0, timings: list | None = None):
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONUNBUFFERED='1')
    proc = subprocess.Popen(argv, env=env, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True,
                            start_new_session=True)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        if ready_text in line:
            # Keep reading (one log line per plan): a full pipe would block the node's logging.
            def drain():
                for text in proc.stderr:
                    if timings is not None and text.startswith(TIMING_PREFIX):
                        timings.append(json.loads(text[len(TIMING_PREFIX):]))
            threading.Thread(target=drain, daemon=True).start()
            return proc
        if not line and proc.poll() is not None:
            raise SystemExit(f'{argv[0]} exited with {proc.returncode}')
    raise SystemExit(f'{argv[0]} not ready after {timeout_s} s')


def stop_process(proc) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def print_table(title: str, result: dict) -> None:
    print(title)
    print(f"  {'ms':<34}{'median':>9}{'p90':>9}{'p99':>9}{'max':>9}{'>50ms':>7}{'>150ms':>7}")
    for label, key in (('response (request -> reply)', 'response'), ('round trip (-> last setpoint)', 'round_trip'),
                       ('solve (solve_time_s)', 'solve')):
        if result[key]:
            s = stats_ms(result[key])
            print(f'  {label:<34}{s["median"]:9.1f}{s["p90"]:9.1f}{s["p99"]:9.1f}{s["max"]:9.1f}'
                  f'{s["over_50ms"]:7d}{s["over_150ms"]:7d}')
    print(f"  answered {len(result['response'])}, lost (no answer in time) {result['lost']}, "
          f"answered for an older target {result['stale_target']}")
    if len(result['response']) >= 200:
        first, last = (np.median(np.asarray(r) * 1e3) for r in (result['response'][:100], result['response'][-100:]))
        print(f'  response median of the first 100 requests {first:.1f} ms, of the last 100 {last:.1f} ms')


def print_stages(timings, requests: int) -> None:
    """The stages of the last ``requests`` ~/solve callbacks, and of their reports after the reply."""
    callbacks = [t for t in timings if 'total' in t][-requests:]
    after = [t for t in timings if 'after_reply' in t][-requests:]
    print(f'inside the planner node, its ~/solve callback ({len(callbacks)} requests, the last ones):')
    print(f"  {'ms (the means add up, the medians need not)':<46}{'mean':>9}{'median':>9}{'p99':>9}{'max':>9}")
    for (label, key), rows in [*((stage, callbacks) for stage in STAGES), (AFTER_REPLY, after)]:
        if rows:
            v = np.asarray([t[key] for t in rows]) * 1e3
            print(f'  {label:<46}{v.mean():9.2f}{np.median(v):9.2f}{np.percentile(v, 99):9.2f}{v.max():9.2f}')


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--requests', type=int, default=1000)
    ap.add_argument('--speeds-kmh', type=float, nargs='+', default=[58.0, 62.0])
    ap.add_argument('--soc', type=float, default=0.5)
    ap.add_argument('--mode', choices=[str(m) for m in Mode], default=str(Mode.FREE))
    ap.add_argument('--period', type=float, default=0.1, help='setpoint_period_s (default 0.1)')
    ap.add_argument('--publishes', type=int, default=3, help='input publications before each call (default 3)')
    ap.add_argument('--clients', type=int, default=1, help='client processes at once (default 1)')
    ap.add_argument('--no-null', action='store_true', help='skip the do-nothing node')
    ap.add_argument('--rclpy-defaults', action='store_true',
                    help="the client on rclpy's default QoS (depth 10) for its publishers, subscriptions and client")
    ap.add_argument('--timed', action='store_true',
                    help='run the planner node with its ~/solve callback timed from outside (where the time goes)')
    ap.add_argument('--client-wait', choices=('rclpy', 'loop', 'both'), default='rclpy',
                    help="how the client waits for the reply: rclpy.spin_until_future_complete (default, what a "
                         "new user writes), a spin_once loop (hev_cruise_planner.ros.client.spin_until_done), or "
                         "both kinds of client in turn in one run")
    ap.add_argument('--client-depth', type=int, default=SERVICE_QOS.depth,
                    help=f'response history depth of the clients (default {SERVICE_QOS.depth}; rclpy default 10)')
    ap.add_argument('--planner-cmd', type=shlex.split, metavar='COMMAND',
                    help='command that starts the planner instead of the planner console script (e.g. another '
                         'version: python -m some.module); it must log a line containing "ready:"')
    ap.add_argument('--domain-id', type=int, default=90 + os.getpid() % 10, help='ROS_DOMAIN_ID (90..99)')
    ap.add_argument('--timeout', type=float, default=10.0, help='seconds before a request counts as lost')
    # internal: the do-nothing node, and one client process of --clients
    ap.add_argument('--serve-null', type=int, metavar='SAMPLES', help=argparse.SUPPRESS)
    ap.add_argument('--client-of', metavar='NAMESPACE', help=argparse.SUPPRESS)
    ap.add_argument('--serve-timed', action='store_true', help=argparse.SUPPRESS)
    argv = sys.argv[1:] if argv is None else list(argv)
    if '--ros-args' in argv:
        argv = argv[:argv.index('--ros-args')]
    opts = ap.parse_args(argv)

    if opts.serve_timed:
        return serve_timed()
    if opts.serve_null is not None:
        from hev_cruise_planner.ros.runner import run
        return run(lambda: NullPlanner(opts.serve_null, opts.period), 'null_planner')
    OrdinaryClient.qos = QoSProfile(depth=opts.client_depth, history=SERVICE_QOS.history,
                                    reliability=SERVICE_QOS.reliability, durability=SERVICE_QOS.durability)
    OrdinaryClient.rclpy_defaults = opts.rclpy_defaults
    waits = ['rclpy', 'loop'] if opts.client_wait == 'both' else [opts.client_wait]
    if opts.clients > 1 and len(waits) > 1:
        ap.error('--clients K takes one --client-wait (rclpy or loop)')
    if opts.client_of is not None:
        rclpy.init()
        try:
            result = drive(opts.client_of, opts.requests, opts.speeds_kmh, opts.soc, opts.publishes, opts.timeout,
                           name=f'bench_client_{os.getpid()}', wait=waits[0])
            print(json.dumps(result))
        finally:
            rclpy.try_shutdown()
        return 0

    os.environ.update(ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_DOMAIN_ID=str(opts.domain_id))
    horizon = PERIODIC_HORIZON_S[Mode(opts.mode)]
    samples = math.floor(horizon / opts.period + 1e-9) + 1
    bindir = os.path.dirname(sys.executable)
    print(f'planner node benchmark: mode {opts.mode}, targets {opts.speeds_kmh} km/h alternating, SOC {opts.soc:g}, '
          f'{samples} samples x {len(SEQUENCES)} topics, {opts.requests} requests per client, {opts.clients} '
          f'client(s), inputs published {opts.publishes}x before each call, {os.cpu_count()} CPUs, client QoS '
          f'{"rclpy defaults" if opts.rclpy_defaults else "the node" + chr(39) + "s"}, load average '
          f'{" ".join(f"{x:.2f}" for x in os.getloadavg())}')
    ns = f'/bench{os.getpid()}'
    t0 = time.perf_counter()
    planner_cmd = opts.planner_cmd or ([sys.executable, os.path.abspath(__file__), '--serve-timed'] if opts.timed
                                       else [os.path.join(bindir, 'planner')])
    timings: list = []
    planner = start_process([*planner_cmd, '--ros-args', '-r', f'__ns:={ns}', '-p',
                             f'mode:={opts.mode}', '-p', f'setpoint_period_s:={opts.period!r}'],
                            opts.domain_id, 'ready:', timings=timings)
    print(f'planner start-up to its ready line: {(time.perf_counter() - t0) * 1e3:.0f} ms')
    try:
        if opts.clients > 1:
            procs = [subprocess.Popen([sys.executable, __file__, '--client-of', ns, '--requests', str(opts.requests),
                                       '--publishes', str(opts.publishes), '--timeout', str(opts.timeout),
                                       '--soc', str(opts.soc), '--client-depth', str(opts.client_depth),
                                       '--client-wait', waits[0],
                                       '--speeds-kmh', *map(str, opts.speeds_kmh)],
                                      stdout=subprocess.PIPE, text=True) for _ in range(opts.clients)]
            results = [json.loads(p.communicate()[0].strip().splitlines()[-1]) for p in procs]
            merged = {k: sum((r[k] for r in results), [] if isinstance(results[0][k], list) else 0)
                      for k in results[0]}
            print_table(f'planner, {opts.clients} clients at once, client response depth {opts.client_depth}', merged)
            return 0
        if opts.no_null:
            rclpy.init()
            try:
                alone = drive_alternating([(ns, w) for w in waits], opts.requests, opts.speeds_kmh, opts.soc,
                                          opts.publishes, opts.timeout)
            finally:
                rclpy.try_shutdown()
            for w in waits:
                print_table(f'planner, client wait {w}', alone[(ns, w)])
            return 0
        null_ns = f'/null{os.getpid()}'
        null = start_process([sys.executable, __file__, '--serve-null', str(samples), '--period', repr(opts.period),
                              '--ros-args', '-r', f'__ns:={null_ns}'], opts.domain_id, 'ready')
        try:
            rclpy.init()
            try:
                both = drive_alternating([(n, w) for w in waits for n in (ns, null_ns)], opts.requests,
                                         opts.speeds_kmh, opts.soc, opts.publishes, opts.timeout)
            finally:
                rclpy.try_shutdown()
        finally:
            stop_process(null)
    finally:
        stop_process(planner)
    for w in waits:
        result, null_result = both[(ns, w)], both[(null_ns, w)]
        how = ('rclpy.spin_until_future_complete' if w == 'rclpy'
               else 'a spin_once loop, hev_cruise_planner.ros.client.spin_until_done')
        print(f'client wait {w}: {how}')
        print_table('planner', result)
        print_table('do-nothing node (same interface), requests alternating with the planner\'s', null_result)
        for key, label in (('response', 'response'), ('round_trip', 'round trip')):
            if result[key] and null_result[key]:
                print(f'  median {label}: planner / do-nothing '
                      f'{np.median(result[key]) / np.median(null_result[key]):.2f}, planner - do-nothing '
                      f'{(np.median(result[key]) - np.median(null_result[key])) * 1e3:.1f} ms')
    if timings:
        print_stages(timings, len(waits) * opts.requests)
    print(f'load average at the end {" ".join(f"{x:.2f}" for x in os.getloadavg())}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
