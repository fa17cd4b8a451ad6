"""Solve-time benchmark: cold plans per scenario and warm re-plans after a small change (not a test).

    python bench/bench_solve.py [--repeats 11] [--nodes 15] [--fuel-json FILE] [--no-backends]

Cold: ``solve(..., warm_start=False)``: the first request at a target, i.e. the cheap check, a start from the
nearest optimum of the seed library (or the mechanism starts), the exact candidates and the forward-
simulation checks. ``no seeds``: the same with a planner built with ``seed_speeds_kmh=()``, so every start
comes from the mechanism. Warm: each request differs from the
previous one by 2 km/h in target (``warm dv``) or by 2 SOC points (``warm dSOC``); the planner re-plans
from its last optimum (``dv max``, ``dSOC max``: the slowest of those re-plans). Each planner
is built beforehand (build time reported). ``plain``: one plain IPOPT solve of the same problem in the
same run (the planner's transcription, built apart with tolerance 1e-10, from the mechanism's start, no
guard, no check): the ratios ``cold/plain`` and ``warm/plain`` (the slower of the two warm columns) are the
figures to compare across machines. Where constant speed is optimal there is no pulse to start from and
no plain solve ('-'). Medians over repeats; the machine is shared and noisy, so compare the figures of one
run with each other. ``--fuel-json``: the fuel of every plan (cold, no seeds, each warm request), to compare
two versions of the code point by point.

The worst case: after the table, the worst median and the slowest single request over every target (both
modes), first requests and warm re-plans apart, in ms and as a ratio to that target's plain solve, each
with its target named, and how many targets meet the issue's bounds (first request <= 5 ms and <= 1/3 of
plain, warm <= 1.5 ms and <= 1/8 of plain, in median). ``slow/plain``: the slowest single request of the
row (first or warm) over its plain solve. Last, the backends of :mod:`hev_cruise_planner.solvers.backend` on
the plain transcription next to the plain solve: each solves the target from the plain optimum 2 km/h above
it (IPOPT cold from that point, IPOPT warm with its multipliers, Newton's method on the KKT system on its
linearisation, Newton's method on the barrier problem), median ms, ratio to plain, and whether it found
plain's optimum (fuel within 1e-7 relative, the barrier method's tolerance; ``x``: declined or another
point). ``--no-backends`` skips it.
"""

import argparse
import os
import statistics
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), '..'))

from hev_cruise_planner import jsonio  # noqa: E402
from hev_cruise_planner.ocp import guesses  # noqa: E402
from hev_cruise_planner.ocp.transcription import Transcription  # noqa: E402
from hev_cruise_planner.planning.periodic import CruisePlanner  # noqa: E402
from hev_cruise_planner.solvers.backend import BACKENDS, BarrierNewtonBackend  # noqa: E402
from hev_cruise_planner.vehicle import pulse_cycles  # noqa: E402
from hev_cruise_planner.vehicle.loader import load_params  # noqa: E402

# targets half-way between the seed library's speeds (the worst case for a seeded start), plus 10 km/h
BARRIER_TOL = 1e-7     # the barrier backend's tolerance (the closed loop's); its mu is 1e-9
SAME_REL = 1e-7        # a backend found plain's optimum if its fuel is within this of plain's (relative)
SPEEDS = (10, 12, 17, 25, 35, 45, 55, 65, 75, 85, 95, 105, 115, 125, 135)


def median_ms(fn, repeats):
    times = []
    result = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times), max(times), result


def forget_cycles():
    """Forget the memoised mechanism cycles, so that a repeated target costs what a new one would."""
    pulse_cycles.on_off_cycle_solution.cache_clear()
    pulse_cycles.best_two_level_soc_cycle.cache_clear()
    pulse_cycles.soc_cycle_pulse_limit_w.cache_clear()


def cold_solve(planner, v_kmh):
    """A first request at this target: no warm start, nothing memoised."""
    forget_cycles()
    return planner.solve(v_kmh / 3.6, 0.5, warm_start=False)


def warm_solve(planner, v_kmh, soc0):
    forget_cycles()
    return planner.solve(v_kmh / 3.6, soc0)


def plain_ipopt(transcription, params, v_kmh, repeats):
    """(median ms, the solution) of one plain IPOPT solve from the mechanism's start, or (None, None) where
    there is none."""
    start = guesses.all_guesses(params, transcription.spec, v_kmh / 3.6, 0.5)
    if not start:
        return None, None
    guess = start[0][1]
    ms, _, sol = median_ms(lambda: transcription.solve(v_kmh / 3.6, 0.5, guess), repeats)
    return (ms, sol) if sol.success else (None, None)


def ratio(a, b):
    return f'{a / b:6.2f}' if b else '     -'


