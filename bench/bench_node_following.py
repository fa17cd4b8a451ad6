#!/usr/bin/env python3
"""The planner node in traffic in real time: planner and vehicle_sim on the wall clock, 10 Hz re-plans.

    python bench/bench_node_following.py                      # steady 80 km/h lead, 30 s, every orbit allowed
    python bench/bench_node_following.py --lead-kmh 70 --duration-s 60 --min-saving 5.0

In-process (real rclpy, real DDS, real IPOPT, one SingleThreadedExecutor thread per node): the planner with
``replan_period_s`` 0.1 on the wall clock, ``vehicle_sim`` in real time (``real_time_factor`` 1, no lockstep:
a late plan is late) behind a steady lead from a CSV trace, and a recorder publishing the set speed
(100 km/h) every 0.2 s. It prints one JSON line: ticks skipped, plans, the pulse-and-glide share, collisions,
the smallest gap, the safety overrides, the follower's re-plan and probe wall times. Not a test: it asserts
nothing (test/test_node_following.py runs the drives that must hold, in lockstep).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time

import numpy as np
from rclpy.parameter import Parameter

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), 'test'))
from ros_helpers import Spinner, ros_context, unique_namespace, wait_until  # noqa: E402
from test_node_following import Recorder  # noqa: E402

from hev_cruise_planner.ros.node import CruisePlannerNode  # noqa: E402
from hev_cruise_planner.ros.vehicle_sim import VehicleSimNode  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--lead-kmh', type=float, default=80.0)
    ap.add_argument('--duration-s', type=float, default=30.0, help='wall (= simulated) seconds of the drive')
    ap.add_argument('--min-saving', type=float, default=0.0, help='follow_min_cycle_saving_percent')
    args = ap.parse_args()
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    v = args.lead_kmh / 3.6
    trace = os.path.join(tempfile.mkdtemp(), 'steady.csv')
    with open(trace, 'w') as f:
        f.write(f'time_s,speed_mps\n0.0,{v!r}\n100000.0,{v!r}\n')
    ns = unique_namespace()
    with ros_context() as ctx:
        planner = CruisePlannerNode(context=ctx, namespace=ns, parameter_overrides=[
            Parameter('replan_period_s', value=0.1),
            Parameter('follow_min_cycle_saving_percent', value=args.min_saving)])
        rec = Recorder(ctx, ns)
        spinners = [Spinner(ctx, planner), Spinner(ctx, rec)]
        sim = None
        try:
            wait_until(lambda: planner.health.closed_loop_target_mps is not None, 120.0)
            skipped0 = planner.health.replan_ticks_skipped
            sim = VehicleSimNode(context=ctx, namespace=ns, parameter_overrides=[
                Parameter('lead_cycle', value=trace), Parameter('initial_speed_mps', value=v)])
            spinners.append(Spinner(ctx, sim))
            time.sleep(args.duration_s)
            h, scene, follower = planner.health, sim.scene, planner._follow.follower
            with rec.lock:
                plans = [i for i in rec.infos if i['family'] == 'following']
            out = {'lead_kmh': args.lead_kmh, 'duration_s': args.duration_s, 'min_saving_percent': args.min_saving,
                   'following_plans': len(plans), 'replan_ticks_skipped': h.replan_ticks_skipped - skipped0,
                   'replan_failures': h.replan_failures,
                   'pulse_glide_share': float(np.mean([i['follower_mode'] == 'png' for i in plans])) if plans else None,
                   'collisions': scene.collisions, 'min_gap_m': scene.min_gap_m,
                   'safety_override_share': scene.overrides / max(scene.steps, 1),
                   'follower': None if follower is None else follower.stats()}
        finally:
            for spinner in reversed(spinners):
                spinner.stop()
            for node in (sim, rec, planner):
                if node is not None:
                    node.destroy_node()
    print(json.dumps(out))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
