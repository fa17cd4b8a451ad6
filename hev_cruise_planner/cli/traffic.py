"""Car following on the command line: ``closed-loop --lead-cycle ...`` (the follower against the ACC behind a lead:
``--mode free`` the pulse-and-glide follower, :mod:`hev_cruise_planner.traffic.pg_follower`; ``--mode fixed`` the
ACC's speed law with the SOC pulse-and-glide split, :mod:`hev_cruise_planner.traffic.fixed_follow`) and
``traffic`` (the same two egos in the same SUMO traffic, :mod:`hev_cruise_planner.traffic.sumo`). Every argument
and file is checked before anything is simulated; a bad one exits 2 with one line."""

from __future__ import annotations

import math

from .. import jsonio
from ..traffic.cycles import lead_trace
from ..traffic.safety import GapBand
from ..traffic.speed_limit import read_speed_limit_csv
from ..vehicle.loader import load_params
from .output import fail, km_h, say, write_output

TRAFFIC_MAX_DURATION_S = 7200.0
MAX_FOLLOWERS = 200


def _number(text: str) -> float:
    import argparse
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'not a number: {text!r}') from None


def add_lead_arguments(parser) -> None:
    """``--lead-cycle``, ``--lead-initial-gap-m`` and ``--speed-limit-file`` (closed-loop and traffic)."""
    parser.add_argument('--lead-cycle', default=None, metavar='{hwfet,udds,us06,FILE.csv}',
                        help='a lead vehicle driving this EPA cycle (fastsim) or a time_s,speed_mps CSV file; the '
                             'planner then follows it (pulse and glide where the gap band allows it) and the '
                             'baseline is the ACC')
    parser.add_argument('--lead-initial-gap-m', type=_number, default=None,
                        help='the gap to the lead at the start, m (default: d0 + 2.1 s x the start speed)')
    parser.add_argument('--speed-limit-file', default=None, metavar='FILE.csv',
                        help='speed limits along the road: CSV with header distance_m,speed_limit_kmh (each from '
                             'its distance on); the target is the limit or --speed-kmh, whichever is lower')


def add_traffic_parser(sub) -> None:
    tr = sub.add_parser('traffic', help='the pulse-and-glide ego and the ACC ego in the same SUMO traffic')
    add_lead_arguments(tr)
    tr.add_argument('--followers', type=int, default=5, help='SUMO cars behind the ego (default 5)')
    tr.add_argument('--lanes', type=int, choices=(1, 2), default=1, help='1 lane, or a 2-lane highway')
    tr.add_argument('--duration-s', type=_number, default=None, help='length of the drive, s (default: the cycle)')
    tr.add_argument('--speed-kmh', type=_number, default=130.0, help='set speed, km/h (default 130)')
    tr.add_argument('--cut-in-at-s', type=_number, default=None, metavar='T',
                    help='with --lanes 2: a SUMO car cuts in between the ego and the lead at T s (forced lane change)')
    tr.add_argument('--mode', choices=('free', 'fixed'), default='free',
                    help='the follower: free (speed pulse and glide, default) or fixed (the ACC\'s speed, SOC pulse '
                         'and glide)')
    tr.add_argument('--json', action='store_true', help='print one JSON object instead of a summary')


def _lead_inputs(args, duration_s, speed_kmh):
    """(params, trace, speed limit, None) after checking them, or (None, None, None, one-line reason)."""
    if not (math.isfinite(speed_kmh) and speed_kmh > 0):
        return None, None, None, f'--speed-kmh must be a positive finite number, got {speed_kmh}'
    if duration_s is not None and not (math.isfinite(duration_s) and 0 < duration_s <= TRAFFIC_MAX_DURATION_S):
        return None, None, None, f'--duration-s must be within (0, {TRAFFIC_MAX_DURATION_S:g}] s, got {duration_s}'
    try:
        params = load_params()
    except ValueError as exc:
        return None, None, None, f'cannot load vehicle config: {exc}'
    if not params.vehicle.min_speed < speed_kmh / 3.6 <= params.max_speed:
        return None, None, None, (f'--speed-kmh {km_h(speed_kmh)} is outside the model\'s range '
                                  f'({km_h(params.vehicle.min_speed * 3.6)}, {km_h(params.max_speed * 3.6)}] km/h')
    trace = None
    if args.lead_cycle is not None:
        try:
            trace = lead_trace(args.lead_cycle)
        except ValueError as exc:
            return None, None, None, f'--lead-cycle: {exc}'
    gap = args.lead_initial_gap_m
    d0 = GapBand().standstill_gap_m
    if gap is not None and not (math.isfinite(gap) and d0 <= gap <= 1000.0):
        return None, None, None, f'--lead-initial-gap-m must be within [{d0:g}, 1000] m, got {gap}'
    limit = None
    if args.speed_limit_file is not None:
        try:
            limit = read_speed_limit_csv(args.speed_limit_file)
        except ValueError as exc:
            return None, None, None, f'--speed-limit-file: {exc}'
    return params, trace, limit, None


