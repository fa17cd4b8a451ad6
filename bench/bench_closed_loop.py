"""Closed-loop drives of issue 9's expectations: the receding-horizon planner against the baseline.

Runs each scenario as a case of the closed-loop study (``hev_cruise_planner.study.closed_loop``: the same
drives as ``python -m hev_cruise_planner closed-loop ... --json``), by default one after the other in this
process so that each drive's re-plans are timed alone, and prints the figures docs/closed_loop.md reports.
About 5-20 minutes on 2 cores.

    python bench/bench_closed_loop.py [--quick] [--plot-dir DIR] [--only N] [--workers N] [--breakdown]
                                      [--plain-every K]

``--quick``: 120 s drives instead of 600 s (a smoke run; the figures are not the documented ones).
``--workers N``: N drives at a time on a process pool (faster; each re-plan then shares the cores).
``--breakdown``: also where each drive's re-plans spend their time (Newton's method on the barrier problem
and IPOPT's solves of the closed-loop NLP, the plans' forward simulations, the hold candidates: each timed
where the planner calls it), one drive at a time in this process.
``--plain-every K``: the yardstick of issue 10, a plain IPOPT solve of the same problem in the same run: every
K-th re-plan that solved an NLP is recorded (its structure, parameters and measured state), and after the drive
that NLP is solved once more by IPOPT alone, from the planner's own cold start (the mechanism's), on a
transcription built apart with the planner's tolerance and iteration limit, with no guard, no check and no
deadline; its time is set against that re-plan's (guard, forward simulation, hold candidate and setpoints
included). One drive at a time in this process.
"""

import argparse
import contextlib
import copy
import os
import statistics
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)

from hev_cruise_planner.ocp.transcription import Transcription  # noqa: E402
from hev_cruise_planner.planning import choice, receding  # noqa: E402
from hev_cruise_planner.planning.controller import HorizonController  # noqa: E402
from hev_cruise_planner.planning.receding import HorizonPlanner  # noqa: E402
from hev_cruise_planner.study.closed_loop import ClosedLoopCase, run_study  # noqa: E402

PLAIN_SOLVE = Transcription.solve      # IPOPT itself, not Breakdown's timed wrapper of it
PLANNER_STARTS = HorizonPlanner.starts  # not PlainYardstick's recording wrapper of it
HILLS = os.path.join('docs', 'roads', 'rolling_hills_3pct.csv')     # relative: it appears in the figures' titles

SCENARIOS = [     # (name, mode, target km/h, other ClosedLoopCase fields)
    ('flat, free, 60 km/h', 'free', 60, {}),
    ('flat, free, 60 km/h from 40 km/h', 'free', 60, {'initial_speed_kmh': 40}),
    ('flat, fixed, 30 km/h', 'fixed', 30, {}),
    ('hills +-3 %, free, 60 km/h', 'free', 60, {'grade_file': HILLS}),
    ('hills +-3 %, free, 60 km/h, plant +5 % mass', 'free', 60, {'grade_file': HILLS, 'mass_error_percent': 5}),
]


def report(name: str, d: dict) -> str:
    if not d['success']:
        return f"{name}: failed: {d['status']}"
    target = d['target_speed_mps']
    periodic = d['periodic_optimum_fuel_l_per_100km']
    ms = d['replan_time_ms']
    return (f"{name} ({d['duration_s']:g} s, re-plan {d['replan_period_s']:g} s)\n"
            f"  planner {d['fuel_l_per_100km']:.4f} l/100 km, baseline {d['baseline_fuel_l_per_100km']:.4f}: "
            f"saving {d['fuel_saving_percent']:.2f} % (with {d['start_penalty_l'] * 1e3:g} ml per engine start "
            f"charged: {d['fuel_saving_with_start_penalty_percent']:.2f} %; {d['engine_starts']} starts)\n"
            f"  periodic optimum {periodic:.4f} l/100 km: planner "
            f"{100 * (d['fuel_l_per_100km'] / periodic - 1):+.2f} %"
            f" from it; SOC and speed put back to the start's: planner {d['energy_corrected_fuel_l_per_100km']:.4f}"
            f" ({100 * (d['energy_corrected_fuel_l_per_100km'] / periodic - 1):+.2f} % from the optimum), baseline "
            f"{d['baseline_energy_corrected_fuel_l_per_100km']:.4f}: "
            f"saving {d['energy_corrected_saving_percent']:.2f} %\n"
            f"  mean speed (2nd half) {d['mean_speed_mps'] / target * 100 - 100:+.3f} % of the target, speed "
            f"{d['speed_min_mps'] * 3.6:.1f}-{d['speed_max_mps'] * 3.6:.1f} km/h, SOC {d['soc_initial']:.4f} -> "
            f"{d['soc_final']:.4f} ({(d['soc_final'] - d['soc_initial']) * 100:+.3f} points)\n"
            f"  plans {d['plans']} {d['plan_kinds']}, failures {d['plan_failures']}, out of budget "
            f"{d['replans_out_of_time']} ({d['replan_budget_iterations']} iterations each); re-plan median "
            f"{ms['median']:.1f} ms, p99 {ms['p99']:.0f} ms, "
            f"max {ms['max']:.0f} ms; drives {d['wall_time_s']:.0f} s")


