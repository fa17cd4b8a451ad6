"""Where a closed-loop drive on a grade spends its re-plans: IPOPT's calls by outcome, and its NLP functions.

Drives one case of the closed-loop study (``hev_cruise_planner.study.closed_loop.run_case``, what
``python -m hev_cruise_planner closed-loop ... --json`` runs) on a grade file, in this process, and prints:

* the drive's figures (saving, re-plans out of budget, re-plan times);
* the iterations per re-plan (median, p90, p99, max, sum) and the re-plans' rejections by start and kind;
* IPOPT's calls in the re-plans by return status: how many, their iterations (median, sum);
* IPOPT's wall time and the part of it in the NLP's functions (CasADi's ``t_wall_nlp_*`` statistics), per
  iteration.

    python bench/bench_grade_replans.py --grade-file FILE.csv [--mode free] [--speed-kmh 60] [--duration-s 120]

The iteration figures depend on the arguments only (the iteration budget); the times on the machine's load.
The grade file of a generated road: ``closed-loop-study --roads 20 --roads-dir DIR`` writes them.
"""

import argparse
import collections
import os
import statistics
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

import numpy as np  # noqa: E402

from hev_cruise_planner.planning import receding  # noqa: E402
from hev_cruise_planner.solvers import ipopt  # noqa: E402
from hev_cruise_planner.study.closed_loop import ClosedLoopCase, run_case  # noqa: E402

FUNCTIONS = ('nlp_f', 'nlp_g', 'nlp_grad_f', 'nlp_jac_g', 'nlp_hess_l')


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--grade-file', required=True)
    ap.add_argument('--mode', default='free', choices=('free', 'fixed'))
    ap.add_argument('--speed-kmh', type=float, default=60.0)
    ap.add_argument('--duration-s', type=float, default=120.0)
    args = ap.parse_args(argv)

    calls, plans = [], []            # (status, iterations) of each IPOPT call; (iterations, rejections) a plan
    seconds = collections.Counter()
    run, plan = ipopt.Ipopt.run, receding.HorizonPlanner.plan

    inside = []                      # set while a re-plan runs: the report's periodic optimum is not counted

    def timed_run(self, solver, *a, **k):
        result = run(self, solver, *a, **k)
        if not inside:
            return result
        stats = solver.stats()
        calls.append((result.status, result.iterations))
        seconds['ipopt'] += result.solve_time_s
        for name in FUNCTIONS:
            seconds[name] += stats.get('t_wall_' + name, 0.0)
        return result

    def logged_plan(self, *a, **k):
        inside.append(True)
        try:
            result = plan(self, *a, **k)
        finally:
            inside.clear()
        plans.append((result.iterations, {str(s): str(r.kind) for s, r in result.rejected.items()}))
        return result

    ipopt.Ipopt.run, receding.HorizonPlanner.plan = timed_run, logged_plan
    began = time.perf_counter()
    try:
        row = run_case(ClosedLoopCase(args.mode, args.speed_kmh, args.duration_s, grade_file=args.grade_file))
    finally:
        ipopt.Ipopt.run, receding.HorizonPlanner.plan = run, plan
    print(f'{args.mode} mode, {args.speed_kmh:g} km/h, {args.duration_s:g} s on {args.grade_file}: '
          f'{time.perf_counter() - began:.1f} s of wall time')
    times = row['replan_time_ms']
    print(f"  saving at equal distance and time {row['saving_at_equal_distance_and_time_percent']:.4f} %, "
          f"fuel {row['fuel_l_per_100km']:.6f} l/100 km, plans {row['plan_kinds']}, "
          f"out of budget {row['replans_out_of_time']}, re-plan ms median {times['median']:.1f} "
          f"p99 {times['p99']:.1f} max {times['max']:.1f}")
    its = np.array([p[0] for p in plans])
    print(f'  iterations per re-plan: median {np.median(its):g}, p90 {np.percentile(its, 90):.0f}, '
          f'p99 {np.percentile(its, 99):.0f}, max {its.max()}, sum {its.sum()}')
    rejections = collections.Counter(f'{s}:{k}' for _, rejected in plans for s, k in rejected.items())
    print('  rejections (start:kind):', ', '.join(f'{k} {n}' for k, n in rejections.most_common()))
    print('  IPOPT calls by status: calls, iterations median / sum')
    for status in sorted({c[0] for c in calls}):
        n = [c[1] for c in calls if c[0] == status]
        print(f'    {status:32s} {len(n):5d} {statistics.median(n):7.0f} {sum(n):7d}')
    total = sum(c[1] for c in calls)
    functions = sum(seconds[name] for name in FUNCTIONS)
    print(f"  IPOPT {seconds['ipopt']:.2f} s over {total} iterations ({1e3 * seconds['ipopt'] / max(total, 1):.2f} "
          f"ms each), of which the NLP's functions {functions:.2f} s ({functions / max(seconds['ipopt'], 1e-9):.0%}): "
          + ', '.join(f'{name[4:]} {seconds[name]:.2f} s' for name in FUNCTIONS))
    return 0


if __name__ == '__main__':
    sys.exit(main())
