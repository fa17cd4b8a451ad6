#!/usr/bin/env python3
"""Stress test of clean exits: start the planner N times, signal each at a random moment of a solve.

    python bench/stress_signals.py                 # 50 processes, SIGINT and SIGTERM alternating
    python bench/stress_signals.py --processes 20 --signal TERM

Each process: wait for its "ready:" line, publish a slow request's inputs (10 km/h, 30 points per phase,
a new target each time so the solve is cold), call ~/solve, sleep a random 0..--max-delay s, send the signal
to the process, and record its exit status, the time from signal to exit, and whether stderr holds a
traceback. Prints one line per process and a summary; exit status 1 if any exit was not clean (status 0,
no traceback) or took more than 2 s. Not part of the suite (the suite runs four repetitions).
"""

from __future__ import annotations

import argparse
import os
import random
import signal
import subprocess
import sys
import time

import rclpy
from std_msgs.msg import Float64
from std_srvs.srv import Trigger

from hev_cruise_planner.ros.wire import INPUT_QOS, NODE_NAME, SERVICE_QOS


def one(i: int, sig: signal.Signals, max_delay_s: float, domain: int) -> dict:
    ns = f'/stress{os.getpid()}_{i}'
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONUNBUFFERED='1')
    exe = os.path.join(os.path.dirname(sys.executable), 'planner')
    proc = subprocess.Popen([exe, '--ros-args', '-r', f'__ns:={ns}', '-p', 'nodes_per_phase:=30'], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True)
    err = []
    while True:
        line = proc.stderr.readline()
        err.append(line)
        if 'ready:' in line or (not line and proc.poll() is not None):
            break
    node = rclpy.create_node(f'stress_{i}', namespace=ns)
    speed = node.create_publisher(Float64, 'target_speed', INPUT_QOS)
    soc = node.create_publisher(Float64, 'soc', INPUT_QOS)
    client = node.create_client(Trigger, f'{ns}/{NODE_NAME}/solve', qos_profile=SERVICE_QOS)
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and not (client.service_is_ready() and speed.get_subscription_count()
                                              and soc.get_subscription_count()):
        rclpy.spin_once(node, timeout_sec=0.05)
    v = (10.0 + 0.37 * (i % 7)) / 3.6
    speed.publish(Float64(data=v))
    soc.publish(Float64(data=0.5))
    rclpy.spin_once(node, timeout_sec=0.02)
    client.call_async(Trigger.Request())
    delay = random.uniform(0.0, max_delay_s)
    time.sleep(delay)
    t0 = time.monotonic()
    proc.send_signal(sig)
    try:
        _out, rest = proc.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        _out, rest = proc.communicate()
    exit_s = time.monotonic() - t0
    node.destroy_node()
    text = ''.join(err) + rest
    return {'rc': proc.returncode, 'exit_s': exit_s, 'delay_s': delay, 'traceback': 'Traceback' in text,
            'during_solve': 'during a solve' in text, 'tail': text.strip().splitlines()[-1:] if text.strip() else []}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--processes', type=int, default=50)
    ap.add_argument('--signal', choices=('INT', 'TERM', 'both'), default='both')
    ap.add_argument('--max-delay', type=float, default=0.4, help='latest signal after the request, s')
    ap.add_argument('--domain-id', type=int, default=80 + os.getpid() % 10)
    opts = ap.parse_args(argv)
    os.environ.update(ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_DOMAIN_ID=str(opts.domain_id))
    rclpy.init()
    results = []
    try:
        for i in range(opts.processes):
            alternate = (signal.SIGINT, signal.SIGTERM)[i % 2]
            sig = {'INT': signal.SIGINT, 'TERM': signal.SIGTERM}.get(opts.signal, alternate)
            r = one(i, sig, opts.max_delay, opts.domain_id)
            r['signal'] = sig.name
            results.append(r)
            print(f"{i:3d} {sig.name:7s} after {r['delay_s']:.3f} s: rc {r['rc']}, exit {r['exit_s'] * 1e3:.0f} ms, "
                  f"{'during a solve' if r['during_solve'] else 'idle'}"
                  f"{', TRACEBACK' if r['traceback'] else ''}", flush=True)
    finally:
        rclpy.try_shutdown()
    bad = [r for r in results if r['rc'] != 0 or r['traceback'] or r['exit_s'] > 2.0]
    exits = sorted(r['exit_s'] for r in results)
    print(f"{len(results)} processes: {len(results) - len(bad)} clean, {len(bad)} not; "
          f"{sum(r['during_solve'] for r in results)} signalled during a solve; exit time median "
          f"{exits[len(exits) // 2] * 1e3:.0f} ms, max {exits[-1] * 1e3:.0f} ms")
    for r in bad:
        print('NOT CLEAN:', r)
    return 1 if bad else 0


if __name__ == '__main__':
    sys.exit(main())
