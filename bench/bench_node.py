#!/usr/bin/env python3
"""Benchmark of the planner node over real DDS: start-up time and ~/solve round trips.

    python bench/bench_node.py                   # 50 requests, free mode, 20 km/h
    python bench/bench_node.py --long            # 500 requests
    python bench/bench_node.py --mode fixed --speed-kmh 60 --repeats 100

Starts the ``planner`` console script of this Python environment as a subprocess (own ROS_DOMAIN_ID,
LOCALHOST discovery, a unique namespace), then measures

- start-up: process start -> ``~/solve`` available and the input topics matched (includes discovery);
- round trip: ``~/solve`` request sent -> the reply and the last of the four setpoint messages of that plan
  received (what a controller waits for);
- solve: ``solve_time_s`` of the reply (the core's own time), and round trip minus solve (ROS overhead:
  service, resampling, four messages, JSON).

Not a test: it asserts nothing about speed. Prints a table in milliseconds.
"""

from __future__ import annotations

import argparse
import os
import signal
import statistics
import subprocess
import sys
import time

import numpy as np
import rclpy

from hev_cruise_planner.client import PlanClient
from hev_cruise_planner.node import NODE_NAME, SEQUENCES


def _stats(values_s) -> list[str]:
    v = np.asarray(values_s) * 1e3
    return [f'{statistics.median(v):9.1f}', f'{np.percentile(v, 90):9.1f}', f'{np.percentile(v, 99):9.1f}',
            f'{v.min():9.1f}', f'{v.max():9.1f}']


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--repeats', type=int, default=50, help='number of ~/solve requests (default 50)')
    ap.add_argument('--long', action='store_true', help='500 requests')
    ap.add_argument('--speed-kmh', type=float, default=20.0)
    ap.add_argument('--soc', type=float, default=0.5)
    ap.add_argument('--mode', choices=('free', 'fixed'), default='free')
    ap.add_argument('--period', type=float, default=0.1, help='setpoint_period_s (default 0.1)')
    ap.add_argument('--domain-id', type=int, default=90 + os.getpid() % 10, help='ROS_DOMAIN_ID (90..99)')
    ap.add_argument('--timeout', type=float, default=60.0)
    opts = ap.parse_args(argv)
    repeats = 500 if opts.long else opts.repeats

    env = dict(os.environ, ROS_DOMAIN_ID=str(opts.domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    os.environ.update(ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    namespace = f'/bench{os.getpid()}'
    planner_exe = os.path.join(os.path.dirname(sys.executable), 'planner')
    rclpy.init(domain_id=opts.domain_id)
    client = PlanClient(f'{namespace}/{NODE_NAME}', node_name='bench_client')
    t_start = time.perf_counter()
    proc = subprocess.Popen([planner_exe, '--ros-args', '-r', f'__ns:={namespace}', '-p', f'mode:={opts.mode}',
                             '-p', f'setpoint_period_s:={opts.period!r}', '--log-level', 'warn'],
                            env=env, start_new_session=True)
    try:
        if not client.wait_for_planner(opts.timeout):
            print('planner did not come up', file=sys.stderr)
            return 2
        startup_s = time.perf_counter() - t_start
        speed = opts.speed_kmh / 3.6
        first = client.request(speed, opts.soc, opts.timeout)     # inputs in place, solvers warm
        if first is None or not first[0]:
            print(f'first request failed: {first}', file=sys.stderr)
            return 1
        round_trips, solves = [], []
        for _ in range(repeats):
            t0 = time.perf_counter()
            result = client.call_solve(opts.timeout)
            if result is None or not result[0]:
                print(f'request failed: {result}', file=sys.stderr)
                return 1
            t_reply = time.perf_counter()
            reply = result[1]
            if not client.wait_for_plan(reply['plan_id'], opts.timeout):
                print('setpoints not received', file=sys.stderr)
                return 1
            t_last = max([t_reply] + [client.received_at[key] for key in SEQUENCES])
            round_trips.append(t_last - t0)
            solves.append(reply['solve_time_s'])
        rt, sv = np.asarray(round_trips), np.asarray(solves)
        n = first[1]['num_samples']
        print(f"planner node benchmark: mode {opts.mode}, {opts.speed_kmh:g} km/h, SOC {opts.soc:g}, "
              f"strategy {first[1]['strategy']}, {n} samples x 4 topics every {opts.period:g} s, "
              f'{repeats} requests, {os.cpu_count()} CPUs')
        print(f'start-up to ready (process start -> service and topics discovered): {startup_s * 1e3:.0f} ms')
        print(f"{'ms':<34}{'median':>9}{'p90':>9}{'p99':>9}{'min':>9}{'max':>9}")
        for label, values in (('round trip (request -> last msg)', rt), ('solve (solve_time_s)', sv),
                              ('overhead (round trip - solve)', rt - sv)):
            print(f'{label:<34}' + ''.join(_stats(values)))
        return 0
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
        client.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    sys.exit(main())
