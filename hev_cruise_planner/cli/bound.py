"""``following-bound``: the least corrected fuel any follower of the plant can reach behind a lead inside the gap
band (:mod:`hev_cruise_planner.traffic.following_bound`), beside the ACC's on the same lead, the largest possible
saving and the bound's discretisation spread. Bad arguments and files exit 2 with one line."""

from __future__ import annotations

import math

from .. import jsonio
from ..traffic.acc import AccController
from ..traffic.cycles import lead_trace
from ..traffic.following import follow
from ..traffic.following_bound import LADDER, SOC_END_CONDITIONS, playback, playback_agreement, refinement_ladder
from ..traffic.lead import LeadVehicle
from ..traffic.safety import GapBand
from ..vehicle.loader import load_params
from .output import fail, say

ACC_SET_SPEED_KMH = 130.0        # the ACC's set speed, as closed-loop --lead-cycle drives it (--speed-kmh 130)


def add_bound_parser(sub) -> None:
    b = sub.add_parser('following-bound', help='the fuel-optimal follower with perfect preview (DP): a lower bound '
                                               'on any follower\'s fuel behind a lead')
    b.add_argument('--lead-cycle', required=True, metavar='{hwfet,udds,us06,FILE.csv}',
                   help='the lead: an EPA cycle (fastsim) or a time_s,speed_mps CSV file')
    b.add_argument('--lead-initial-gap-m', type=float, default=None,
                   help='the gap to the lead at the start, m (default: d0 + 2.1 s x the start speed)')
    b.add_argument('--soc-end', choices=SOC_END_CONDITIONS[:2], default='limits',
                   help='the SOC at the end: within its limits (default: the bound on the harness\'s corrected '
                        'fuel) or back at the start (charge-sustaining)')
    b.add_argument('--quick', action='store_true', help='the first (coarsest) grid of the ladder only')
    b.add_argument('--playback', action='store_true',
                   help='also replay the finest optimum on the plant and compare it with the DP')
    b.add_argument('--json', action='store_true', help='print one JSON object instead of a summary')


def run_bound(args) -> int:
    gap = args.lead_initial_gap_m
    d0 = GapBand().standstill_gap_m
    if gap is not None and not (math.isfinite(gap) and d0 <= gap <= 1000.0):
        return fail(f'--lead-initial-gap-m must be within [{d0:g}, 1000] m, got {gap}')
    try:
        params = load_params()
    except ValueError as exc:
        return fail(f'cannot load vehicle config: {exc}')
    try:
        trace = lead_trace(args.lead_cycle)
    except ValueError as exc:
        return fail(f'--lead-cycle: {exc}')
    if float(max(trace.speed_mps)) > params.max_speed:
        return fail(f'--lead-cycle: the lead reaches {max(trace.speed_mps):.1f} m/s, beyond the car\'s '
                    f'{params.max_speed:.1f} m/s')
    grids = LADDER[:1] if args.quick else LADDER
    try:
        ladder = refinement_ladder(params, trace, grids=grids, soc_end=args.soc_end, initial_gap_m=gap)
    except ValueError as exc:
        return fail(f'following-bound: {exc}')
    finest = ladder['runs'][-1]
    acc = follow(params, AccController(params, ACC_SET_SPEED_KMH / 3.6), LeadVehicle(trace),
                 duration_s=finest.duration_s, initial_gap_m=gap)
    acc_fuel = acc.corrected_fuel_l_per_100km
    bound = ladder['bound_l_per_100km']
    report = {'lead': trace.name, 'duration_s': finest.duration_s, 'soc_end': args.soc_end,
              'bound_l_per_100km': bound, 'spread_l_per_100km': ladder['spread_l_per_100km'],
              'acc_l_per_100km': acc_fuel, 'largest_saving_percent': 100.0 * (1.0 - bound / acc_fuel),
              'largest_saving_range_percent': [100.0 * (1.0 - (bound + ladder['spread_l_per_100km']) / acc_fuel),
                                               100.0 * (1.0 - (bound - ladder['spread_l_per_100km']) / acc_fuel)],
              'runs': [r.to_dict() for r in ladder['runs']]}
    if args.playback:
        report['playback'] = playback_agreement(params, finest, playback(params, finest, trace, initial_gap_m=gap))
    if args.json:
        say(jsonio.dumps(report))
        return 0
    say(f"behind {trace.name} for {finest.duration_s:g} s, SOC at the end {args.soc_end}\n"
        f"  bound {bound:.4f} l/100 km (+- {ladder['spread_l_per_100km']:.4f}, the spread over "
        f"{len(grids)} grid(s)), the ACC {acc_fuel:.4f}: the largest saving {report['largest_saving_percent']:.2f} %")
    for r in ladder['runs']:
        say(f"  {r.grid.label()}: {r.bound_l_per_100km:.4f} l/100 km (price factor {r.price_factor:.4f}, "
            f"{r.wall_time_s:.1f} s)")
    if args.playback:
        pb = report['playback']
        say(f"  playback on the plant: {pb['playback_l_per_100km']:.4f} against the DP's {pb['dp_l_per_100km']:.4f} "
            f"l/100 km at the DP's price ({pb['difference_percent']:+.2f} %), overrides "
            f"{pb['safety_override_fraction'] * 100:.1f} %")
    return 0