def _summary(d: dict, what: str) -> str:
    tg, ms, step = d['time_gap_s'], d['replan_time_ms'], d['step_time_ms']
    lead = d['baseline'] == 'acc'

    def f(x, spec='.1f'):
        return 'n/a' if x is None else format(x, spec)
    where = f"behind {d['lead']}" if lead else f"on the free road, speed limits {d.get('speed_limit_file')}"
    gaps = (f"  collisions {d['collisions']}, min gap {d['min_gap_m']:.2f} m, time gap p5/p50/p95 "
            f"{f(tg['p5'], '.2f')}/{f(tg['p50'], '.2f')}/{f(tg['p95'], '.2f')} s, " if lead else '  ')
    return (f"{what} {where} for {d['duration_s']:g} s\n"
            f"  {d.get('mode', 'free')}-mode follower {d['corrected_fuel_l_per_100km']:.4f} l/100 km "
            "(SOC difference as fuel), "
            f"{'ACC' if lead else 'cruise control'} {d['baseline_corrected_fuel_l_per_100km']:.4f}: saving "
            f"{d['fuel_saving_percent']:.2f} %\n"
            f"{gaps}safety overrides {d['safety_override_fraction'] * 100:.2f} % of steps, pulse and glide "
            f"{d['pulse_glide_fraction'] * 100:.1f} %, eco-following {d.get('eco_follow_fraction', 0.0) * 100:.1f} %"
            f"\n  engine starts {d['engine_starts']} (the {'ACC' if lead else 'cruise control'} "
            f"{d['baseline_engine_starts']}): saving with {d['start_penalty_l'] * 1e3:g} ml a start charged "
            f"{d['fuel_saving_with_start_penalty_percent']:.2f} %"
            f"\n  10 Hz steps: p50 {f(step['median'], '.2f')} ms, p99 {f(step['p99'], '.2f')} ms, max "
            f"{f(step['max'])} ms; re-plans {d['replans']}: p50 {f(ms['p50'])} ms, p99 {f(ms['p99'])} ms, max "
            f"{f(ms['max'])} ms")


def _signed(x) -> str:
    return 'n/a' if x is None else f'{x:+.2f} %'


def _metres(x) -> str:
    return 'n/a' if x is None else f'{x:.1f} m'