def backend_row(tr, params, v_kmh, plain_ms, plain_sol, repeats):
    """Each backend of solvers.backend solving at ``v_kmh`` from the plain optimum 2 km/h above: name ->
    (median ms, found plain's optimum)."""
    above = plain_ipopt(tr, params, v_kmh + 2.0, 1)[1]
    if above is None or plain_sol is None:
        return None
    v = v_kmh / 3.6
    lin = tr.linearize(above)
    starts = {'ipopt': dict(x0=above.x), 'ipopt_warm': dict(x0=above.x, lam_x0=above.lam_x, lam_g0=above.lam_g),
              'kkt_newton': dict(x0=above.x, linearization=lin),
              'barrier_newton': dict(x0=above.x, lam_x0=above.lam_x, lam_g0=above.lam_g)}
    row = {}
    for name in BACKENDS:
        if name == 'kkt_newton' and lin is None:
            row[name] = (None, False)
            continue
        # the barrier method's point is at mu = BARRIER_MU, so its tolerance must lie above it
        backend = (BarrierNewtonBackend(tr.barrier_newton, BARRIER_TOL) if name == 'barrier_newton'
                   else tr.backend(name))
        ms, _, res = median_ms(lambda: backend.solve(tr.start(v, 0.5, **starts[name])), repeats)
        same = res.success and abs(res.f - plain_sol.fuel_l_per_100km) <= SAME_REL * plain_sol.fuel_l_per_100km
        row[name] = (ms, same)
    return row


