"""The closed-loop study: drives under the receding-horizon planner against the baseline cruise control.

One **case** (:class:`ClosedLoopCase`) is one drive pair: the plant (:mod:`..plant`, with the case's mass
error) driven for ``duration_s`` on the case's road, once under :class:`~..horizon.HorizonController`
(re-planned every ``replan_period_s``) and once, from the same start, under the baseline
:class:`~..drive.BaselineCruiseController`. :func:`drive_case` runs it in this process and returns both
drives and the report (:func:`closed_loop_report`, the JSON object of ``python -m hev_cruise_planner
closed-loop``, which is one case). :func:`run_case` is the same as a study task: case in, a JSON-ready dict
out (the report, the case's settings, ``success``/``status``), never raising for a failed drive (an
unexpected exception, a bug, is kept in ``status`` with the file and line where it was raised).

The **study** (:func:`study_cases`, :func:`run_study`) is the grid of target speeds x roads (flat, or
rolling hills of an amplitude: :func:`~..road.rolling_hills`, grade A sin(2 pi s / wavelength)) x mass
errors x modes, each drive independent, run on the figures study's :class:`~.compute.Runner`: a process
pool by default, or a ``concurrent.futures`` executor, a Dask ``distributed.Client`` or a Dask scheduler
address. A (mode, speed) pair whose periodic orbit does not beat constant speed (above the mode's
break-even speed) is skipped: there the planner holds the target on every re-plan, i.e. drives the baseline.

Command line::

    python -m hev_cruise_planner closed-loop-study --speeds-kmh 40,60,80 [--hills-percent 0,3]
        [--mass-errors-percent 0,5] [--modes free,fixed] [--duration-s 600] [--replan-period-s 1]
        [--workers N | --scheduler ADDR] [--json FILE] [--plot FILE.png]

Determinism: each re-plan is budgeted in solver iterations (``replan_iterations``, HorizonPlanner's
``max_plan_iterations``; DEFAULT_PLAN_ITERATIONS is what the node's 0.8 s allow), not in wall time, so a drive
depends on nothing but its case and gives the same numbers on any machine, loaded or not, and on any executor.
The re-plans' wall times are measured and reported only (``replan_time_ms``).
Pure Python, no ROS.
"""

from __future__ import annotations

import math
import os
import time
from collections import Counter
from dataclasses import asdict, dataclass, field

import numpy as np

from .. import jsonio
from ..errors import InvalidRequest, PlanningError
from ..planning.controller import HorizonController
from ..planning.horizon_defaults import DEFAULT_PLAN_ITERATIONS
from ..planning.periodic import CruisePlanner
from ..planning.plan import ENGINE_ON_THRESHOLD_W
from ..planning.receding import CLOSED_LOOP_HORIZON_S, HorizonPlanner
from ..sim.baseline import BaselineCruiseController
from ..sim.drive import DriveResult, drive
from ..sim.plant import PlantError
from ..vehicle.equivalence import distance_fuel_equivalent_l, kinetic_fuel_equivalent_l
from ..vehicle.loader import load_params
from ..vehicle.params import HEVParams
from ..vehicle.road import GradeProfile, rolling_hills
from .compute import Runner, unexpected_failure

HILLS_WAVELENGTH_M = 2000.0          # rolling hills: one rise and one descent every 2 km (docs/roads)
HILLS_MIN_LENGTH_M = 20000.0         # ... over at least 20 km, and at least twice the drive at the target speed
MAX_DURATION_S = 7200.0              # a drive's length is at most 2 h (the plant's traces are kept in memory)
MAX_HILLS_PERCENT = 10.0             # steeper rolling hills are beyond what the planner is meant for
SOC_CORRECTION = ('fuel_l_per_100km = (fuel burnt + fuel equivalent of SOC_initial - SOC_final) / distance; '
                  'the equivalent is the chemical energy of the SOC difference at the sweet-spot efficiency '
                  'and the charging-path efficiency (drive.soc_fuel_equivalent_l)')