class Breakdown:
    """Times the parts of the re-plans while it is entered: Newton's method on the barrier problem
    (Transcription.solve_barrier, converged or not), IPOPT (Transcription.solve on a closed-loop NLP), the
    forward simulation (receding.confirm) and the hold candidate (choice.hold_candidate), wrapped where the
    planner looks them up; each call's wall time in ms, IPOPT's iterations and how many barrier attempts
    converged."""

    def __init__(self):
        self.ms = {'barrier Newton': [], 'IPOPT': [], 'forward simulation': [], 'hold candidate': []}
        self.iterations = []
        self.barrier_converged = 0

    def __enter__(self):
        self._saved = (Transcription.solve, Transcription.solve_barrier, receding.confirm, choice.hold_candidate)
        solve, solve_barrier, confirm, hold = self._saved

        def timed(name, function):
            def call(*args, **kwargs):
                started = time.perf_counter()
                try:
                    return function(*args, **kwargs)
                finally:
                    self.ms[name].append((time.perf_counter() - started) * 1e3)
            return call

        def timed_solve(tr, *args, **kwargs):
            if tr.spec.closed_loop is None:           # the periodic optimum the study compares with
                return solve(tr, *args, **kwargs)
            started = time.perf_counter()
            sol = solve(tr, *args, **kwargs)
            self.ms['IPOPT'].append((time.perf_counter() - started) * 1e3)
            self.iterations.append(sol.iterations)
            return sol

        def counted_barrier(tr, *args, **kwargs):
            sol = solve_barrier(tr, *args, **kwargs)
            self.barrier_converged += sol is not None
            return sol

        Transcription.solve = timed_solve
        Transcription.solve_barrier = timed('barrier Newton', counted_barrier)
        receding.confirm = timed('forward simulation', confirm)
        choice.hold_candidate = timed('hold candidate', hold)
        return self

    def __exit__(self, *exc):
        Transcription.solve, Transcription.solve_barrier, receding.confirm, choice.hold_candidate = self._saved

    def report(self) -> str:
        lines = []
        for name, ms in self.ms.items():
            if ms:
                ms = sorted(ms)
                p90 = ms[int(0.9 * (len(ms) - 1))]
                lines.append(f'  {name}: {len(ms)} calls, median {statistics.median(ms):.2f} ms, p90 {p90:.1f} ms, '
                             f'max {ms[-1]:.0f} ms, {sum(ms) / 1e3:.1f} s in all')
        if self.ms['barrier Newton']:
            lines.append(f"  barrier Newton converged in {self.barrier_converged} of {len(self.ms['barrier Newton'])} "
                         f"warm re-plans (the others went on to IPOPT)")
        if self.iterations:
            lines.append(f'  IPOPT iterations: median {statistics.median(self.iterations):g}, '
                         f'max {max(self.iterations)}')
        return '\n'.join(lines)


