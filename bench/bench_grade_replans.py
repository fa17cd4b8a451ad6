"""Where a closed-loop drive on a grade spends its re-plans: IPOPT's calls by outcome, and its NLP functions.

Drives one case of the closed-loop study (``hev_cruise_planner.study.closed_loop.run_case``, what
``python -m hev_cruise_planner closed-loop ... --json`` runs) on a grade file, in this process, and prints:

* the drive's figures (saving, re-plans out of budget, re-plan times);
* the iterations per re-plan (median, p90, p99, max, sum) and the re-plans' rejections by start and kind;
* IPOPT's calls in the re-plans by return status: how many, their iterations (median, sum);
* IPOPT's wall time and the part of it in the NLP's functions (CasADi's ``t_wall_nlp_*`` statistics), per
  iteration.

    python bench/bench_grade_replans.py --grade-file FILE.csv [--mode free] [--speed-kmh 60] [--duration-s 120]
    python bench/bench_grade_replans.py --functions [--speed-kmh 60]

``--functions`` instead: the size (CasADi instructions) and evaluation time of the free-mode NLP's functions (g, its
Jacobian, the Hessian of the Lagrangian) at that target, with today's rounded grade
(:func:`~hev_cruise_planner.vehicle.road.preview_grade`), with the same rounded grade written with one exponential
a ramp (``r log1p(exp(min(x / r, 700)))``: the same values to rounding, the largest difference printed), and
without a grade.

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


def one_exp_grade(values, step_m, relative_distance_m, s0_m=0.0, rounding_steps=0.0):
    """preview_grade's rounded form with one exponential a ramp: r log1p(exp(x / r)), x / r capped at 700 (no
    overflow; beyond 36 the ramp is x to rounding). The linear form (rounding_steps 0) is preview_grade's."""
    import casadi as ca

    from hev_cruise_planner.vehicle import road
    if rounding_steps <= 0.0:
        return road.preview_grade(values, step_m, relative_distance_m, s0_m, rounding_steps)
    u = (relative_distance_m - s0_m) / step_m
    r = rounding_steps
    total = values[0] + (values[1] - values[0]) * u
    symbolic = isinstance(u, (ca.SX, ca.MX))
    for j, c in enumerate(road._second_differences(values), start=1):
        w = u / r - j / r
        total = total + (c * r) * (ca.log1p(ca.exp(ca.fmin(w, 700.0))) if symbolic
                                   else np.log1p(np.exp(np.minimum(w, 700.0))))
    return total


def function_sizes(speed_kmh: float) -> int:
    """The --functions table."""
    import casadi as ca

    from hev_cruise_planner.ocp import nlp_assembly
    from hev_cruise_planner.ocp.transcription import Transcription
    from hev_cruise_planner.vehicle import road
    today = nlp_assembly.preview_grade
    target = speed_kmh / 3.6
    for label, grade, form in (('rounded grade (today)', True, today), ('one exponential a ramp', True, one_exp_grade),
                               ('no grade', False, today)):
        nlp_assembly.preview_grade = form
        try:
            planner = receding.HorizonPlanner(mode='free', grade=grade, max_plan_iterations=400)
            spec = planner.spec(target, False)
            nlp = Transcription(planner.params, spec, max_iter=300, max_wall_time_s=1e9, tol=1e-7)._nlp
        finally:
            nlp_assembly.preview_grade = today
        n = spec.closed_loop.preview_samples
        lam = ca.SX.sym('lam', nlp['g'].numel())
        x, p = np.ones(nlp['x'].numel()), np.concatenate((np.ones(nlp['p'].numel() - n), 3 * np.sin(np.arange(n) / 5)))
        cells = []
        for name, expr, args, values in (
                ('g', nlp['g'], [nlp['x'], nlp['p']], [x, p]),
                ('jac_g', ca.jacobian(nlp['g'], nlp['x']), [nlp['x'], nlp['p']], [x, p]),
                ('hess_l', ca.hessian(nlp['f'] + ca.dot(lam, nlp['g']), nlp['x'])[0], [nlp['x'], nlp['p'], lam],
                 [x, p, np.ones(nlp['g'].numel())])):
            fn = ca.Function(f'{name}_fn', args, [expr])
            fn(*values)
            began = time.perf_counter()
            for _ in range(300):
                fn(*values)
            us = 1e6 * (time.perf_counter() - began) / 300
            cells.append(f'{name} {fn.n_instructions():6d} instructions {us:5.0f} us')
        print(f'{label:24s} ({n:2d} samples, {len(spec.phases)} phases): ' + ', '.join(cells))
    g = 3 * np.sin(np.arange(54) / 5.0)
    s = np.linspace(-50.0, 2300.0, 20001)
    worst = np.max(np.abs(road.preview_grade(g, 40.0, s, rounding_steps=0.5) - one_exp_grade(g, 40.0, s, 0.0, 0.5)))
    print(f'largest difference of the two rounded forms, 3 sin(k / 5) every 40 m, -50 to 2300 m: {worst:.2g} points')
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--grade-file')
    ap.add_argument('--functions', action='store_true', help="the NLP functions' size and cost, three grade forms")
    ap.add_argument('--mode', default='free', choices=('free', 'fixed'))
    ap.add_argument('--speed-kmh', type=float, default=60.0)
    ap.add_argument('--duration-s', type=float, default=120.0)
    args = ap.parse_args(argv)
    if args.functions:
        return function_sizes(args.speed_kmh)
    if not args.grade_file:
        ap.error('--grade-file FILE.csv is needed (or --functions)')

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
    if row['status'] != 'ok':
        print(f"error: the drive did not run: {row['status']}", file=sys.stderr)
        return 2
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