@dataclass(frozen=True)
class ClosedLoopCase:
    """One drive pair (speeds km/h, times s, grades and errors in per cent, SOC a fraction).

    The road is the CSV ``grade_file`` if given, else rolling hills of ``hills_percent`` amplitude (0: flat)
    and ``hills_wavelength_m``. ``replan_iterations``: the budget of each re-plan in solver iterations
    (``HorizonPlanner(max_plan_iterations=...)``); ``grade_rounding_steps``: ``HorizonPlanner``'s.
    ``plot_path``: :func:`run_case` draws the drives there (a path on the worker's file system). ``params``:
    the model's vehicle (default: the bundled file).
    """

    mode: str
    speed_kmh: float
    duration_s: float
    replan_period_s: float = 1.0
    initial_speed_kmh: float | None = None
    soc: float = 0.5
    hills_percent: float = 0.0
    hills_wavelength_m: float = HILLS_WAVELENGTH_M
    grade_file: str | None = None
    mass_error_percent: float = 0.0
    horizon_s: float = CLOSED_LOOP_HORIZON_S
    replan_iterations: int = DEFAULT_PLAN_ITERATIONS
    grade_rounding_steps: float | None = None      # None: the mode's default (HorizonPlanner)
    plot_path: str | None = None
    params: HEVParams | None = field(default=None, repr=False, compare=False)

    @property
    def target_speed_mps(self) -> float:
        return self.speed_kmh / 3.6

    @property
    def initial_speed_mps(self) -> float:
        return self.target_speed_mps if self.initial_speed_kmh is None else self.initial_speed_kmh / 3.6

    def road(self) -> GradeProfile:
        """The road of the drive; ValueError (one line) for a bad grade file or amplitude."""
        if self.grade_file is not None:
            return GradeProfile.from_csv(self.grade_file)
        if self.hills_percent == 0.0:
            return GradeProfile.flat()
        reach = max(HILLS_MIN_LENGTH_M, 2.0 * self.target_speed_mps * self.duration_s)
        length = self.hills_wavelength_m * math.ceil(reach / self.hills_wavelength_m - 1e-9)   # whole hills
        return rolling_hills(self.hills_percent, self.hills_wavelength_m, length)

    def settings(self) -> dict:
        """The case as plain data (no vehicle object; its file under ``config``)."""
        d = {k: v for k, v in asdict(self).items() if k != 'params'}
        d['config'] = self.params.source_path if self.params is not None else None
        return d


@dataclass
class ClosedLoopRun:
    """What :func:`drive_case` returns: the report and both drives (with their traces)."""

    case: ClosedLoopCase
    report: dict
    result: DriveResult
    baseline: DriveResult
    controller: HorizonController


def engine_starts(engine_power_w) -> int:
    """Engine starts in a drive's engine power trace (off-to-on steps, ENGINE_ON_THRESHOLD_W)."""
    on = np.asarray(engine_power_w) > ENGINE_ON_THRESHOLD_W
    return int(np.sum(on[1:] & ~on[:-1]))


