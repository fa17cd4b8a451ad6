"""``traffic-study``: the followers against the ACC behind drive cycles x SUMO followers x modes (free, fixed), on the
study's executors (:mod:`hev_cruise_planner.study.traffic`); its figures (:mod:`hev_cruise_planner.study.traffic_plots`)
drawn from the run or redrawn from a saved ``--json`` file. Every argument is checked before anything is driven; a
bad one exits 2 with one line."""

from __future__ import annotations

import json
import math
import os
import time

from .. import jsonio
from ..vehicle.loader import load_params
from .output import check_output_file, fail, say, write_output

DEFAULT_CYCLES = 'hwfet,udds,us06'


def add_traffic_study_parser(sub) -> None:
    st = sub.add_parser('traffic-study', help='the follower against the ACC behind cycles x SUMO followers x modes')
    st.add_argument('--lead-cycles', default=DEFAULT_CYCLES, metavar='C1,C2,...',
                    help=f'lead cycles: hwfet, udds, us06 or time_s,speed_mps CSV files (default {DEFAULT_CYCLES})')
    st.add_argument('--followers', default='0,5', metavar='N1,N2,...',
                    help='SUMO cars behind the ego; 0 is the plain following harness, no SUMO (default 0,5)')
    st.add_argument('--modes', default='free',
                    help='the followers\' modes: free (speed pulse and glide), fixed (the ACC\'s speed, SOC pulse and '
                         'glide) or free,fixed (default free)')
    st.add_argument('--lanes', default='1', help='SUMO road: 1 lane or a 2-lane highway (default 1)')
    st.add_argument('--speed-kmh', default='130', help='set speed, km/h (default 130)')
    st.add_argument('--duration-s', default=None, help='length of each drive, s (default: each cycle\'s)')
    st.add_argument('--workers', default=None, help='worker processes (default: the CPU count)')
    st.add_argument('--scheduler', default=None, metavar='ADDR', help='run on the Dask scheduler at ADDR instead')
    st.add_argument('--json', default=None, metavar='FILE', help='write the settings and every drive pair as JSON')
    st.add_argument('--plot-fuel', default=None, metavar='FILE.png', help='draw fuel per cycle, follower and ACC')
    st.add_argument('--plot-gap-speed', default=None, metavar='FILE.png',
                    help='draw speed and gap over time against the ACC (the drives with --plot-followers)')
    st.add_argument('--plot-followers', default='0', metavar='N',
                    help='which drives --plot-gap-speed draws: those with N SUMO followers (default 0)')
    st.add_argument('--from-json', default=None, metavar='FILE',
                    help='draw the figures from a saved --json file instead of driving')
    st.add_argument('--no-progress', action='store_true', help='no progress bar on stderr')


class _Bad(ValueError):
    pass


def _whole(option: str, text: str, low: int, high: int) -> int:
    try:
        x = float(text)
    except ValueError:
        raise _Bad(f'{option}: not a number: {text!r}') from None
    if not (math.isfinite(x) and x == int(x) and low <= x <= high):
        raise _Bad(f'{option} must be whole numbers within [{low}, {high}], got {text}')
    return int(x)


def _items(option: str, text: str) -> list[str]:
    items = [t.strip() for t in str(text).split(',')]
    if not items or any(t == '' for t in items):
        raise _Bad(f'{option}: give a comma-separated list, got {text!r}')
    if len(set(items)) != len(items):
        raise _Bad(f'{option} lists an item more than once: {text!r}')
    return items


def _number(option: str, text: str, low: float, high: float) -> float:
    try:
        x = float(text)
    except ValueError:
        raise _Bad(f'{option}: not a number: {text!r}') from None
    if not (math.isfinite(x) and low < x <= high):
        raise _Bad(f'{option} must be within ({low:g}, {high:g}], got {text}')
    return x


