"""Command line: ``python -m hev_cruise_planner solve ...``, ``figures`` (see :mod:`.study`),
``closed-loop`` (a drive under the receding-horizon planner against the baseline cruise control, see
docs/closed_loop.md) and ``closed-loop-study`` (many such drives on the study's executors,
:mod:`.study.closed_loop`).

``solve`` prints a readable summary, or with ``--json`` one JSON object (the contract in the README; strict
JSON by :func:`hev_cruise_planner.jsonio.dumps`). Bad arguments (argparse's own errors too), paths and vehicle
files exit with status 2 and a one-line reason on stderr, before anything is solved; so does output that
cannot be written (a full disk or stdout, a closed pipe: status 2 like a bad path, since nothing failed to plan;
the files already written stay whole). A solver failure exits with status 1. Installed also as the console
script ``hev_cruise_plan`` (same arguments).
"""

from __future__ import annotations

import argparse
import math
import os
import stat
import sys
import tempfile
import time
from collections import Counter

from . import jsonio
from .errors import InvalidRequest, PlanningError
from .planning.periodic import CruisePlanner
from .planning.receding import DEFAULT_GRADE_ROUNDING_STEPS
from .sim.drive import DEFAULT_STEP_S
from .vehicle.loader import load_params


def _float(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'not a number: {text!r}') from None


class _Parser(argparse.ArgumentParser):
    """argparse, with its errors in one line (``error: ... (see PROG --help)``) instead of the usage block."""

    def error(self, message):
        self.exit(2, f'error: {message} (see {self.prog} --help)\n')


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog='python -m hev_cruise_planner', description='Fuel-optimal cruising plans for a parallel HEV.')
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


class _OutputError(Exception):
    """Output that could not be written (stdout or a file), with the one-line reason."""


def _print(text: str) -> None:
    """``text`` and a newline on stdout, flushed; _OutputError if stdout cannot take it (full, closed pipe)."""
    try:
        sys.stdout.write(text + '\n')
        sys.stdout.flush()
    except OSError as exc:
        raise _OutputError(f'cannot write to stdout: {exc.strerror or exc}') from None