def closed_loop_report(case: ClosedLoopCase, result: DriveResult, baseline: DriveResult, periodic_fuel,
                       planner: HorizonPlanner, controller: HorizonController) -> dict:
    """The JSON object of ``closed-loop`` (keys documented in docs/closed_loop.md)."""
    saving = ((baseline.corrected_fuel_l_per_100km - result.corrected_fuel_l_per_100km)
              / baseline.corrected_fuel_l_per_100km * 100.0)
    starts = engine_starts(result.traces['engine_power_w'])
    base_starts = engine_starts(baseline.traces['engine_power_w'])
    penalty = planner.start_penalty_l

    def with_starts(r, n):
        return (r.fuel_l + r.soc_fuel_equivalent_l + n * penalty) / r.distance_m * 1e5
    base_with_starts = with_starts(baseline, base_starts)
    saving_starts = (base_with_starts - with_starts(result, starts)) / base_with_starts * 100

    def with_energy(r):
        """SOC and kinetic energy both put back to the start's: a drive that ends mid-pulse, faster than it
        started, has bought speed it did not use (horizon.kinetic_fuel_equivalent_l)."""
        v_start, v_end = float(r.traces['speed_mps'][0]), float(r.traces['speed_mps'][-1])
        ke = kinetic_fuel_equivalent_l(planner.params, v_end, v_start)
        return (r.fuel_l + r.soc_fuel_equivalent_l + ke) / r.distance_m * 1e5
    energy, base_energy = with_energy(result), with_energy(baseline)

    def at_equal_end(r):
        """Fuel per distance with the drive brought to the virtual vehicle's end state: distance v_e T (the
        distance's equivalent at equal time), speed v_e and the start's SOC (equivalence.distance_fuel_equivalent_l,
        kinetic_fuel_equivalent_l, soc_fuel_equivalent_l), per v_e T."""
        target, v_end = case.target_speed_mps, float(r.traces['speed_mps'][-1])
        ideal = target * r.duration_s
        fuel = (r.fuel_l + r.soc_fuel_equivalent_l + kinetic_fuel_equivalent_l(planner.params, v_end, target)
                + distance_fuel_equivalent_l(planner.params, ideal - r.distance_m, target))
        return fuel / ideal * 1e5
    equal, base_equal = at_equal_end(result), at_equal_end(baseline)
    return {
        'mode': case.mode, 'target_speed_mps': case.target_speed_mps, 'duration_s': result.duration_s,
        'replan_period_s': case.replan_period_s, 'horizon_s': planner.horizon_s, 'road': result.road,
        'mass_error_percent': case.mass_error_percent,
        'fuel_l_per_100km': result.corrected_fuel_l_per_100km,
        'baseline_fuel_l_per_100km': baseline.corrected_fuel_l_per_100km,
        'fuel_saving_percent': saving,
        'burnt_fuel_l_per_100km': result.fuel_l_per_100km,
        'baseline_burnt_fuel_l_per_100km': baseline.fuel_l_per_100km,
        'soc_fuel_equivalent_l': result.soc_fuel_equivalent_l,
        'baseline_soc_fuel_equivalent_l': baseline.soc_fuel_equivalent_l,
        'soc_correction': SOC_CORRECTION,
        'periodic_optimum_fuel_l_per_100km': periodic_fuel,
        'mean_speed_mps': result.mean_speed_mps, 'speed_min_mps': result.speed_min_mps,
        'speed_max_mps': result.speed_max_mps, 'soc_initial': result.soc_initial, 'soc_final': result.soc_final,
        'plans': result.plans, 'plan_failures': result.plan_failures, 'replan_time_ms': result.replan_time_ms,
        'replan_budget_iterations': planner.max_plan_iterations, 'grade_rounding_steps': planner.grade_rounding_steps,
        'replans_out_of_time': sum(p.out_of_time for p in controller.plans),
        'replans_following_previous_plan': controller.kept,
        'plan_kinds': dict(Counter(str(p.kind) for p in controller.plans)),
        'engine_starts': starts, 'baseline_engine_starts': base_starts, 'start_penalty_l': penalty,
        'fuel_saving_with_start_penalty_percent': saving_starts,
        'energy_corrected_fuel_l_per_100km': energy, 'baseline_energy_corrected_fuel_l_per_100km': base_energy,
        'energy_corrected_saving_percent': (base_energy - energy) / base_energy * 100.0,
        'fuel_at_equal_distance_and_time_l_per_100km': equal,
        'baseline_fuel_at_equal_distance_and_time_l_per_100km': base_equal,
        'saving_at_equal_distance_and_time_percent': (base_equal - equal) / base_equal * 100.0,
        'drive_mean_speed_mps': result.distance_m / result.duration_s,
        'final_speed_mps': float(result.traces['speed_mps'][-1]),
        'distance_m': result.distance_m, 'brake_energy_j': result.brake_energy_j,
        'baseline': {'mean_speed_mps': baseline.mean_speed_mps, 'speed_min_mps': baseline.speed_min_mps,
                     'speed_max_mps': baseline.speed_max_mps, 'soc_final': baseline.soc_final,
                     'distance_m': baseline.distance_m, 'brake_energy_j': baseline.brake_energy_j,
                     'drive_mean_speed_mps': baseline.distance_m / baseline.duration_s},
        'build_time_s': controller.build_time_s,
        'wall_time_s': result.wall_time_s + baseline.wall_time_s,
    }


def periodic_optimum_fuel(params: HEVParams, mode: str, target_speed_mps: float, soc: float):
    """Today's periodic optimum at the target (flat road, paper horizon), l/100 km; None if none is found."""
    b = params.battery
    try:
        return CruisePlanner(params, mode=mode).solve(target_speed_mps, min(max(soc, b.soc_min), b.soc_max)
                                                      ).fuel_l_per_100km
    except (InvalidRequest, PlanningError):
        return None