def run_following(args) -> int:
    """``closed-loop --lead-cycle``: the follower and the ACC behind the lead on the project's plant; without a
    lead (``--speed-limit-file`` alone), the same follower on the free road against the cruise control, both with
    the speed limit (:func:`~hev_cruise_planner.study.traffic.following_pair`)."""
    from ..study.traffic import following_pair
    what = '--lead-cycle' if args.lead_cycle is not None else '--speed-limit-file'
    if args.mode != 'free' and args.lead_cycle is None:
        return fail(f'{what} without --lead-cycle needs --mode free (the fixed-mode follower is the ACC\'s speed law '
                    'with its power split: behind a lead only)')
    if args.plot and args.lead_cycle is None:
        return fail('--plot with --speed-limit-file needs --lead-cycle for now (it draws the gap to the lead)')
    params, trace, limit, problem = _lead_inputs(args, args.duration_s, args.speed_kmh)
    if problem:
        return fail(problem)
    case_road = None
    if args.grade_file and trace is None:
        return fail('--grade-file with --speed-limit-file needs --lead-cycle for now (the follower plans the road as '
                    'flat; the free-road planner with a grade has no speed limit yet)')
    if args.grade_file:
        from ..vehicle.road import GradeProfile
        try:
            case_road = GradeProfile.from_csv(args.grade_file)
        except ValueError as exc:
            return fail(f'--grade-file: {exc}')
    v0 = None if args.initial_speed_kmh is None else args.initial_speed_kmh / 3.6
    if v0 is not None and not (math.isfinite(v0) and 0 <= v0 <= params.max_speed):
        return fail(f'--initial-speed-kmh must be within [0, {km_h(params.max_speed * 3.6)}] km/h')
    if trace is None and v0 is None:          # the free road starts at the target or the first limit, the lower
        v0 = min(args.speed_kmh / 3.6, limit.at(0.0))
    common = dict(duration_s=args.duration_s, initial_gap_m=args.lead_initial_gap_m, initial_speed_mps=v0,
                  soc0=args.soc, road=case_road, mass_error_percent=args.mass_error_percent)
    try:
        d, result, acc = following_pair(params, trace, args.speed_kmh / 3.6, speed_limit=limit,
                                        replan_period_s=args.replan_period_s, mode=args.mode, **common)
    except ValueError as exc:
        return fail(str(exc))
    d['speed_limit_file'] = args.speed_limit_file
    if args.plot:
        from ..study.traffic_plots import plot_following
        write_output('--plot', args.plot, lambda path: plot_following(d, result, acc, path))
    if args.trace_csv:
        from ..study.plotting import write_file
        from ..traffic.following import following_trace_csv
        text = following_trace_csv((result, acc), params.fuel.density)
        write_output('--trace-csv', args.trace_csv, lambda path: write_file(path, text.encode('utf-8')))
    say(jsonio.dumps(d) if args.json else _summary(d, f'closed loop, {args.mode}-mode follower'))
    return 0


def run_traffic_command(args) -> int:
    """``traffic``: both egos in the same SUMO traffic (:func:`~hev_cruise_planner.traffic.sumo.compare`)."""
    if args.lead_cycle is None:
        return fail('traffic needs --lead-cycle {hwfet,udds,us06,FILE.csv}')
    if not 0 <= args.followers <= MAX_FOLLOWERS:
        return fail(f'--followers must be within [0, {MAX_FOLLOWERS}], got {args.followers}')
    params, trace, limit, problem = _lead_inputs(args, args.duration_s, args.speed_kmh)
    if problem:
        return fail(problem)
    from ..study.traffic import sumo_pair
    from ..traffic.sumo import TrafficScenario
    cut_in = args.cut_in_at_s
    if cut_in is not None and args.lanes != 2:
        return fail('--cut-in-at-s needs --lanes 2 (the car cuts in from the other lane)')
    if cut_in is not None and not (math.isfinite(cut_in) and 0 < cut_in < (args.duration_s or trace.duration_s)):
        return fail(f'--cut-in-at-s must be within the drive (0, {args.duration_s or trace.duration_s:g}) s, '
                    f'got {cut_in}')
    common = dict(duration_s=args.duration_s, initial_gap_m=args.lead_initial_gap_m)
    try:
        scenario = TrafficScenario(lanes=args.lanes, followers=args.followers, cut_in_at_s=cut_in)
        d, _, _ = sumo_pair(params, trace, args.speed_kmh / 3.6, scenario, speed_limit=limit, mode=args.mode,
                            **common)
    except (ValueError, RuntimeError) as exc:
        return fail(str(exc))
    if args.json:
        say(jsonio.dumps(d))
    else:
        cut = d.get('cut_in')
        say(_summary(d, f"{d['sumo_version']}, {args.lanes} lane(s), {args.followers} followers")
            + f"\n  followers: fuel {_signed(d['followers_fuel_change_percent'])}, travel time "
              f"{_signed(d['followers_travel_time_change_percent'])} against the ACC ego"
            + ('' if not cut else f"\n  cut-in at {cut['time_s']:g} s: it left a gap of {_metres(cut['gap_m'])} "
                                  f"(was {_metres(cut['gap_before_m'])}); collisions {d['collisions']}, emergency "
                                  f"braking {d['emergency_braking']}"))
    return 0
