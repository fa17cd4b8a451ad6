"""Command line: ``python -m hev_cruise_planner solve ...``, ``figures`` (see :mod:`.study`),
``closed-loop`` (a drive under the receding-horizon planner against the baseline cruise control, see
docs/closed_loop.md) and ``closed-loop-study`` (many such drives on the study's executors,
:mod:`.study.closed_loop`).

``solve`` prints a readable summary, or with ``--json`` one JSON object (the contract in the README; strict
JSON by :func:`hev_cruise_planner.jsonio.dumps`). Bad arguments, paths and vehicle files exit with status 2
and a one-line reason on stderr; a solver failure exits with status 1. Installed also as the console script
``hev_cruise_plan`` (same arguments).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from collections import Counter

from . import jsonio
from .errors import InvalidRequest, PlanningError
from .planning.periodic import CruisePlanner
from .planning.receding import DEFAULT_GRADE_ROUNDING_STEPS
from .vehicle.loader import load_params


def _float(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'not a number: {text!r}') from None


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='python -m hev_cruise_planner',
                                     description='Fuel-optimal cruising plans for a parallel HEV.')
    sub = parser.add_subparsers(dest='command', required=True)
    solve = sub.add_parser('solve', help='plan one cruise (knotted LGL, CasADi/IPOPT)')
    solve.add_argument('--mode', choices=('free', 'fixed'), required=True,
                       help="free: mean speed = target (Speed-PnG possible); fixed: v = target (SOC-PnG)")
    solve.add_argument('--speed-kmh', type=_float, required=True, help='target (mean) speed, km/h')
    solve.add_argument('--horizon-s', type=_float, default=None,
                       help='plan length t_f, s (default 20 free, 100 fixed)')
    solve.add_argument('--soc', type=_float, default=0.5, help='initial = final SOC, fraction (default 0.5)')
    solve.add_argument('--nodes', type=int, default=15, help='LGL points per phase (default 15, >= 3)')
    solve.add_argument('--config', default=None, help='vehicle YAML file (default: bundled config)')
    solve.add_argument('--json', action='store_true', help='print one JSON object instead of a summary')
    solve.add_argument('--plot', default=None, metavar='FILE.png',
                       help='draw speed, SOC and engine power (like Fig. 4 / 6)')
    _add_closed_loop_parser(sub)
    _add_closed_loop_study_parser(sub)
    figs = sub.add_parser('figures', help="regenerate the paper's figures (Sections IV to VI)")
    figs.add_argument('--out', required=True, help='output folder for PNG files and the data table')
    figs.add_argument('--quick', action='store_true', help='coarse grids, fast (used by the tests)')
    figs.add_argument('--workers', type=int, default=None, help='worker processes (default: CPU count)')
    figs.add_argument('--scheduler', default=None, metavar='ADDR',
                      help='run the sweeps on the Dask scheduler at ADDR (e.g. tcp://host:8786) instead')
    figs.add_argument('--config', default=None, help='vehicle YAML file (default: bundled config)')
    figs.add_argument('--from-data', default=None, metavar='FILE',
                      help='redraw the figures from a saved figures_data.json, without solving')
    return parser


def _fail(message: str, code: int = 2) -> int:
    print(f'error: {message}', file=sys.stderr)
    return code


def summary(plan) -> str:
    d = plan.to_dict(include_trajectory=False)
    fs = d['forward_sim'] or {}
    lines = [
        f"{d['mode']} cruising at {d['target_speed_kmh']:.1f} km/h, SOC {d['soc0']:.3f}, "
        f"horizon {d['horizon_s']:g} s: {d['strategy']}",
        f"  fuel            {d['fuel_l_per_100km']:.4f} l/100 km "
        f"(CS {d['cs_fuel_l_per_100km']:.4f}, saving {d['fuel_saving_percent']:.2f} %)",
        f"  pulse engine    {d['pulse_engine_power_kw']:.2f} kW (CS engine {d['cs_engine_power_kw']:.2f} kW)",
        f"  speed swing     +-{d['speed_swing_percent']:.2f} %   SOC swing {d['soc_swing_percent']:.3f} points",
        f"  knots           {', '.join(f'{t:.3f}' for t in d['knot_times_s'])} s",
        f"  solve           {d['solve_time_s'] * 1e3:.0f} ms, {d['iterations']} IPOPT iterations, "
        f"start '{d['start']}', converged {d['converged']}",
    ]
    if fs:
        lines.append(f"  forward sim     fuel {fs['fuel_rel_error']:+.1e} (rel), "
                     f"v(t_f) {fs['terminal_speed_error_mps']:+.1e} m/s, SOC(t_f) {fs['terminal_soc_error']:+.1e}")
    return '\n'.join(lines)


def check_output_file(path: str, option: str) -> str | None:
    """None if ``path`` can be written (its folder exists and is writable), else a one-line reason."""
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        return f'{option} {path}: folder {folder} does not exist'
    if not os.access(folder, os.W_OK):
        return f'{option} {path}: folder {folder} is not writable'
    if os.path.isdir(path):
        return f'{option} {path} is a folder; give a file name such as plan.png'
    return None


def run_solve(args) -> int:
    speed = args.speed_kmh
    if not math.isfinite(speed) or speed <= 0:
        return _fail(f'--speed-kmh must be a positive finite number, got {speed}')
    if args.plot and (problem := check_output_file(args.plot, '--plot')):
        return _fail(problem)
    try:
        params = load_params(args.config)
    except ValueError as exc:
        return _fail(f'cannot load vehicle config: {exc}')
    try:
        planner = CruisePlanner(params, mode=args.mode, horizon_s=args.horizon_s, nodes_per_phase=args.nodes)
        planner.validate(speed / 3.6, args.soc)
    except InvalidRequest as exc:
        return _fail(str(exc).replace('horizon_s', '--horizon-s').replace('nodes_per_phase', '--nodes'))
    try:
        plan = planner.solve(speed / 3.6, args.soc)
    except PlanningError as exc:
        return _fail(f'planning failed: {exc}', code=1)
    if args.plot:
        from .study.plotting import plot_plan
        try:
            plot_plan(plan, args.plot)
        except (OSError, ValueError) as exc:
            return _fail(f'--plot {args.plot}: cannot write the figure: {exc}')
    if args.json:
        print(jsonio.dumps(plan.to_dict()))
    else:
        print(summary(plan))
        if args.plot:
            print(f'  plot            {args.plot}')
    return 0


# --- closed-loop: the receding-horizon planner and the baseline driving the plant --------------------------

CLOSED_LOOP_MAX_DURATION_S = 7200.0


def _add_closed_loop_parser(sub) -> None:
    cl = sub.add_parser('closed-loop', help='drive the plant under the receding-horizon planner and the baseline')
    cl.add_argument('--mode', choices=('free', 'fixed'), required=True,
                    help='free: the speed may pulse around the target mean speed; fixed: speed held, SOC pulses')
    cl.add_argument('--speed-kmh', type=_float, required=True, help='target (mean) speed, km/h')
    cl.add_argument('--duration-s', type=_float, required=True, help='length of the drive, s')
    cl.add_argument('--replan-period-s', type=_float, required=True, help='time between re-plans, s')
    cl.add_argument('--initial-speed-kmh', type=_float, default=None, help='speed at the start (default: the target)')
    cl.add_argument('--soc', type=_float, default=0.5, help='initial SOC, fraction (default 0.5), also sustained')
    cl.add_argument('--grade-file', default=None, metavar='FILE.csv',
                    help='road grade: CSV with header distance_m,grade_percent (linear, flat beyond its ends)')
    cl.add_argument('--mass-error-percent', type=_float, default=0.0,
                    help='the plant is this much heavier than the model (default 0)')
    cl.add_argument('--horizon-s', type=_float, default=None,
                    help='nominal plan horizon, s (default 60; cycles = horizon / the periodic cycle\'s period)')
    cl.add_argument('--grade-rounding-steps', type=_float, default=None,
                    help='round the NLP grade\'s corners over this many preview steps (0: linear between the '
                         'samples; default: free mode ' f"{DEFAULT_GRADE_ROUNDING_STEPS['free']:g}" ', fixed mode '
                         f"{DEFAULT_GRADE_ROUNDING_STEPS['fixed']:g}" ', see docs/closed_loop.md)')
    cl.add_argument('--json', action='store_true', help='print one JSON object instead of a summary')
    cl.add_argument('--plot', default=None, metavar='FILE.png', help='speed, SOC, grade and powers over distance')


def _closed_loop_case(args):
    """(case, None) after checking every argument, or (None, one-line reason); nothing is simulated before."""
    from .sim.plant import MAX_MASS_ERROR_PERCENT
    from .study.closed_loop import ClosedLoopCase
    for name, value in (('--speed-kmh', args.speed_kmh), ('--duration-s', args.duration_s),
                        ('--replan-period-s', args.replan_period_s)):
        if not (math.isfinite(value) and value > 0):
            return None, f'{name} must be a positive finite number, got {value}'
    if args.duration_s > CLOSED_LOOP_MAX_DURATION_S:
        return None, f'--duration-s must be at most {CLOSED_LOOP_MAX_DURATION_S:g} s, got {args.duration_s:g}'
    if args.replan_period_s > args.duration_s:
        return None, (f'--replan-period-s ({args.replan_period_s:g} s) must not exceed --duration-s '
                      f'({args.duration_s:g} s)')
    v0 = args.initial_speed_kmh
    if v0 is not None and not (math.isfinite(v0) and v0 > 0):
        return None, f'--initial-speed-kmh must be a positive finite number, got {args.initial_speed_kmh}'
    if not (math.isfinite(args.mass_error_percent) and abs(args.mass_error_percent) <= MAX_MASS_ERROR_PERCENT):
        return None, f'--mass-error-percent must be within +-{MAX_MASS_ERROR_PERCENT:g}, got {args.mass_error_percent}'
    if args.grade_rounding_steps is not None and not (math.isfinite(args.grade_rounding_steps)
                                                      and 0.0 <= args.grade_rounding_steps <= 10.0):
        return None, f'--grade-rounding-steps must be within [0, 10], got {args.grade_rounding_steps}'
    if args.plot and (problem := check_output_file(args.plot, '--plot')):
        return None, problem
    try:
        params = load_params()
    except ValueError as exc:
        return None, f'cannot load vehicle config: {exc}'
    from .planning.receding import CLOSED_LOOP_HORIZON_S
    case = ClosedLoopCase(args.mode, args.speed_kmh, args.duration_s, args.replan_period_s,
                          initial_speed_kmh=v0, soc=args.soc, grade_file=args.grade_file,
                          mass_error_percent=args.mass_error_percent, grade_rounding_steps=args.grade_rounding_steps,
                          horizon_s=CLOSED_LOOP_HORIZON_S if args.horizon_s is None else args.horizon_s, params=params)
    try:
        case.road()
    except ValueError as exc:
        return None, f'--grade-file: {exc}'
    return case, None


def run_closed_loop(args) -> int:
    from .sim.plant import PlantError
    from .study.closed_loop import drive_case, plot_run
    case, problem = _closed_loop_case(args)
    if problem:
        return _fail(problem)
    try:
        run = drive_case(case)
    except InvalidRequest as exc:
        return _fail(str(exc).replace('horizon_s', '--horizon-s').replace('measured speed', '--initial-speed-kmh'))
    except (PlantError, PlanningError) as exc:
        return _fail(f'drive failed: {exc}', code=1)
    except ValueError as exc:
        return _fail(str(exc))
    report, result = run.report, run.result
    if args.plot:
        try:
            plot_run(run, args.plot)
        except (OSError, ValueError) as exc:
            return _fail(f'--plot {args.plot}: cannot write the figure: {exc}')
    if args.json:
        print(jsonio.dumps(report))
    else:
        ms = report['replan_time_ms']
        periodic_fuel = report['periodic_optimum_fuel_l_per_100km']
        print(f"closed loop, {args.mode} mode at {args.speed_kmh:g} km/h for {result.duration_s:g} s on {result.road}"
              f" (mass error {args.mass_error_percent:+g} %)\n"
              f"  receding horizon {report['fuel_l_per_100km']:.4f} l/100 km, baseline "
              f"{report['baseline_fuel_l_per_100km']:.4f}: saving {report['fuel_saving_percent']:.2f} % "
              f"(SOC difference as fuel); periodic optimum "
              f"{periodic_fuel if periodic_fuel is None else round(periodic_fuel, 4)}\n"
              f"  mean speed (2nd half) {report['mean_speed_mps'] * 3.6:.2f} km/h, speed "
              f"{report['speed_min_mps'] * 3.6:.1f}-{report['speed_max_mps'] * 3.6:.1f} km/h, SOC "
              f"{report['soc_initial']:.3f} -> {report['soc_final']:.3f}\n"
              f"  {report['plans']} plans {report['plan_kinds']}, re-plan median {ms['median']:.0f} ms, "
              f"p99 {ms['p99']:.0f} ms, max {ms['max']:.0f} ms ({report['replans_out_of_time']} out of budget); "
              f"{report['engine_starts']} engine starts")
    return 0


# --- closed-loop-study: drives across speeds, roads, mass errors and modes (study.closed_loop) ------------

def _add_closed_loop_study_parser(sub) -> None:
    """The ``closed-loop-study`` sub-command; lists are comma-separated, numbers are checked by
    :func:`_study_arguments` (so that a bad one gets one line, not argparse's usage)."""
    from .planning.receding import CLOSED_LOOP_HORIZON_S, DEFAULT_PLAN_ITERATIONS
    from .study.closed_loop import HILLS_WAVELENGTH_M
    st = sub.add_parser('closed-loop-study',
                        help='closed-loop drives across speeds, roads, mass errors and modes, on the study executors')
    st.add_argument('--speeds-kmh', required=True, metavar='V1,V2,...', help='target (mean) speeds, km/h')
    st.add_argument('--hills-percent', default='0', metavar='A1,A2,...',
                    help='roads: rolling-hills grade amplitudes, per cent (0 = flat; default 0)')
    st.add_argument('--hills-wavelength-m', default=str(HILLS_WAVELENGTH_M), metavar='L',
                    help=f'length of one hill (rise and descent), m (default {HILLS_WAVELENGTH_M:g})')
    st.add_argument('--mass-errors-percent', default='0', metavar='E1,E2,...',
                    help='the plant is this much heavier than the model, per cent (default 0)')
    st.add_argument('--modes', default='free,fixed', help='free, fixed or both (default free,fixed)')
    st.add_argument('--duration-s', default='600', help='length of each drive, s (default 600)')
    st.add_argument('--replan-period-s', default='1', help='time between re-plans, s (default 1)')
    st.add_argument('--replan-iterations', default=str(DEFAULT_PLAN_ITERATIONS),
                    help='budget of a re-plan: IPOPT iterations and Newton steps over its attempts (default '
                         f'{DEFAULT_PLAN_ITERATIONS}, what 0.8 s allows; a drive then depends on its arguments only)')
    st.add_argument('--horizon-s', default=str(CLOSED_LOOP_HORIZON_S),
                    help=f'nominal plan horizon, s (default {CLOSED_LOOP_HORIZON_S:g})')
    st.add_argument('--soc', default='0.5', help='initial SOC, fraction (default 0.5), also sustained')
    st.add_argument('--workers', default=None, help='worker processes (default: the CPU count)')
    st.add_argument('--scheduler', default=None, metavar='ADDR',
                    help='run the drives on the Dask scheduler at ADDR (e.g. tcp://host:8786) instead')
    st.add_argument('--config', default=None, help='vehicle YAML file (default: bundled config)')
    st.add_argument('--json', default=None, metavar='FILE', help='write the settings and every drive as JSON')
    st.add_argument('--plot', default=None, metavar='FILE.png', help='draw the saving against speed')
    st.add_argument('--no-progress', action='store_true', help='no progress bar on stderr')


class _BadArgument(ValueError):
    pass


def _number(option: str, text: str, *, low: float, high: float, low_open: bool = False) -> float:
    try:
        x = float(text)
    except ValueError:
        raise _BadArgument(f'{option}: not a number: {text!r}') from None
    if not (math.isfinite(x) and (x > low if low_open else x >= low) and x <= high):
        raise _BadArgument(f"{option} must be within {'(' if low_open else '['}{low:g}, {high:g}], got {text}")
    return x


def _numbers(option: str, text: str, **limits) -> tuple:
    items = [t.strip() for t in str(text).split(',')]
    if not items or any(t == '' for t in items):
        raise _BadArgument(f'{option}: give comma-separated numbers, e.g. 40,60,80; got {text!r}')
    values = tuple(_number(option, t, **limits) for t in items)
    twice = [v for v, n in Counter(values).items() if n > 1]
    if twice:
        raise _BadArgument(f'{option} lists {twice[0]:g} more than once')
    return values


def _study_arguments(args) -> dict:
    """Every argument checked (nothing is driven before this passes); _BadArgument with a one-line reason."""
    from .planning.receding import CLOSED_LOOP_HORIZON_RANGE_S
    from .sim.plant import MAX_MASS_ERROR_PERCENT
    from .study.closed_loop import MAX_DURATION_S, MAX_HILLS_PERCENT
    from .vehicle.pulse_cycles import cruise_speed_range_mps
    try:
        params = load_params(args.config)
    except (OSError, ValueError) as exc:
        raise _BadArgument(f'cannot load vehicle config: {exc}') from None
    lo, hi = (x * 3.6 for x in cruise_speed_range_mps(params))
    speeds = _numbers('--speeds-kmh', args.speeds_kmh, low=lo, high=hi)
    hills = _numbers('--hills-percent', args.hills_percent, low=0.0, high=MAX_HILLS_PERCENT)
    wavelength = _number('--hills-wavelength-m', args.hills_wavelength_m, low=100.0, high=1e5)
    errors = _numbers('--mass-errors-percent', args.mass_errors_percent, low=-MAX_MASS_ERROR_PERCENT,
                      high=MAX_MASS_ERROR_PERCENT)
    modes = tuple(m.strip() for m in str(args.modes).split(','))
    if not modes or any(m not in ('free', 'fixed') for m in modes) or len(set(modes)) != len(modes):
        raise _BadArgument(f'--modes must be free, fixed or free,fixed; got {args.modes!r}')
    duration = _number('--duration-s', args.duration_s, low=0.0, high=MAX_DURATION_S, low_open=True)
    period = _number('--replan-period-s', args.replan_period_s, low=0.0, high=duration, low_open=True)
    budget = _number('--replan-iterations', args.replan_iterations, low=1.0, high=1e6)
    if budget != int(budget):
        raise _BadArgument(f'--replan-iterations must be a whole number, got {args.replan_iterations}')
    horizon = _number('--horizon-s', args.horizon_s, low=CLOSED_LOOP_HORIZON_RANGE_S[0],
                      high=CLOSED_LOOP_HORIZON_RANGE_S[1])
    b = params.battery
    soc = _number('--soc', args.soc, low=b.soc_min, high=b.soc_max)
    workers = None
    if args.workers is not None:
        if args.scheduler is not None:
            raise _BadArgument('--workers does not apply with --scheduler (the cluster has its workers)')
        try:
            workers = int(args.workers)
        except ValueError:
            raise _BadArgument(f'--workers must be a whole number, got {args.workers!r}') from None
        if workers < 1:
            raise _BadArgument(f'--workers must be at least 1, got {workers}')
    for option, path in (('--json', args.json), ('--plot', args.plot)):
        if path and (problem := check_output_file(path, option)):
            raise _BadArgument(problem)
    return dict(params=params, speeds=speeds, hills=hills, errors=errors, modes=modes, workers=workers,
                duration_s=duration, options=dict(replan_period_s=period, replan_iterations=int(budget),
                                                  horizon_s=horizon, soc=soc, hills_wavelength_m=wavelength))


def run_closed_loop_study(args) -> int:
    """CLI entry point (``python -m hev_cruise_planner closed-loop-study``): run, print the table, write."""
    from .study.closed_loop import plot_study, run_study, study_cases, study_table
    from .study.compute import ExecutorError
    started = time.perf_counter()
    try:
        a = _study_arguments(args)
    except _BadArgument as exc:
        return _fail(str(exc))
    cases, skipped = study_cases(a['speeds'], a['hills'], a['errors'], a['modes'], params=a['params'],
                                 duration_s=a['duration_s'], **a['options'])
    executor = (f"Dask scheduler {args.scheduler}" if args.scheduler else
                'this process' if a['workers'] == 1 else
                f"process pool of {a['workers'] or os.cpu_count()} workers")
    print(f'{len(cases)} closed-loop drive pairs on {executor}'
          + (f'; {len(skipped)} (mode, speed) pairs skipped' if skipped else ''), flush=True)
    try:
        rows = run_study(cases, workers=a['workers'], scheduler=args.scheduler, progress=not args.no_progress)
    except ExecutorError as exc:
        return _fail(str(exc))
    wall = time.perf_counter() - started
    for line in study_table(rows):
        print(line)
    for s in skipped:
        print(f"skipped: {s['mode']} at {s['speed_kmh']:g} km/h: {s['reason']}")
    failed = sum(not r['success'] for r in rows)
    if args.json:
        data = {'settings': {'speeds_kmh': a['speeds'], 'hills_percent': a['hills'],
                             'mass_errors_percent': a['errors'], 'modes': a['modes'], 'executor': executor,
                             'duration_s': a['duration_s'], **a['options'], 'config': a['params'].source_path},
                'drives': rows, 'skipped': skipped, 'wall_time_s': wall}
        with open(args.json, 'w', encoding='utf-8') as fh:
            fh.write(jsonio.dumps(data) + '\n')
        print(f'wrote {args.json}')
    if args.plot and rows:
        plot_study(rows, args.plot, skipped)
        print(f'drew {args.plot}')
    print(f'{len(rows)} drive pairs ({failed} failed) in {wall:.1f} s')
    return 1 if failed else 0


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if args.command == 'solve':
        return run_solve(args)
    if args.command == 'closed-loop':
        return run_closed_loop(args)
    if args.command == 'closed-loop-study':
        return run_closed_loop_study(args)
    from .study import run_figures
    return run_figures(args)


if __name__ == '__main__':
    sys.exit(main())