def drive_case(case: ClosedLoopCase) -> ClosedLoopRun:
    """Run one case in this process.

    Raises :class:`~..planner.InvalidRequest` for a request the planner refuses and ValueError for a bad
    road or drive argument (both before anything is simulated), :class:`~..plant.PlantError` or
    :class:`~..planner.PlanningError` if a drive fails.
    """
    p = case.params or load_params()
    target, v0 = case.target_speed_mps, case.initial_speed_mps
    planner = HorizonPlanner(p, case.mode, case.horizon_s, max_plan_iterations=case.replan_iterations,
                             grade_rounding_steps=case.grade_rounding_steps)
    planner.validate(v0, case.soc, target)
    road = case.road()
    controller = HorizonController(planner, target)
    common = dict(duration_s=case.duration_s, initial_speed_mps=v0, soc0=case.soc, road=road,
                  mass_error_percent=case.mass_error_percent)
    result = drive(p, controller, replan_period_s=case.replan_period_s,
                   preview_m=planner.preview_length_m(target) + 2 * planner.preview_step_m, **common)
    baseline = drive(p, BaselineCruiseController(p, target), **common)
    periodic = periodic_optimum_fuel(p, case.mode, target, case.soc)
    report = closed_loop_report(case, result, baseline, periodic, planner, controller)
    return ClosedLoopRun(case, report, result, baseline, controller)


def plot_run(run: ClosedLoopRun, path: str) -> None:
    """Speed, SOC, grade and powers over distance, planner against baseline (``--plot`` of closed-loop)."""
    from .plotting import plot_drive
    c = run.case
    plot_drive([run.result, run.baseline], path, title=f'{c.mode} mode, {c.speed_kmh:g} km/h, {run.result.road}, '
                                                       f'mass error {c.mass_error_percent:+g} %')


def run_case(case: ClosedLoopCase) -> dict:
    """A study task (module level, so it pickles): the report of :func:`drive_case` with ``case`` (its
    settings), ``success`` True and ``status`` 'ok', or, if the drive failed, ``success`` False and the reason
    in ``status``; JSON-ready. ``worker_wall_time_s``: the whole task, planner builds and periodic optimum
    included."""
    started = time.perf_counter()
    row = {'case': case.settings()}
    try:
        run = drive_case(case)
    except (InvalidRequest, PlantError, PlanningError, ValueError) as exc:
        row.update({'success': False, 'status': f'{type(exc).__name__}: {exc}'})
    except Exception as exc:       # a bug: kept with where it happened, so that one drive does not end a study
        row.update({'success': False, 'status': unexpected_failure(exc)})
    else:
        row.update(run.report)
        row.update({'success': True, 'status': 'ok'})
        if case.plot_path:
            try:
                plot_run(run, case.plot_path)
            except (OSError, ValueError) as exc:
                row['plot_error'] = f'{type(exc).__name__}: {exc}'
    row['worker_wall_time_s'] = time.perf_counter() - started
    return jsonio.to_jsonable(row)


# --- the study ------------------------------------------------------------------------------------------

def pulse_and_glide_pays(params: HEVParams, mode: str, speed_kmh: float) -> bool:
    """Does the mode's periodic orbit at this target beat constant speed? If not, every re-plan holds it."""
    return HorizonPlanner(params, mode).cycle(speed_kmh / 3.6).pays


def study_cases(speeds_kmh, hills_percent=(0.0,), mass_errors_percent=(0.0,), modes=('free', 'fixed'), *,
                duration_s: float, params: HEVParams | None = None, **options):
    """The study's grid as cases, in the order mode, road, mass error, speed; and the skipped pairs.

    ``options``: the other :class:`ClosedLoopCase` fields, the same for every case. Returns (cases,
    skipped), ``skipped`` a list of {'mode', 'speed_kmh', 'reason'} for the (mode, speed) pairs where
    pulse-and-glide does not pay (:func:`pulse_and_glide_pays`).
    """
    p = params or load_params()
    cases, skipped = [], []
    for mode in modes:
        run_speeds = []
        for v in speeds_kmh:
            if pulse_and_glide_pays(p, mode, v):
                run_speeds.append(v)
            else:
                skipped.append({'mode': mode, 'speed_kmh': float(v),
                                'reason': f'{mode}-mode pulse-and-glide does not beat constant speed at {v:g} km/h '
                                          '(above its break-even speed): every re-plan would hold the target'})
        for hills in hills_percent:
            for error in mass_errors_percent:
                cases += [ClosedLoopCase(mode, float(v), duration_s, hills_percent=float(hills),
                                         mass_error_percent=float(error), params=p, **options) for v in run_speeds]
    return cases, skipped


