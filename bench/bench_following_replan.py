#!/usr/bin/env python3
"""Where the follower's 10 Hz steps spend their time behind a lead: every step timed, by what it did.

    python bench/bench_following_replan.py [--cycles hwfet,udds,us06] [--duration-s D] [--steady-kmh 80]
                                           [--steady-s 200] [--breakdown] [--plain-every K] [--probe-behind-eco]
                                           [--no-prepare] [--json OUT]

Drives the pulse-and-glide follower (``traffic.pg_follower.PulseGlideFollower``, the defaults of
``closed-loop --lead-cycle``: eco-following law, 10 Hz) behind each cycle on the following harness, one drive at
a time in this process, and times every call the harness makes to it (one a step, 0.1 s of simulated time), by
what the call did:

- ``law``: no plan was made (the eco-following law, the ACC law, or a setpoint of the plan being followed);
- ``replan``: a 10 Hz re-plan while pulsing and gliding (``replan_iterations``, 25);
- ``probe``: a probe while following (``probe_iterations``, 150; one a ``probe_period_s``);
- ``all``: every call, what a host stepping the follower at 10 Hz in one thread waits for.

Beside them, in the same run, the yardsticks: the ACC's step (the baseline's drive behind the same lead: the
cheapest safe law) and, with ``--plain-every K``, a plain IPOPT solve of the same NLP as every K-th plan (its
structure, parameters and state recorded during the drive and solved after it from the planner's cold start,
``bench_closed_loop.PlainYardstick.solve_plain``). ``--steady-kmh V``: also a drive behind a steady lead at V
km/h with every orbit allowed and the ACC law as the follow law (``min_cycle_saving_percent=0``,
``follow_law='acc'``), where the planner re-plans at 10 Hz on most steps: the samples of the 10 Hz re-plan that
the cycles, where the eco law drives, give few of. ``--breakdown``: the parts of the plans (barrier Newton,
IPOPT, forward simulation, hold candidate; ``bench_closed_loop.Breakdown``). Prints median / p99 / max (ms) and
the worst step's time and cause per drive, and the first plan's time with what the harness's ``prepare`` built
before the drive (``--no-prepare``: nothing, the follower of before); ``--json`` writes them. Not a test: it
asserts nothing.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))
sys.path.insert(0, HERE)

import bench_closed_loop  # noqa: E402

from hev_cruise_planner.planning.receding import HorizonPlanner  # noqa: E402
from hev_cruise_planner.traffic.cycles import SpeedTrace, lead_trace  # noqa: E402
from hev_cruise_planner.traffic.following import follow  # noqa: E402
from hev_cruise_planner.traffic.lead import LeadVehicle  # noqa: E402
from hev_cruise_planner.traffic.pg_follower import PulseGlideFollower, SpeedLimitedAcc  # noqa: E402
from hev_cruise_planner.vehicle.loader import load_params  # noqa: E402

SET_SPEED_MPS = 130 / 3.6
KINDS = ('all', 'law', 'replan', 'probe')


class Timed:
    """A following controller with every call timed: wall ms and this thread's CPU ms (``time.thread_time``: what
    the call computed, without the time the loaded machine gave to other processes)."""

    def __init__(self, controller):
        self.controller = controller
        self.name, self.target_speed_mps = controller.name, controller.target_speed_mps
        self.calls: list[tuple[str, float, float, float]] = []      # (kind, wall ms, CPU ms, simulated time s)

    def kind(self) -> str:
        return 'law'

    def __call__(self, measurement, lead, grade_percent, dt_s):
        self.before()
        started, cpu = time.perf_counter(), time.thread_time()
        try:
            return self.controller(measurement, lead, grade_percent, dt_s)
        finally:
            ms, cpu_ms = (time.perf_counter() - started) * 1e3, (time.thread_time() - cpu) * 1e3
            self.calls.append((self.kind(), ms, cpu_ms, measurement.t_s))

    def before(self) -> None:
        pass


class TimedFollower(Timed):
    """The follower's calls labelled by what they did (module docstring); the harness's ``prepare`` before the
    drive passed on to it unless ``prepare`` is False (``--no-prepare``: the follower of before, whose first plan
    builds its target's NLPs)."""

    def __init__(self, controller, prepare: bool = True):
        super().__init__(controller)
        self._prepare = bool(prepare)

    def prepare(self, measurement, lead):
        return self.controller.prepare(measurement, lead) if self._prepare else None

    def before(self) -> None:
        f = self.controller
        self._counts = len(f.replan_times_s), len(f.probe_times_s)

    def kind(self) -> str:
        f, (replans, probes) = self.controller, self._counts
        return 'replan' if len(f.replan_times_s) > replans else 'probe' if len(f.probe_times_s) > probes else 'law'


def stats_ms(ms) -> dict:
    ms = np.asarray(ms, dtype=float)
    if ms.size == 0:
        return {'n': 0, 'median': None, 'p99': None, 'max': None}
    return {'n': int(ms.size), 'median': float(np.median(ms)), 'p99': float(np.percentile(ms, 99)),
            'max': float(ms.max())}


def _fmt(s: dict, cpu: dict) -> str:
    if not s['n']:
        return 'none'
    return (f"{s['n']} calls, wall median {s['median']:.3f} ms, p99 {s['p99']:.2f} ms, max {s['max']:.1f} ms; CPU "
            f"median {cpu['median']:.3f}, p99 {cpu['p99']:.2f}, max {cpu['max']:.1f} ms")


def timing(calls, kinds=KINDS) -> dict:
    """{kind: {'wall': stats, 'cpu': stats}} of (kind, wall ms, CPU ms, t) calls."""
    return {k: {w: stats_ms([c[i] for c in calls if k == 'all' or c[0] == k]) for w, i in (('wall', 1), ('cpu', 2))}
            for k in kinds}


class PlanRecorder(bench_closed_loop.PlainYardstick):
    """PlainYardstick for the follower: records every ``every``-th NLP plan of the follower's planner (timed by
    the follower itself) instead of HorizonController's."""

    timed = HorizonPlanner


def drive(params, name: str, trace: SpeedTrace, duration_s: float | None, follower_kwargs: dict, args) -> dict:
    duration = trace.duration_s if duration_s is None else min(duration_s, trace.duration_s)
    follower = TimedFollower(PulseGlideFollower(params, SET_SPEED_MPS, **follower_kwargs), not args.no_prepare)
    with contextlib.ExitStack() as stack:
        parts = stack.enter_context(bench_closed_loop.Breakdown()) if args.breakdown else None
        plain = stack.enter_context(PlanRecorder(args.plain_every)) if args.plain_every else None
        started = time.perf_counter()
        result = follow(params, follower, LeadVehicle(trace), duration_s=duration)
        wall = time.perf_counter() - started
    acc_timed = Timed(SpeedLimitedAcc(params, SET_SPEED_MPS))
    acc = follow(params, acc_timed, LeadVehicle(trace), duration_s=duration)
    calls = follower.calls
    row = {'lead': name, 'duration_s': duration, 'follower_kwargs': follower_kwargs, 'wall_time_s': wall,
           'fuel_saving_percent': (1 - result.corrected_fuel_l_per_100km / acc.corrected_fuel_l_per_100km) * 100,
           'acc_fuel_l_per_100km': acc.corrected_fuel_l_per_100km,
           'collisions': result.collisions, 'pulse_glide_fraction': follower.controller.stats()['pulse_glide_fraction'],
           'follow_reasons': follower.controller.follow_reasons, 'step_ms': timing(calls),
           'acc_step_ms': timing(acc_timed.calls, ('all',))['all']}
    first = next((c for c in calls if c[0] != 'law'), None)
    row['prepare_ms'] = follower.controller.prepare_time_s * 1e3
    row['first_plan'] = None if first is None else {'kind': first[0], 'ms': first[1], 'cpu_ms': first[2],
                                                    't_s': first[3]}
    worst = max(calls, key=lambda c: c[1]) if calls else None
    row['worst_step'] = None if worst is None else {'kind': worst[0], 'ms': worst[1], 'cpu_ms': worst[2],
                                                    't_s': worst[3]}
    worst_cpu = max(calls, key=lambda c: c[2]) if calls else None
    # a host stepping the follower in one thread at 10 Hz: the steps that took longer than a period
    period_ms = 1e3 * follower.controller.replan_period_s
    row['steps_over_period'] = {'wall': int(sum(c[1] > period_ms for c in calls)),
                                'cpu': int(sum(c[2] > period_ms for c in calls))}
    lines = [f"{name} ({duration:g} s, {len(calls)} steps timed, drive {wall:.0f} s): saving "
             f"{row['fuel_saving_percent']:+.2f} %, collisions {result.collisions}, pulse and glide "
             f"{row['pulse_glide_fraction'] * 100:.1f} % of steps, follow reasons {row['follow_reasons']}"]
    lines += [f'  {k:7s} {_fmt(row["step_ms"][k]["wall"], row["step_ms"][k]["cpu"])}' for k in KINDS]
    lines.append(f"  ACC step (yardstick, same run) {_fmt(row['acc_step_ms']['wall'], row['acc_step_ms']['cpu'])}")
    if worst is not None:
        lines.append(f"  worst step: wall {worst[1]:.1f} ms (CPU {worst[2]:.1f} ms, {worst[0]}) at t = "
                     f"{worst[3]:.1f} s; the most CPU: {worst_cpu[2]:.1f} ms ({worst_cpu[0]}) at t = "
                     f"{worst_cpu[3]:.1f} s; steps over one period ({period_ms:g} ms): {row['steps_over_period']}")
    if first is not None:
        lines.append(f"  first plan ({first[0]}) at t = {first[3]:.1f} s: wall {first[1]:.1f} ms, CPU {first[2]:.1f} "
                     f"ms; prepared before the drive in {row['prepare_ms']:.0f} ms wall")
    if parts is not None:
        lines.append(parts.report())
    if plain is not None:
        lines.append(plain.report())
    print('\n'.join(lines), flush=True)
    return row


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--cycles', default='hwfet,udds,us06', help='comma-separated leads (cycles or CSV files)')
    ap.add_argument('--duration-s', type=float, default=None, help='cut each drive to this (default: the cycle)')
    ap.add_argument('--steady-kmh', type=float, default=None, help='also a steady lead at this speed (module doc)')
    ap.add_argument('--steady-s', type=float, default=200.0, help='length of the steady drive, s (default 200)')
    ap.add_argument('--breakdown', action='store_true', help="time the plans' parts")
    ap.add_argument('--plain-every', type=int, default=0, metavar='K', help='plain IPOPT of every K-th NLP plan')
    ap.add_argument('--probe-behind-eco', action='store_true',
                    help='the follower of before: probes for a plan every 1 s while the eco law drives')
    ap.add_argument('--no-prepare', action='store_true',
                    help="the follower of before: nothing built before the drive (its first plan builds its NLPs)")
    ap.add_argument('--json', default=None, metavar='OUT', help='write the rows to this JSON file')
    args = ap.parse_args()
    if args.plain_every < 0:
        ap.error('--plain-every must be >= 0')
    params = load_params()
    rows = []
    for name in [c for c in args.cycles.split(',') if c]:
        kwargs = {'probe_behind_eco': True} if args.probe_behind_eco else {}
        rows.append(drive(params, name, lead_trace(name), args.duration_s, kwargs, args))
    if args.steady_kmh is not None:
        v = args.steady_kmh / 3.6
        trace = SpeedTrace(f'steady {args.steady_kmh:g} km/h', np.array([0.0, args.steady_s]), np.array([v, v]))
        rows.append(drive(params, trace.name, trace, None, {'min_cycle_saving_percent': 0.0, 'follow_law': 'acc'},
                          args))
    if args.json:
        with open(args.json, 'w') as f:
            json.dump({'rows': rows, 'pid_nice': os.nice(0), 'load_average': os.getloadavg()}, f, indent=1)
    return 0


if __name__ == '__main__':
    sys.exit(main())
