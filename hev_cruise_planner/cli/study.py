"""``closed-loop-study``: closed-loop drives across speeds, roads (rolling hills or generated roads), mass
errors and modes, on the study's executors (:mod:`hev_cruise_planner.study.closed_loop`,
:mod:`hev_cruise_planner.study.roads`)."""

from __future__ import annotations

import math
import os
import time
from collections import Counter

from .. import jsonio
from ..sim.drive import DEFAULT_STEP_S
from ..vehicle.loader import load_params
from .output import check_output_file, fail, say, write_output


def add_closed_loop_study_parser(sub) -> None:
    """The ``closed-loop-study`` sub-command; lists are comma-separated, numbers are checked by
    :func:`_study_arguments` (so that a bad one gets one line, not argparse's usage)."""
    from ..planning.horizon_defaults import DEFAULT_PLAN_ITERATIONS
    from ..planning.receding import CLOSED_LOOP_HORIZON_S
    from ..study.closed_loop import HILLS_WAVELENGTH_M
    st = sub.add_parser('closed-loop-study',
                        help='closed-loop drives across speeds, roads, mass errors and modes, on the study executors')
    st.add_argument('--speeds-kmh', required=True, metavar='V1,V2,...', help='target (mean) speeds, km/h')
    st.add_argument('--hills-percent', default='0', metavar='A1,A2,...',
                    help='roads: rolling-hills grade amplitudes, per cent (0 = flat; default 0)')
    st.add_argument('--hills-wavelength-m', default=str(HILLS_WAVELENGTH_M), metavar='L',
                    help=f'length of one hill (rise and descent), m (default {HILLS_WAVELENGTH_M:g})')
    st.add_argument('--roads', default=None, metavar='N',
                    help='instead of --hills-percent: N generated roads (road_families, the families in turn), '
                         'summarised as distributions with the worst road named')
    st.add_argument('--real-roads', default=None, metavar='NAMES',
                    help="instead of or beside --roads: real roads recorded in drives ('all', or names among "
                         'tsdc_42648, longhaul_00 ... longhaul_19; read out of the fastsim 2 wheel that '
                         'scripts/setup.sh downloads)')
    st.add_argument('--first-road-seed', default='0', metavar='S', help='seed of the first generated road (default 0)')
    st.add_argument('--roads-dir', default='roads', metavar='DIR',
                    help='where the generated and real roads are written as grade files (default ./roads)')
    st.add_argument('--mass-errors-percent', default='0', metavar='E1,E2,...',
                    help='the plant is this much heavier than the model, per cent (default 0)')
    st.add_argument('--modes', default='free,fixed', help='free, fixed or both (default free,fixed)')
    st.add_argument('--duration-s', default='600', help='length of each drive, s (default 600)')
    st.add_argument('--replan-period-s', default='1',
                    help=f'time between re-plans, s (default 1, at least the simulation step, {DEFAULT_STEP_S:g} s)')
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
    from ..planning.receding import CLOSED_LOOP_HORIZON_RANGE_S
    from ..sim.plant import MAX_MASS_ERROR_PERCENT
    from ..study.closed_loop import MAX_DURATION_S, MAX_HILLS_PERCENT
    from ..vehicle.pulse_cycles import cruise_speed_range_mps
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
    roads = None
    if args.roads is not None or args.real_roads is not None:
        if args.hills_percent != '0':
            raise _BadArgument('--roads or --real-roads and --hills-percent exclude each other (roads or rolling '
                               'hills)')
        roads = []
    if args.roads is not None:
        from ..vehicle.road_families import road_suite
        count = _number('--roads', args.roads, low=1, high=1000)
        seed = _number('--first-road-seed', args.first_road_seed, low=0, high=1e9)
        if count != int(count) or seed != int(seed):
            raise _BadArgument('--roads and --first-road-seed must be whole numbers')
        roads += road_suite(int(count), int(seed))
    if args.real_roads is not None:
        from ..study.real_roads import parse_real_roads, real_road
        try:
            names = parse_real_roads(args.real_roads)
            real_road(names[0])            # the wheel is there and readable (the study reads it again)
        except ValueError as exc:
            raise _BadArgument(str(exc)) from None
        roads += names
    if roads is not None:
        try:
            os.makedirs(args.roads_dir, exist_ok=True)
        except OSError as exc:
            raise _BadArgument(f'--roads-dir {args.roads_dir}: {exc.strerror}') from None
    return dict(params=params, speeds=speeds, hills=hills, errors=errors, modes=modes, workers=workers, roads=roads,
                duration_s=duration, options=dict(replan_period_s=period, replan_iterations=int(budget),
                                                  horizon_s=horizon, soc=soc, hills_wavelength_m=wavelength))