def run_study(cases, executor=None, workers: int | None = None, scheduler: str | None = None,
              progress: bool = True) -> list[dict]:
    """:func:`run_case` for every case on a :class:`~.compute.Runner` (see it for the executors); rows in
    case order."""
    with Runner(executor, workers, progress, scheduler) as runner:
        return runner.run(list(cases), 'closed-loop drives', run_case)


def _road_name(row: dict) -> str:
    c = row['case']
    if c['grade_file']:
        return os.path.basename(c['grade_file'])
    return 'flat' if c['hills_percent'] == 0 else f"hills +-{c['hills_percent']:g} %"


def study_table(rows: list[dict]) -> list[str]:
    """The study as a Markdown table, one line per drive (failed drives with their reason)."""
    lines = ['| mode | km/h | road | mass error | planner l/100 km | baseline | saving | mean speed vs target '
             '| SOC start -> end | plans (hold) | out of budget | re-plan median / p99 / max ms | drives s |',
             '| --- | ---: | --- | ---: | ---: | ---: | ---: | ---: | --- | ---: | ---: | --- | ---: |']
    for r in rows:
        c = r['case']
        head = f"| {c['mode']} | {c['speed_kmh']:g} | {_road_name(r)} | {c['mass_error_percent']:+g} % |"
        if not r['success']:
            lines.append(f"{head} failed: {r['status']} | | | | | | | | |")
            continue
        ms = r['replan_time_ms']
        dv = (r['mean_speed_mps'] / r['target_speed_mps'] - 1.0) * 100.0
        lines.append(
            f"{head} {r['fuel_l_per_100km']:.4f} | {r['baseline_fuel_l_per_100km']:.4f} | "
            f"{r['fuel_saving_percent']:.2f} % | {dv:+.3f} % | {r['soc_initial']:.3f} -> {r['soc_final']:.3f} | "
            f"{r['plans']} ({r['plan_kinds'].get('hold', 0)}) | {r['replans_out_of_time']} | "
            f"{ms['median']:.0f} / {ms['p99']:.0f} / {ms['max']:.0f} | {r['wall_time_s']:.0f} |")
    return lines


def plot_study(rows: list[dict], path: str, skipped=()) -> None:
    """Saving against target speed, one panel per mode, one line per (road, mass error); the ``skipped``
    pairs of :func:`study_cases` named in their mode's panel."""
    from .plotting import pyplot, save_figure
    plt = pyplot()
    modes = sorted({r['case']['mode'] for r in rows}, key=('free', 'fixed').index)
    fig, axes = plt.subplots(1, len(modes), figsize=(5.2 * len(modes), 4.2), squeeze=False, sharex=True)
    for ax, mode in zip(axes[0], modes):
        series = {}
        for r in rows:
            c = r['case']
            if c['mode'] == mode and r['success']:
                series.setdefault((_road_name(r), c['mass_error_percent']), []).append(
                    (c['speed_kmh'], r['fuel_saving_percent']))
        roads = sorted({road for road, _ in series}, key=lambda name: (name != 'flat', name))
        errors = sorted({error for _, error in series})
        for (road, error), points in sorted(series.items(), key=lambda item: (roads.index(item[0][0]), item[0][1])):
            v, saving = zip(*sorted(points))
            k = errors.index(error)
            ax.plot(v, saving, 'osd^v'[k % 5] + ('-', '--', ':', '-.')[k % 4], color=f'C{roads.index(road)}', ms=4,
                    label=f'{road}, plant mass {error:+g} %')
        ax.axhline(0.0, color='k', lw=0.6)
        not_run = [f"{s['speed_kmh']:g}" for s in skipped if s['mode'] == mode]
        if not_run:
            ax.text(0.02, 0.02, f"not driven at {', '.join(not_run)} km/h: no saving above the break-even speed",
                    transform=ax.transAxes, fontsize=7, color='0.35')
        ax.set_xlabel('target speed (km/h)')
        ax.set_ylabel('fuel saving against the baseline (%)')
        ax.set_title(f'{mode} mode', fontsize=9, loc='left')
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    c = rows[0]['case'] if rows else {}
    fig.suptitle(f"Closed-loop study: receding horizon against cruise control ({c.get('duration_s', 0):g} s "
                 f"drives, re-plan every {c.get('replan_period_s', 0):g} s; SOC difference as fuel)", fontsize=9)
    fig.tight_layout()
    try:
        save_figure(fig, path, dpi=110)       # OSError if it cannot be written
    finally:
        plt.close(fig)