def _write(option: str, path: str, write) -> None:
    """``write(path)`` (draws a figure or writes a file there); _OutputError naming ``option`` if it fails."""
    try:
        write(path)
    except (OSError, ValueError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else exc
        raise _OutputError(f'{option} {path}: cannot write it: {reason}') from None


def _km_h(x: float) -> str:
    """A speed for an error line, compactly (1e+300, not 300 digits)."""
    return f'{x:.4g}'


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
    """None if ``path`` looks writable, else a one-line reason; checked before anything is computed.

    Its folder must exist and take a new file (a file is created there and removed: ``os.access`` says yes to
    root in /proc); an existing target must be a regular file that opens for writing, or a pipe. A device is
    refused: /dev/full takes nothing, /dev/null keeps nothing, a terminal is no place for a PNG. A write that
    fails later (a disk that fills up) is still caught when it is written.
    """
    folder = os.path.dirname(os.path.abspath(path))
    example = 'study.json' if option == '--json' else 'plan.png'
    if not os.path.isdir(folder):
        return f'{option} {path}: folder {folder} does not exist'
    if os.path.isdir(path):
        return f'{option} {path} is a folder; give a file name such as {example}'
    if not os.access(folder, os.W_OK):
        return f'{option} {path}: folder {folder} is not writable'
    try:
        tempfile.TemporaryFile(dir=folder).close()
    except OSError as exc:
        return f'{option} {path}: folder {folder} takes no new file: {exc.strerror or exc}'
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        return None
    except OSError as exc:
        return f'{option} {path}: {exc.strerror or exc}'
    if stat.S_ISFIFO(mode):
        return None
    if not stat.S_ISREG(mode):
        return f'{option} {path} is not a regular file (a device?); give a file name such as {example}'
    try:
        os.close(os.open(path, os.O_WRONLY | os.O_APPEND))      # opened, not truncated, nothing written
    except OSError as exc:
        return f'{option} {path}: cannot be written: {exc.strerror or exc}'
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
    except InvalidRequest as exc:
        return _fail(str(exc).replace('horizon_s', '--horizon-s').replace('nodes_per_phase', '--nodes'))
    lo, hi = planner.min_target_speed_mps * 3.6, planner.max_target_speed_mps * 3.6
    if not lo <= speed <= hi:
        return _fail(f'--speed-kmh {_km_h(speed)} is outside [{_km_h(lo)}, {_km_h(hi)}] km/h, the target speeds the '
                     'engine can hold alone')
    try:
        planner.validate(speed / 3.6, args.soc)
    except InvalidRequest as exc:
        return _fail(str(exc))
    try:
        plan = planner.solve(speed / 3.6, args.soc)
    except PlanningError as exc:
        return _fail(f'planning failed: {exc}', code=1)
    if args.plot:
        from .study.plotting import plot_plan
        _write('--plot', args.plot, lambda path: plot_plan(plan, path))
    if args.json:
        _print(jsonio.dumps(plan.to_dict()))
    else:
        _print(summary(plan) + (f'\n  plot            {args.plot}' if args.plot else ''))
    return 0


# --- closed-loop: the receding-horizon planner and the baseline driving the plant --------------------------

CLOSED_LOOP_MAX_DURATION_S = 7200.0


def _add_closed_loop_parser(sub) -> None:
    cl = sub.add_parser('closed-loop', help='drive the plant under the receding-horizon planner and the baseline')
    cl.add_argument('--mode', choices=('free', 'fixed'), required=True,
                    help='free: the speed may pulse around the target mean speed; fixed: speed held, SOC pulses')
    cl.add_argument('--speed-kmh', type=_float, required=True, help='target (mean) speed, km/h')
    cl.add_argument('--duration-s', type=_float, required=True, help='length of the drive, s')
    cl.add_argument('--replan-period-s', type=_float, required=True,
                    help=f'time between re-plans, s (at least the simulation step, {DEFAULT_STEP_S:g} s)')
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
    from .vehicle.pulse_cycles import cruise_speed_range_mps
    for name, value in (('--speed-kmh', args.speed_kmh), ('--duration-s', args.duration_s),
                        ('--replan-period-s', args.replan_period_s)):
        if not (math.isfinite(value) and value > 0):
            return None, f'{name} must be a positive finite number, got {value}'
    if args.duration_s > CLOSED_LOOP_MAX_DURATION_S:
        return None, f'--duration-s must be at most {CLOSED_LOOP_MAX_DURATION_S:g} s, got {args.duration_s:g}'
    if args.replan_period_s > args.duration_s:
        return None, (f'--replan-period-s ({args.replan_period_s:g} s) must not exceed --duration-s '
                      f'({args.duration_s:g} s)')
    if args.replan_period_s < DEFAULT_STEP_S:
        return None, (f'--replan-period-s must be at least the simulation step, {DEFAULT_STEP_S:g} s (the plant '
                      f're-plans at most once a step), got {args.replan_period_s:g}')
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
    lo, hi = (x * 3.6 for x in cruise_speed_range_mps(params))
    if not lo <= args.speed_kmh <= hi:
        return None, (f'--speed-kmh {_km_h(args.speed_kmh)} is outside [{_km_h(lo)}, {_km_h(hi)}] km/h, the target '
                      'speeds the engine can hold alone')
    if v0 is not None and not params.vehicle.min_speed < v0 / 3.6 <= params.max_speed:
        return None, (f'--initial-speed-kmh {_km_h(v0)} is outside ({_km_h(params.vehicle.min_speed * 3.6)}, '
                      f'{_km_h(params.max_speed * 3.6)}] km/h, the model\'s range')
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
        _write('--plot', args.plot, lambda path: plot_run(run, path))
    if args.json:
        _print(jsonio.dumps(report))
    else:
        ms = report['replan_time_ms']
        periodic_fuel = report['periodic_optimum_fuel_l_per_100km']
        _print(f"closed loop, {args.mode} mode at {args.speed_kmh:g} km/h for {result.duration_s:g} s on {result.road}"
               f" (mass error {args.mass_error_percent:+g} %)\n"
               f"  receding horizon {report['fuel_l_per_100km']:.4f} l/100 km, baseline "
               f"{report['baseline_fuel_l_per_100km']:.4f}: saving {report['fuel_saving_percent']:.2f} % "
               f"(SOC difference as fuel); periodic optimum "
               f"{periodic_fuel if periodic_fuel is None else round(periodic_fuel, 4)}\n"
               f"  mean speed (2nd half) {report['mean_speed_mps'] * 3.6:.2f} km/h, speed "
               f"{report['speed_min_mps'] * 3.6:.1f}-{report['speed_max_mps'] * 3.6:.1f} km/h, SOC "
               f"{report['soc_initial']:.3f} -> {report['soc_final']:.3f}\n"
               f"  {report['plans']} plans {report['plan_kinds']}, re-plan median {ms['median']:.0f} ms, "
               f"p99 {ms['p99']:.0f} ms, max {ms['max']:.0f} ms ({report['replans_out_of_time']} out of time); "
               f"{report['engine_starts']} engine starts")
    return 0


# --- closed-loop-study: drives across speeds, roads, mass errors and modes (study.closed_loop) ------------

def _add_closed_loop_study_parser(sub) -> None:
    """The ``closed-loop-study`` sub-command; lists are comma-separated, numbers are checked by
    :func:`_study_arguments` (so that a bad one gets one line, not argparse's usage)."""
    from .planning.receding import CLOSED_LOOP_HORIZON_S, DEFAULT_MAX_WALL_TIME_S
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
    st.add_argument('--replan-period-s', default='1',
                    help=f'time between re-plans, s (default 1, at least the simulation step, {DEFAULT_STEP_S:g} s)')
    st.add_argument('--replan-budget-s', default=str(DEFAULT_MAX_WALL_TIME_S),
                    help=f'wall-time budget of a re-plan, s (default {DEFAULT_MAX_WALL_TIME_S:g})')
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
    period = _number('--replan-period-s', args.replan_period_s, low=DEFAULT_STEP_S, high=duration)
    budget = _number('--replan-budget-s', args.replan_budget_s, low=0.0, high=600.0, low_open=True)
    horizon = _number('--horizon-s', args.horizon_s, low=5.0, high=600.0)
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
                duration_s=duration, options=dict(replan_period_s=period, replan_budget_s=budget, horizon_s=horizon,
                                                  soc=soc, hills_wavelength_m=wavelength))