class Worst:
    """The largest value seen, with the target it came from."""

    def __init__(self):
        self.value, self.where = -1.0, ''

    def add(self, value, where):
        if value is not None and value > self.value:
            self.value, self.where = value, where

    def text(self, fmt, unit=''):
        return f'{self.value:{fmt}}{unit} ({self.where})' if self.where else '-'


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--repeats', type=int, default=11)
    ap.add_argument('--nodes', type=int, default=15)
    ap.add_argument('--fuel-json', help='write the fuel of every plan to this file')
    ap.add_argument('--speeds-kmh', type=int, nargs='+', default=list(SPEEDS),
                    help='targets (default: %(default)s)')
    ap.add_argument('--no-backends', action='store_true', help='skip the table of backends next to plain IPOPT')
    args = ap.parse_args()
    params = load_params()
    planners, bare = {}, {}
    for mode in ('free', 'fixed'):
        t0 = time.perf_counter()
        planners[mode] = CruisePlanner(params, mode=mode, nodes_per_phase=args.nodes)
        t1 = time.perf_counter()
        bare[mode] = CruisePlanner(params, mode=mode, nodes_per_phase=args.nodes, seed_speeds_kmh=())
        print(f'build {mode:5s} planner: {(t1 - t0) * 1e3:7.1f} ms with its seed library, '
              f'{(time.perf_counter() - t1) * 1e3:7.1f} ms without')
    plain = {mode: Transcription(params, planners[mode].spec, tol=1e-10) for mode in planners}
    print(f'\n{"mode":5s} {"km/h":>5s} {"strategy":>9s} {"l/100km":>8s} {"cold med":>9s} {"cold max":>9s} '
          f'{"no seeds":>9s} {"warm dv":>8s} {"dv max":>7s} {"warm dSOC":>10s} {"dSOC max":>9s} {"plain":>7s}   (ms) '
          f'{"cold/plain":>10s} {"warm/plain":>10s} {"slow/plain":>10s}  winner')
    cold_all, bare_all, warm_all, warm_max_all = [], [], [], []
    cold_ratios, warm_ratios = [], []
    worst = {key: Worst() for key in ('cold', 'cold_max', 'warm', 'warm_max', 'cold_r', 'cold_max_r', 'warm_r',
                                      'warm_max_r')}
    met = {'cold_ms': 0, 'cold_r': 0, 'warm_ms': 0, 'warm_r': 0}
    fuels, backends = [], []
    for mode in ('free', 'fixed'):
        planner = planners[mode]
        for v in args.speeds_kmh:
            cold, cold_max, plan = median_ms(lambda: cold_solve(planner, v), args.repeats)
            no_seed, _, plan_bare = median_ms(lambda: cold_solve(bare[mode], v), args.repeats)
            assert abs(plan_bare.fuel_l_per_100km - plan.fuel_l_per_100km) <= 1e-6 * plan.fuel_l_per_100km, \
                (mode, v, plan.fuel_l_per_100km, plan_bare.fuel_l_per_100km)
            # each request differs from the previous one by 2 km/h (or 2 SOC points): v+2, v, v+2, ...
            warm_fuels = []

            def recorded(plan):
                warm_fuels.append(plan.fuel_l_per_100km)
                return plan
            step = iter([2.0, 0.0] * args.repeats)
            planner.solve(v / 3.6, 0.5)
            warm_v, warm_v_max, _ = median_ms(lambda: recorded(warm_solve(planner, v + next(step), 0.5)), args.repeats)
            dsoc = iter([0.02, 0.0] * args.repeats)
            planner.solve(v / 3.6, 0.5)
            warm_s, warm_s_max, _ = median_ms(lambda: recorded(warm_solve(planner, v, 0.5 + next(dsoc))), args.repeats)
            one, one_sol = plain_ipopt(plain[mode], params, v, args.repeats)
            where = f'{mode} {v} km/h'
            warm, warm_max = max(warm_v, warm_s), max(warm_v_max, warm_s_max)
            cold_all.append(cold)
            bare_all.append(no_seed)
            warm_all += [warm_v, warm_s]
            warm_max_all += [warm_v_max, warm_s_max]
            for key, value in (('cold', cold), ('cold_max', cold_max), ('warm', warm), ('warm_max', warm_max)):
                worst[key].add(value, where)
                if one:
                    worst[f'{key}_r'].add(value / one, where)
            met['cold_ms'] += cold <= 5.0
            met['warm_ms'] += warm <= 1.5
            if one:
                cold_ratios.append(cold / one)
                warm_ratios.append(warm / one)
                met['cold_r'] += cold / one <= 1 / 3
                met['warm_r'] += warm / one <= 1 / 8
                if not args.no_backends:
                    backends.append((mode, v, one, backend_row(plain[mode], params, v, one, one_sol, args.repeats)))
            fuels.append({'mode': mode, 'speed_kmh': v, 'cold': plan.fuel_l_per_100km,
                          'no_seeds': plan_bare.fuel_l_per_100km, 'warm': warm_fuels})
            plain_text = f'{one:7.2f}' if one else '      -'
            print(f'{mode:5s} {v:5d} {plan.strategy:>9s} {plan.fuel_l_per_100km:8.4f} {cold:9.2f} {cold_max:9.2f} '
                  f'{no_seed:9.2f} {warm_v:8.2f} {warm_v_max:7.2f} {warm_s:10.2f} {warm_s_max:9.2f} {plain_text}'
                  f'        {ratio(cold, one):>10s} {ratio(warm, one):>10s} {ratio(max(cold_max, warm_max), one):>10s}'
                  f'  {plan.start}')
    n, n_plain = len(cold_all), len(cold_ratios)
    print(f'\ncold: median of scenario medians {statistics.median(cold_all):.1f} ms, worst {max(cold_all):.1f} ms; '
          f'no seeds: median {statistics.median(bare_all):.1f} ms, worst {max(bare_all):.1f} ms; '
          f'warm: median {statistics.median(warm_all):.1f} ms, worst median {max(warm_all):.1f} ms, '
          f'slowest single re-plan {max(warm_max_all):.1f} ms '
          f'({args.repeats} repeats, {args.nodes} points/phase)')
    if cold_ratios:
        print('against one plain IPOPT solve, where there is one: '
              f'cold/plain median {statistics.median(cold_ratios):.2f}, '
              f'worst {max(cold_ratios):.2f}; warm/plain median {statistics.median(warm_ratios):.2f}, '
              f'worst {max(warm_ratios):.2f}')
    print(f'\nworst case over {n} targets ({min(args.speeds_kmh)}-{max(args.speeds_kmh)} km/h, both modes; '
          f'ratios over the {n_plain} with a plain solve):')
    print(f'  first request: worst median {worst["cold"].text(".2f", " ms")}, slowest single '
          f'{worst["cold_max"].text(".2f", " ms")}; as a ratio to plain: worst median {worst["cold_r"].text(".3f")}, '
          f'slowest single {worst["cold_max_r"].text(".3f")}')
    print(f'  warm re-plan:  worst median {worst["warm"].text(".2f", " ms")}, slowest single '
          f'{worst["warm_max"].text(".2f", " ms")}; as a ratio to plain: worst median {worst["warm_r"].text(".3f")}, '
          f'slowest single {worst["warm_max_r"].text(".3f")}')
    print(f'  bounds met (medians): first request <= 5 ms at {met["cold_ms"]}/{n}, <= 1/3 of plain at '
          f'{met["cold_r"]}/{n_plain}; warm <= 1.5 ms at {met["warm_ms"]}/{n}, <= 1/8 of plain at '
          f'{met["warm_r"]}/{n_plain}')
    if backends:
        print('\nbackends on the plain transcription, at each target from the plain optimum 2 km/h above '
              '(ms, ratio to plain; x: declined or not plain\'s optimum):')
        print(f'{"mode":5s} {"km/h":>5s} {"plain":>8s}' + ''.join(f' {name:>20s}' for name in BACKENDS))
        for mode, v, one, row in backends:
            if row is None:
                continue
            cells = ''.join(f' {"-":>20s}' if row[name][0] is None else
                            f' {row[name][0]:9.2f} {row[name][0] / one:6.3f} {"" if row[name][1] else "x":>3s}'
                            for name in BACKENDS)
            print(f'{mode:5s} {v:5d} {one:8.2f}{cells}')
    if args.fuel_json:
        with open(args.fuel_json, 'w') as fh:
            fh.write(jsonio.dumps(fuels))


if __name__ == '__main__':
    main()