def run_closed_loop_study(args) -> int:
    """CLI entry point (``python -m hev_cruise_planner closed-loop-study``): run, print the table, write."""
    from ..study.closed_loop import plot_study, run_study, study_cases, study_table
    from ..study.compute import ExecutorError
    from ..study.plotting import write_file
    started = time.perf_counter()
    try:
        a = _study_arguments(args)
    except _BadArgument as exc:
        return fail(str(exc))
    if a['roads'] is None:
        cases, skipped = study_cases(a['speeds'], a['hills'], a['errors'], a['modes'], params=a['params'],
                                     duration_s=a['duration_s'], **a['options'])
    else:
        from ..study.roads import road_cases
        options = {k: v for k, v in a['options'].items() if k != 'hills_wavelength_m'}
        cases, skipped = road_cases(a['roads'], args.roads_dir, a['speeds'], a['modes'], a['errors'],
                                    params=a['params'], duration_s=a['duration_s'], **options)
    executor = (f"Dask scheduler {args.scheduler}" if args.scheduler else
                'this process' if a['workers'] == 1 else
                f"process pool of {a['workers'] or os.cpu_count()} workers")
    say(f'{len(cases)} closed-loop drive pairs on {executor}'
           + (f'; {len(skipped)} (mode, speed) pairs skipped' if skipped else ''))
    try:
        rows = run_study(cases, workers=a['workers'], scheduler=args.scheduler, progress=not args.no_progress)
    except ExecutorError as exc:
        return fail(str(exc))
    wall = time.perf_counter() - started
    for line in study_table(rows):
        say(line)
    for s in skipped:
        say(f"skipped: {s['mode']} at {s['speed_kmh']:g} km/h: {s['reason']}")
    summary = None
    if a['roads'] is not None:
        from ..study.roads import criteria_table, summarise, summary_table
        summary = summarise(rows)
        for line in summary_table(summary) + criteria_table(summary):
            say(line)
    failed = sum(not r['success'] for r in rows)
    if args.json:
        data = {'settings': {'speeds_kmh': a['speeds'], 'hills_percent': a['hills'],
                             'mass_errors_percent': a['errors'], 'modes': a['modes'], 'executor': executor,
                             'duration_s': a['duration_s'], **a['options'], 'config': a['params'].source_path},
                'drives': rows, 'skipped': skipped, 'wall_time_s': wall}
        if summary is not None:
            from ..study.roads import road_file_name
            data.update(roads=[road_file_name(r) for r in a['roads']], roads_dir=args.roads_dir, summary=summary)
        write_output('--json', args.json, lambda path: write_file(path, (jsonio.dumps(data) + '\n').encode('utf-8')))
        say(f'wrote {args.json}')
    if args.plot and rows:
        if summary is not None:
            from ..study.roads import plot_summary
            write_output('--plot', args.plot, lambda path: plot_summary(rows, path))
        else:
            write_output('--plot', args.plot, lambda path: plot_study(rows, path, skipped))
        say(f'drew {args.plot}')
    elif args.plot:
        say(f'--plot {args.plot}: nothing drawn, no drive was run')
    say(f'{len(rows)} drive pairs ({failed} failed) in {wall:.1f} s')
    return 1 if failed else 0