class PlainYardstick:
    """While entered: records every ``every``-th re-plan that solved an NLP (the NLP's structure, parameters
    and measured state, and the re-plan's time: HorizonController.plan, setpoints included); after the drive,
    :meth:`report` solves each recorded NLP once by plain IPOPT (module docstring) and sets the times side by
    side. The plain solves run after the drive, so that they are not timed as part of its re-plans."""

    timed = HorizonController       # whose ``plan`` is timed: the re-plan as the drive sees it

    def __init__(self, every: int):
        self.every = every
        self.recorded = []              # (re-plan ms, the problem)
        self._seen = 0

    def __enter__(self):
        self._saved = (self.timed.plan, HorizonPlanner.starts, HorizonPlanner.nlp_parameters)
        plan, starts, parameters = self._saved
        problem = {}

        def recorded_starts(planner, req, spec, elapsed_s, cold=None, held=False):
            # the structure's NLP with its free horizon: the one the cold start solves (a re-plan that keeps its
            # end, planning.held_end, solves its warm starts on the variant with T = end_s)
            problem.update(planner=planner, req=req, spec=spec, cold=cold)
            return starts(planner, req, spec, elapsed_s, cold, held)

        def recorded_parameters(planner, req, spec, grade, end_s=None):
            values = parameters(planner, req, spec, grade, end_s)
            problem['parameters'] = values
            return values

        def timed_plan(owner, *args, **kwargs):
            problem.clear()
            started = time.perf_counter()
            result = plan(owner, *args, **kwargs)
            replan_ms = (time.perf_counter() - started) * 1e3
            if 'spec' in problem and 'parameters' in problem:
                self._seen += 1
                if self._seen % self.every == 0:
                    self.recorded.append((replan_ms, dict(problem)))
            return result

        # the planner's two methods first: ``timed`` may be HorizonPlanner itself (a subclass's choice)
        HorizonPlanner.starts, HorizonPlanner.nlp_parameters = recorded_starts, recorded_parameters
        self.timed.plan = timed_plan
        return self

    def __exit__(self, *exc):
        plan, HorizonPlanner.starts, HorizonPlanner.nlp_parameters = self._saved
        self.timed.plan = plan

    @staticmethod
    def solve_plain(problem: dict, transcriptions: dict) -> tuple[float, int, bool]:
        """(ms, iterations, converged) of one plain IPOPT solve of a recorded NLP."""
        planner, req, spec = problem['planner'], problem['req'], problem['spec']
        if spec not in transcriptions:     # built outside the timing, as the planner builds its own beforehand
            transcriptions[spec] = Transcription(planner.params, spec, max_iter=planner.max_iter,
                                                 max_wall_time_s=1e9, tol=receding.NLP_TOL)
        tr = transcriptions[spec]
        # the planner's own cold start, the last of its starts (without a previous plan, the only one)
        guess = PLANNER_STARTS(planner, req, spec, None, problem['cold'])[-1].start
        guess = guess() if callable(guess) else copy.deepcopy(guess)     # not the planner's own arrays
        guess[0].speed_mps[0], guess[0].soc[0] = req.v0, req.soc_in      # as the planner sets its starts
        started = time.perf_counter()
        sol = PLAIN_SOLVE(tr, req.target, req.soc_in, guess, parameters=problem['parameters'])
        return (time.perf_counter() - started) * 1e3, sol.iterations, bool(sol.success)

    def report(self) -> str:
        if not self.recorded:
            return '  plain IPOPT: no re-plan solved an NLP'
        transcriptions = {}
        plain, iterations, ok = zip(*(self.solve_plain(problem, transcriptions) for _, problem in self.recorded))
        replan = [ms for ms, _ in self.recorded]
        # against converged solves only: IPOPT from the cold start may end without a point (under some of
        # OpenBLAS's kernels one of the test drive's four ends in Restoration_Failed), said by the count
        ratios = sorted(r / q for r, q, good in zip(replan, plain, ok) if good)
        text = (f'  plain IPOPT of the same NLP, every {self.every}th NLP re-plan, after the drive: {len(plain)} '
                f'solves ({sum(ok)} converged), median {statistics.median(plain):.2f} ms, median '
                f'{statistics.median(iterations):g} iterations; those re-plans: median '
                f'{statistics.median(replan):.2f} ms; re-plan / plain (where it converged): ')
        if not ratios:
            return text + 'none converged'
        return (text + f'median {statistics.median(ratios):.3f}, '
                f'p90 {ratios[int(0.9 * (len(ratios) - 1))]:.3f}, max {ratios[-1]:.3f}')


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--quick', action='store_true')
    ap.add_argument('--plot-dir', default=None)
    ap.add_argument('--only', type=int, default=None, help='run scenario number N only (0-based)')
    ap.add_argument('--workers', type=int, default=1, help='drives at a time (default 1: one after the other)')
    ap.add_argument('--breakdown', action='store_true', help="time the re-plans' parts (one drive at a time)")
    ap.add_argument('--plain-every', type=int, default=0, metavar='K',
                    help='a plain IPOPT solve of the same NLP after every K-th NLP re-plan (one drive at a time)')
    args = ap.parse_args()
    if (args.breakdown or args.plain_every) and args.workers != 1:
        ap.error('--breakdown and --plain-every time the drives in this process: use them with --workers 1')
    if args.plain_every < 0:
        ap.error('--plain-every must be >= 0')
    os.chdir(ROOT)                       # the hills file by its repository path (workers start here too)
    duration = 120.0 if args.quick else 600.0
    if args.plot_dir:
        os.makedirs(args.plot_dir, exist_ok=True)
    chosen = [(i, s) for i, s in enumerate(SCENARIOS) if args.only is None or i == args.only]
    cases = [ClosedLoopCase(mode, speed, duration, replan_period_s=1.0,
                            plot_path=(os.path.join(os.path.abspath(args.plot_dir), f'closed_loop_{i}.png')
                                       if args.plot_dir else None), **extra)
             for i, (_, mode, speed, extra) in chosen]
    if args.breakdown or args.plain_every:
        for (_, (name, *_)), case in zip(chosen, cases):
            with contextlib.ExitStack() as stack:
                parts = stack.enter_context(Breakdown()) if args.breakdown else None
                plain = stack.enter_context(PlainYardstick(args.plain_every)) if args.plain_every else None
                row, = run_study([case], workers=1, progress=False)
            print(report(name, row), flush=True)
            for timer in (parts, plain):
                if timer is not None:
                    print(timer.report(), flush=True)
        return 0
    rows = run_study(cases, workers=args.workers, progress=False)
    for (_, (name, *_)), row in zip(chosen, rows):
        print(report(name, row), flush=True)
        if row.get('plot_error'):
            print(f"  plot failed: {row['plot_error']}")
    return 0


if __name__ == '__main__':
    sys.exit(main())
