"""Median solve time per scenario over repeats (a benchmark, not a test).

    python bench/bench_solve.py [--repeats 7] [--nodes 15]

Each scenario is solved by one CruisePlanner built beforehand (build time is reported separately); the
times include every start, the exact candidates and the forward-simulation checks, i.e. what one request
costs. Medians over repeats; the machine is shared, so compare ratios from one run.
"""

import argparse
import os
import statistics
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), '..'))

from hev_cruise_planner.params import load_params  # noqa: E402
from hev_cruise_planner.planner import CruisePlanner  # noqa: E402

SCENARIOS = [('free', v) for v in (10, 20, 40, 60, 80, 100, 120, 140)] + \
            [('fixed', v) for v in (10, 20, 40, 60, 80, 100, 120, 140)]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--repeats', type=int, default=7)
    ap.add_argument('--nodes', type=int, default=15)
    args = ap.parse_args()
    params = load_params()
    planners = {}
    for mode in ('free', 'fixed'):
        t0 = time.perf_counter()
        planners[mode] = CruisePlanner(params, mode=mode, nodes_per_phase=args.nodes)
        print(f'build {mode:5s} planner: {(time.perf_counter() - t0) * 1e3:7.1f} ms')
    print(f'\n{"mode":5s} {"km/h":>5s} {"strategy":>9s} {"l/100km":>8s} {"median ms":>10s} {"min ms":>8s} '
          f'{"max ms":>8s}  start')
    all_medians = []
    for mode, v in SCENARIOS:
        times, plan = [], None
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            plan = planners[mode].solve(v / 3.6, 0.5)
            times.append((time.perf_counter() - t0) * 1e3)
        med = statistics.median(times)
        all_medians.append(med)
        print(f'{mode:5s} {v:5d} {plan.strategy:>9s} {plan.fuel_l_per_100km:8.4f} {med:10.1f} {min(times):8.1f} '
              f'{max(times):8.1f}  {plan.start}')
    print(f'\nmedian over scenarios of the per-scenario medians: {statistics.median(all_medians):.1f} ms; '
          f'worst scenario median: {max(all_medians):.1f} ms ({args.repeats} repeats, {args.nodes} points/phase)')


if __name__ == '__main__':
    main()