def run_closed_loop_study(args) -> int:
    """CLI entry point (``python -m hev_cruise_planner closed-loop-study``): run, print the table, write."""
    from .study.closed_loop import plot_study, run_study, study_cases, study_table
    from .study.compute import ExecutorError
    from .study.plotting import write_file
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
    _print(f'{len(cases)} closed-loop drive pairs on {executor}'
           + (f'; {len(skipped)} (mode, speed) pairs skipped' if skipped else ''))
    try:
        rows = run_study(cases, workers=a['workers'], scheduler=args.scheduler, progress=not args.no_progress)
    except ExecutorError as exc:
        return _fail(str(exc))
    wall = time.perf_counter() - started
    for line in study_table(rows):
        _print(line)
    for s in skipped:
        _print(f"skipped: {s['mode']} at {s['speed_kmh']:g} km/h: {s['reason']}")
    failed = sum(not r['success'] for r in rows)
    if args.json:
        data = {'settings': {'speeds_kmh': a['speeds'], 'hills_percent': a['hills'],
                             'mass_errors_percent': a['errors'], 'modes': a['modes'], 'executor': executor,
                             'duration_s': a['duration_s'], **a['options'], 'config': a['params'].source_path},
                'drives': rows, 'skipped': skipped, 'wall_time_s': wall}
        _write('--json', args.json, lambda path: write_file(path, (jsonio.dumps(data) + '\n').encode('utf-8')))
        _print(f'wrote {args.json}')
    if args.plot and rows:
        _write('--plot', args.plot, lambda path: plot_study(rows, path, skipped))
        _print(f'drew {args.plot}')
    elif args.plot:
        _print(f'--plot {args.plot}: nothing drawn, no drive was run')
    _print(f'{len(rows)} drive pairs ({failed} failed) in {wall:.1f} s')
    return 1 if failed else 0


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.command == 'solve':
            return run_solve(args)
        if args.command == 'closed-loop':
            return run_closed_loop(args)
        if args.command == 'closed-loop-study':
            return run_closed_loop_study(args)
    except _OutputError as exc:
        _silence_stdout()
        return _fail(str(exc))
    from .study import run_figures
    return run_figures(args)


def _silence_stdout() -> None:
    """Point the process's stdout at /dev/null, so that Python's last flush at exit finds somewhere to put what
    is left (else it adds 'Exception ignored ... BrokenPipeError' to the one line). Not when a caller has
    replaced sys.stdout (tests capturing it): that is theirs."""
    if sys.stdout is not sys.__stdout__:
        return
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError):
        pass        # no file descriptor behind sys.stdout (embedded): nothing is flushed at exit


if __name__ == '__main__':
    sys.exit(main())
