"""Resident memory over many consecutive solves (a benchmark, not a test).

    python bench/bench_memory.py [--solves 10000]

Cycles through free- and fixed-mode requests (targets 18 to 26 km/h and 55 to 65 km/h, SOC 0.45 to 0.55,
so both warm re-plans and cold solves occur) on one planner per mode, and prints the resident set size
(VmRSS) after a warm-up of 200 solves, every 10 % of the run, and at the end.
"""

import argparse
import itertools
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), '..'))

from hev_cruise_planner.planning.periodic import CruisePlanner  # noqa: E402


def rss_mib() -> float:
    with open('/proc/self/status') as fh:
        for line in fh:
            if line.startswith('VmRSS:'):
                return int(line.split()[1]) / 1024.0
    return float('nan')


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--solves', type=int, default=10000)
    args = ap.parse_args()
    planners = {'free': CruisePlanner(mode='free'), 'fixed': CruisePlanner(mode='fixed')}
    requests = itertools.cycle([('free', v, s) for v in (18, 20, 22, 24, 26, 55, 60, 65) for s in (0.45, 0.5, 0.55)]
                               + [('fixed', v, s) for v in (18, 20, 22, 24, 26) for s in (0.45, 0.5, 0.55)])
    for _ in range(200):
        mode, v, s = next(requests)
        planners[mode].solve(v / 3.6, s)
    start_rss = rss_mib()
    print(f'after warm-up (200 solves): {start_rss:.1f} MiB')
    t0 = time.perf_counter()
    for i in range(1, args.solves + 1):
        mode, v, s = next(requests)
        planners[mode].solve(v / 3.6, s)
        if i % max(args.solves // 10, 1) == 0:
            print(f'{i:6d} solves: {rss_mib():.1f} MiB  ({(time.perf_counter() - t0) / i * 1e3:.1f} ms per solve)')
    end_rss = rss_mib()
    print(f'growth over {args.solves} solves: {end_rss - start_rss:+.1f} MiB '
          f'({start_rss:.1f} -> {end_rss:.1f} MiB)')


if __name__ == '__main__':
    main()