def _arguments(args) -> dict:
    from ..study.traffic import traffic_study_cases
    from ..traffic.cycles import lead_trace
    from .traffic import MAX_FOLLOWERS, TRAFFIC_MAX_DURATION_S
    for option, path in (('--json', args.json), ('--plot-fuel', args.plot_fuel),
                         ('--plot-gap-speed', args.plot_gap_speed)):
        if path and (problem := check_output_file(path, option)):
            raise _Bad(problem)
    plot_followers = _whole('--plot-followers', args.plot_followers, 0, MAX_FOLLOWERS)
    if args.from_json is not None:
        return {'plot_followers': plot_followers}
    try:
        params = load_params()
    except ValueError as exc:
        raise _Bad(f'cannot load vehicle config: {exc}') from None
    cycles = _items('--lead-cycles', args.lead_cycles)
    for c in cycles:
        try:
            lead_trace(c)
        except ValueError as exc:
            raise _Bad(f'--lead-cycles: {exc}') from None
    followers = [_whole('--followers', n, 0, MAX_FOLLOWERS) for n in _items('--followers', args.followers)]
    lanes = _whole('--lanes', args.lanes, 1, 2)
    speed = _number('--speed-kmh', args.speed_kmh, params.vehicle.min_speed * 3.6, params.max_speed * 3.6)
    duration = None if args.duration_s is None else _number('--duration-s', args.duration_s, 0.0,
                                                            TRAFFIC_MAX_DURATION_S)
    modes = _items('--modes', args.modes)
    if args.plot_gap_speed and plot_followers not in followers:
        raise _Bad(f'--plot-followers {plot_followers} is not in --followers {args.followers}: nothing to draw')
    if lanes == 2 and 0 in followers:
        raise _Bad('--lanes 2 is a SUMO road: --followers 0 (the plain harness) has one lane')
    workers = None
    if args.workers is not None:
        if args.scheduler is not None:
            raise _Bad('--workers does not apply with --scheduler (the cluster has its workers)')
        workers = _whole('--workers', args.workers, 1, 1024)
    try:
        cases = traffic_study_cases(cycles, followers, modes, params=params, lanes=lanes, speed_kmh=speed,
                                    duration_s=duration)
    except ValueError as exc:
        raise _Bad(f'--modes: {exc}' if 'mode' in str(exc) else str(exc)) from None
    return {'cases': cases, 'workers': workers, 'plot_followers': plot_followers,
            'settings': {'lead_cycles': cycles, 'followers': followers, 'modes': modes, 'lanes': lanes,
                         'speed_kmh': speed, 'duration_s': duration, 'config': params.source_path}}


def _draw(args, rows: list[dict], plot_followers: int) -> None:
    from ..study.traffic_plots import plot_fuel, plot_gap_speed
    if args.plot_fuel:
        write_output('--plot-fuel', args.plot_fuel, lambda path: plot_fuel(rows, path))
        say(f'drew {args.plot_fuel}')
    if args.plot_gap_speed:
        write_output('--plot-gap-speed', args.plot_gap_speed,
                     lambda path: plot_gap_speed(rows, path, followers=plot_followers))
        say(f'drew {args.plot_gap_speed}')


def run_traffic_study_command(args) -> int:
    """CLI entry point: check, run (or read ``--from-json``), print the table, write and draw."""
    from ..study.compute import ExecutorError
    from ..study.plotting import write_file
    from ..study.traffic import run_traffic_study, traffic_study_table
    started = time.perf_counter()
    try:
        a = _arguments(args)
    except _Bad as exc:
        return fail(str(exc))
    if args.from_json is not None:
        try:
            with open(args.from_json, encoding='utf-8') as fh:
                rows = json.load(fh)['drives']
            if not isinstance(rows, list):
                raise TypeError('drives is not a list')
            lines = traffic_study_table(rows)
        except (OSError, ValueError, KeyError, TypeError) as exc:
            return fail(f'--from-json {args.from_json}: not a traffic-study file ({type(exc).__name__}: {exc})')
        for line in lines:
            say(line)
        _draw(args, rows, a['plot_followers'])       # nothing to draw: OutputError, one line (main)
        return 0
    executor = (f'Dask scheduler {args.scheduler}' if args.scheduler else 'this process' if a['workers'] == 1
                else f"process pool of {a['workers'] or os.cpu_count()} workers")
    say(f"{len(a['cases'])} traffic drive pairs on {executor}")
    try:
        rows = run_traffic_study(a['cases'], workers=a['workers'], scheduler=args.scheduler,
                                 progress=not args.no_progress)
    except ExecutorError as exc:
        return fail(str(exc))
    wall = time.perf_counter() - started
    for line in traffic_study_table(rows):
        say(line)
    failed = sum(not r['success'] for r in rows)
    if args.json:
        data = {'settings': {**a['settings'], 'executor': executor}, 'drives': rows, 'wall_time_s': wall}
        write_output('--json', args.json, lambda path: write_file(path, (jsonio.dumps(data) + '\n').encode('utf-8')))
        say(f'wrote {args.json}')
    _draw(args, rows, a['plot_followers'])
    say(f'{len(rows)} drive pairs ({failed} failed) in {wall:.1f} s')
    return 1 if failed else 0
