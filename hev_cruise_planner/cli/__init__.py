"""Command line: ``python -m hev_cruise_planner solve ...``, ``figures`` (see :mod:`.study`),
``closed-loop`` (a drive under the receding-horizon planner against the baseline cruise control, see
docs/closed_loop.md; with ``--lead-cycle`` behind a lead, against the ACC, docs/traffic.md), ``traffic`` (the same
in SUMO, :mod:`.traffic`), ``traffic-study`` (cycles x SUMO followers x modes, :mod:`.traffic_study`) and
``closed-loop-study`` (many such drives on the study's executors, :mod:`.study.closed_loop`) and
``following-bound`` (the fuel-optimal follower with perfect preview, a lower bound, :mod:`.bound`).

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
import sys

from .. import jsonio
from ..errors import InvalidRequest, PlanningError
from ..planning.periodic import CruisePlanner
from ..planning.receding import DEFAULT_GRADE_ROUNDING_STEPS
from ..sim.drive import DEFAULT_STEP_S
from ..vehicle.loader import load_params
from .bound import add_bound_parser, run_bound
from .output import OutputError, check_output_file, fail, km_h, say, silence_stdout, write_output
from .study import add_closed_loop_study_parser, run_closed_loop_study
from .traffic import add_lead_arguments, add_traffic_parser, run_following, run_traffic_command
from .traffic_study import add_traffic_study_parser, run_traffic_study_command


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
    add_closed_loop_study_parser(sub)
    add_traffic_parser(sub)
    add_traffic_study_parser(sub)
    add_bound_parser(sub)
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

def run_solve(args) -> int:
    speed = args.speed_kmh
    if not math.isfinite(speed) or speed <= 0:
        return fail(f'--speed-kmh must be a positive finite number, got {speed}')
    if args.plot and (problem := check_output_file(args.plot, '--plot')):
        return fail(problem)
    try:
        params = load_params(args.config)
    except ValueError as exc:
        return fail(f'cannot load vehicle config: {exc}')
    try:
        planner = CruisePlanner(params, mode=args.mode, horizon_s=args.horizon_s, nodes_per_phase=args.nodes)
    except InvalidRequest as exc:
        return fail(str(exc).replace('horizon_s', '--horizon-s').replace('nodes_per_phase', '--nodes'))
    lo, hi = planner.min_target_speed_mps * 3.6, planner.max_target_speed_mps * 3.6
    if not lo <= speed <= hi:
        return fail(f'--speed-kmh {km_h(speed)} is outside [{km_h(lo)}, {km_h(hi)}] km/h, the target speeds the '
                     'engine can hold alone')
    try:
        planner.validate(speed / 3.6, args.soc)
    except InvalidRequest as exc:
        return fail(str(exc))
    try:
        plan = planner.solve(speed / 3.6, args.soc)
    except PlanningError as exc:
        return fail(f'planning failed: {exc}', code=1)
    if args.plot:
        from ..study.plotting import plot_plan
        write_output('--plot', args.plot, lambda path: plot_plan(plan, path))
    if args.json:
        say(jsonio.dumps(plan.to_dict()))
    else:
        say(summary(plan) + (f'\n  plot            {args.plot}' if args.plot else ''))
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
    cl.add_argument('--trace-csv', default=None, metavar='FILE.csv',
                    help='write both drives, step by step, as CSV (columns in docs/closed_loop.md; with a lead or a '
                         'speed limit also the gap, the lead\'s speed and the safety override, docs/traffic.md)')
    add_lead_arguments(cl)


def _closed_loop_case(args):
    """(case, None) after checking every argument, or (None, one-line reason); nothing is simulated before."""
    from ..sim.plant import MAX_MASS_ERROR_PERCENT
    from ..study.closed_loop import ClosedLoopCase
    from ..vehicle.pulse_cycles import cruise_speed_range_mps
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
    for option, path in (('--plot', args.plot), ('--trace-csv', args.trace_csv)):
        if path and (problem := check_output_file(path, option)):
            return None, problem
    try:
        params = load_params()
    except ValueError as exc:
        return None, f'cannot load vehicle config: {exc}'
    lo, hi = (x * 3.6 for x in cruise_speed_range_mps(params))
    if not lo <= args.speed_kmh <= hi:
        return None, (f'--speed-kmh {km_h(args.speed_kmh)} is outside [{km_h(lo)}, {km_h(hi)}] km/h, the target '
                      'speeds the engine can hold alone')
    if v0 is not None and not params.vehicle.min_speed < v0 / 3.6 <= params.max_speed:
        return None, (f'--initial-speed-kmh {km_h(v0)} is outside ({km_h(params.vehicle.min_speed * 3.6)}, '
                      f'{km_h(params.max_speed * 3.6)}] km/h, the model\'s range')
    from ..planning.receding import CLOSED_LOOP_HORIZON_S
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
    from ..sim.plant import PlantError
    from ..study.closed_loop import drive_case, plot_run
    if args.lead_cycle is None and args.lead_initial_gap_m is not None:
        return fail('--lead-initial-gap-m needs --lead-cycle')
    following = args.lead_cycle is not None or args.speed_limit_file is not None
    case, problem = _closed_loop_case(args)
    if problem:
        return fail(problem)
    if following:
        return run_following(args)
    try:
        run = drive_case(case)
    except InvalidRequest as exc:
        return fail(str(exc).replace('horizon_s', '--horizon-s').replace('measured speed', '--initial-speed-kmh'))
    except (PlantError, PlanningError) as exc:
        return fail(f'drive failed: {exc}', code=1)
    except ValueError as exc:
        return fail(str(exc))
    report, result = run.report, run.result
    if args.plot:
        write_output('--plot', args.plot, lambda path: plot_run(run, path))
    if args.trace_csv:
        from ..sim.drive import trace_csv
        from ..study.plotting import write_file
        text = trace_csv((result, run.baseline), case.params.fuel.density)
        write_output('--trace-csv', args.trace_csv, lambda path: write_file(path, text.encode('utf-8')))
    if args.json:
        say(jsonio.dumps(report))
    else:
        ms = report['replan_time_ms']
        periodic_fuel = report['periodic_optimum_fuel_l_per_100km']
        say(f"closed loop, {args.mode} mode at {args.speed_kmh:g} km/h for {result.duration_s:g} s on {result.road}"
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

def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.command == 'solve':
            return run_solve(args)
        if args.command == 'closed-loop':
            return run_closed_loop(args)
        if args.command == 'closed-loop-study':
            return run_closed_loop_study(args)
        if args.command == 'traffic':
            return run_traffic_command(args)
        if args.command == 'traffic-study':
            return run_traffic_study_command(args)
        if args.command == 'following-bound':
            return run_bound(args)
    except OutputError as exc:
        silence_stdout()
        return fail(str(exc))
    from ..study import run_figures
    return run_figures(args)


if __name__ == '__main__':
    sys.exit(main())
