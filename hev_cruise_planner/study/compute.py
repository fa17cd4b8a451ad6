"""Compute the study: every number of Figs. 2(b) to 11 as one results dictionary, without drawing anything.

:func:`compute_study` runs the named steps below in the paper's order and returns the dictionary that is
written as ``figures_data.json`` (JSON-ready: plain lists and numbers, non-finite values as ``None``,
floats to :mod:`hev_cruise_planner.jsonio`'s 12 significant digits), so drawing from the returned value
and drawing from the file are the same thing. Each step takes what it needs as arguments and returns its
figure's entry; the sweeps it runs (full result rows, richer than the saved ones) are passed on
explicitly to the steps that reuse them.

Sweeps run as independent :class:`~hev_cruise_planner.analysis.Task` objects on one executor for the
whole study (:class:`Runner`): a process pool of ``workers`` processes by default, or any
``concurrent.futures`` executor or Dask ``distributed.Client`` given by the caller, or the address of a Dask
scheduler. The closed-loop study (:mod:`.closed_loop`) runs its drives on the same Runner.
"""

from __future__ import annotations

import math
import os
import sys
import time
import traceback
from contextlib import contextmanager

import numpy as np

from ..analysis import mechanism
from ..analysis.rules import RULE_HORIZON_S
from ..analysis.sweeps import Task, break_even_tasks, make_executor, planner_for, run_task, run_tasks, start_tasks
from ..jsonio import to_jsonable
from ..planning.periodic import PERIODIC_HORIZON_S
from ..vehicle import model
from ..vehicle.loader import load_params
from ..vehicle.params import HEVParams
from .data import column, saved_rows
from .plotting import motor_map_grid
from .settings import BREAK_EVEN_DEFINITION, FIG4_KMH, FIG6_KMH, FIGURE_FILES, FIXED_12KW_W, StudyGrids

ENGINE_CURVE_POINTS = 601            # Fig. 2(b): samples of the best-BSFC line over 0..P_max
ENGINE_CURVE_SAVED_EVERY = 10        # ... of which every 10th is saved as the summary (1 kW steps)
MOTOR_MAP_SAVED_EVERY = 10           # Fig. 3: every 10th grid line of the map is saved as its summary
MOTOR_MAP_MARKER_KMH = (20, 60, 120)  # Fig. 3: vehicle speeds marked on the motor-speed axis
TORQUE_LIMIT_POINTS = 300            # Fig. 3: samples of the torque/power envelope
PROFILE_SAMPLES = 300                # Figs. 4, 6: intervals of the uniform resample of each plan
PROFILE_SAVED_EVERY = 3              # ... of which every 3rd sample is saved with every field, as the summary
PROFILE_DRAWN_KEYS = ('t_s', 'speed_mps', 'soc', 'engine_power_w', 'motor_power_w')   # saved in full, drawn


SCHEDULER_TIMEOUT_S = 10.0           # how long a Runner waits for a Dask scheduler to answer, s


def unexpected_failure(exc: BaseException) -> str:
    """The ``status`` of a study row whose drive raised what it should not (a bug): the exception with the file
    and line where it happened, so that one drive does not end a study and the bug can be found."""
    frame = traceback.extract_tb(exc.__traceback__)[-1]
    return f'unexpected {type(exc).__name__}: {exc} ({os.path.basename(frame.filename)}:{frame.lineno})'


class ExecutorError(RuntimeError):
    """The executor asked for cannot be had: Dask is not installed, or no scheduler answers at the address."""


def connect_scheduler(address: str, timeout_s: float | None = None):
    """A Dask ``distributed.Client`` of the scheduler at ``address`` (e.g. ``tcp://host:8786``).

    Its workers must be able to import this package (the same environment). Raises :class:`ExecutorError`
    with a one-line reason if Dask is missing or the scheduler does not answer within ``timeout_s``
    (default: SCHEDULER_TIMEOUT_S, read at the call).
    """
    if timeout_s is None:
        timeout_s = SCHEDULER_TIMEOUT_S
    try:
        from dask.distributed import Client
    except ImportError:
        raise ExecutorError('a Dask scheduler needs dask[distributed] (the optional extra: pip install .[dask])') \
            from None
    try:
        return Client(address, timeout=timeout_s)
    except (OSError, TimeoutError, ValueError, TypeError) as exc:
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ExecutorError(f'cannot connect to the Dask scheduler at {address}: {reason}') from None


class Runner:
    """Runs lists of tasks, results in task order, on one executor for the whole study.

    ``executor``: any ``concurrent.futures.Executor`` or a Dask ``distributed.Client`` (used, not shut
    down). ``scheduler``: the address of a Dask scheduler, connected on entering and closed on leaving
    (:func:`connect_scheduler`). Without either: ``workers == 1`` runs everything in this process; otherwise
    a process pool of ``workers`` processes (default: the CPU count) is started on entering and shut down on
    leaving.
    """

    def __init__(self, executor=None, workers: int | None = None, progress: bool = True,
                 scheduler: str | None = None):
        if executor is not None and scheduler is not None:
            raise ValueError('give an executor or a scheduler address, not both')
        self.executor, self.workers, self.progress, self.scheduler = executor, workers, progress, scheduler
        self._own = executor is None and scheduler is None and workers != 1

    def __enter__(self) -> 'Runner':
        if self.scheduler is not None:
            self.executor = connect_scheduler(self.scheduler)
        elif self._own:
            self.executor = make_executor(self.workers)
        return self

    def __exit__(self, *exc) -> None:
        if self.scheduler is not None:
            self.executor.close()
            self.executor = None
        elif self._own:
            # on an error, the tasks not yet started are dropped (Fig. 10's start before the other figures)
            self.executor.shutdown(cancel_futures=exc[0] is not None)
            self.executor = None

    @property
    def owns_pool(self) -> bool:
        """Whether this Runner runs its own process pool (neither an executor nor a scheduler was given)."""
        return self._own

    def run(self, tasks: list, label: str, function=run_task) -> list[dict]:
        """``function(task)`` for every task (default: the study's :func:`~..analysis.sweeps.run_task`)."""
        return run_tasks(tasks, self.executor, self.workers, self.progress, label, function) if tasks else []

    def start(self, tasks: list, label: str, function=run_task):
        """Submit the tasks now; returns a function that waits for their results (in task order). In this
        process (``workers == 1``) they run when that function is called."""
        return start_tasks(tasks, self.executor, self.progress, label, function)


def _break_evens(runner: Runner, templates: list[Task], rows_by_tag: dict, xtol_kmh: float, label: str):
    """Break-even search of each template's sweep rows: (break-even rows, tags without a bracket)."""
    specs = [(t, column(rows_by_tag[t.tag], 'v_kmh'), column(rows_by_tag[t.tag], 'fuel_saving_percent'))
             for t in templates]
    tasks, missing = break_even_tasks(specs, xtol_kmh=xtol_kmh)
    return runner.run(tasks, label), missing


# --- the steps, one per figure ------------------------------------------------------------------------

def engine_curve(p: HEVParams) -> dict:
    """Fig. 2(b): efficiency of the best-BSFC line and its sweet spot (a summary, plus the drawn curve)."""
    power = np.linspace(0.0, p.engine.power_max, ENGINE_CURVE_POINTS)
    eta = model.engine_efficiency(p, power)
    ps, es = model.best_efficiency_point(p)
    k = ENGINE_CURVE_SAVED_EVERY
    return {'power_kw': power[::k] / 1e3, 'efficiency': eta[::k], 'sweet_spot_kw': ps / 1e3,
            'sweet_spot_eta': es, 'eta_at_zero_power': float(model.engine_efficiency(p, 0.0)),
            'curve_power_kw': power / 1e3, 'curve_efficiency': eta}


def motor_map(p: HEVParams) -> dict:
    """Fig. 3: motor efficiency over speed and torque (a summary grid, plus the full map that is drawn)."""
    W, T, eta = motor_map_grid(p)
    k = MOTOR_MAP_SAVED_EVERY
    w_env = np.linspace(10.0, p.motor.speed_max, TORQUE_LIMIT_POINTS)
    return {'speed_radps': W[0, ::k], 'torque_nm': T[::k, 0], 'efficiency': eta[::k, ::k],
            'peak_efficiency': float(np.nanmax(eta)),
            'map_speed_radps': W[0], 'map_torque_nm': T[:, 0], 'map_efficiency': eta,
            'torque_limit_speed_radps': w_env,
            'torque_limit_nm': np.minimum(p.motor.torque_max, p.motor.power_max / w_env),
            'marker_speeds_kmh': list(MOTOR_MAP_MARKER_KMH),
            'marker_speeds_radps': [float(model.motor_speed_radps(p, kmh / 3.6)) for kmh in MOTOR_MAP_MARKER_KMH]}


def plan_record(plan) -> dict:
    """A plan as saved for Figs. 4 and 6: its JSON summary, its LGL points and a uniform resample
    (``dense``: every field, every 3rd sample; ``profile``: the drawn fields at every sample)."""
    dense = plan.resample(plan.horizon_s / PROFILE_SAMPLES)
    rec = plan.to_dict(include_trajectory=False)
    rec['dense'] = {key: np.asarray(v)[::PROFILE_SAVED_EVERY] for key, v in dense.items()}
    rec['nodes'] = plan.trajectory()
    rec['profile'] = {key: dense[key] for key in PROFILE_DRAWN_KEYS}
    return rec


def profiles(planner, speeds_kmh) -> dict:
    """Figs. 4 and 6: the optimal plans of ``planner`` at each speed (km/h), solved in this process."""
    return {'cases': [plan_record(planner.solve(v / 3.6)) for v in speeds_kmh]}


def speed_png_sweep(p: HEVParams, grids: StudyGrids, runner: Runner):
    """Fig. 5: Speed-PnG over the free-mode speeds and its break-even; returns (entry, rows, break-even row)."""
    rows = runner.run([Task('plan', p, v, mode='free', tag='speed_png') for v in grids.free_speeds_kmh],
                      'Fig. 5 sweep (free)')
    be, _ = _break_evens(runner, [Task('plan', p, mode='free', tag='speed_png')], {'speed_png': rows},
                         grids.break_even_xtol_kmh, 'Fig. 5 break-even')
    be_row = be[0] if be else None
    entry = {'rows': saved_rows(rows), 'break_even_kmh': be_row['speed_kmh'] if be_row else None,
             'mechanism_break_even_kmh': mechanism.speed_png_break_even_kmh(p)}
    return entry, rows, be_row


def mechanism_curves(p: HEVParams, ideal: HEVParams, grids: StudyGrids) -> dict:
    """Fig. 9 (and 7(a)): the Section V mechanism over the mechanism speeds, with its break-even speeds."""
    mech = mechanism.mechanism_table(p, grids.mechanism_speeds_kmh, ideal=ideal)
    mech['T_kmh'] = mechanism.soc_png_break_even_eq31_kmh(p)
    mech['eq32_break_even_kmh'] = mechanism.soc_png_break_even_eq32_kmh(p)
    mech['eq32_const_beta_break_even_kmh'] = mechanism.soc_png_break_even_eq32_kmh(
        p, beta1=mech['constant_beta1'])
    mech['speed_png_break_even_kmh'] = mechanism.speed_png_break_even_kmh(p)
    return mech


def soc_png_sweeps(p: HEVParams, grids: StudyGrids, runner: Runner, mech: dict):
    """Fig. 7: SOC-PnG optimum and the variants pinned at P_S and at 12 kW; returns (entry, optimum rows)."""
    sweet_w, _ = model.best_efficiency_point(p)
    templates = [Task('plan', p, mode='fixed', tag='soc_png'),
                 Task('soc_fixed_power', p, mode='fixed', value=sweet_w, tag='soc_sweet'),
                 Task('soc_fixed_power', p, mode='fixed', value=FIXED_12KW_W, tag='soc_12kw')]
    speeds = {'soc_png': grids.fixed_speeds_kmh, 'soc_sweet': grids.variant_speeds_kmh,
              'soc_12kw': grids.variant_speeds_kmh}
    tasks = [Task(t.kind, p, v, mode=t.mode, value=t.value, tag=t.tag) for t in templates for v in speeds[t.tag]]
    rows = runner.run(tasks, 'Fig. 7 sweeps (fixed)')
    by_tag = {t.tag: [r for r in rows if r['tag'] == t.tag] for t in templates}
    be_rows, missing = _break_evens(runner, templates, by_tag, grids.break_even_xtol_kmh, 'Fig. 7 break-evens')
    be = {r['tag']: r['speed_kmh'] for r in be_rows}
    be.update({tag: None for tag in missing})
    entry = {'optimum': saved_rows(by_tag['soc_png']), 'sweet_spot_pinned': saved_rows(by_tag['soc_sweet']),
             'pinned_12kw': saved_rows(by_tag['soc_12kw']), 'break_even_kmh': be, 'break_even_details': be_rows,
             'mechanism_break_even_kmh': {'eq31_sweet_spot': mech['T_kmh'],
                                          'eq32_optimal_power': mech['eq32_break_even_kmh']}}
    return entry, by_tag['soc_png']


def speed_vs_soc_png(ideal: HEVParams, grids: StudyGrids, runner: Runner, free_rows, fixed_rows, free_be_row):
    """Fig. 8: Speed-PnG against real and ideal SOC-PnG; returns (entry, ideal rows)."""
    rows = runner.run([Task('plan', ideal, v, mode='fixed', tag='soc_png_ideal') for v in grids.ideal_speeds_kmh],
                      'Fig. 8 sweep (ideal)')
    be, _ = _break_evens(runner, [Task('plan', ideal, mode='fixed', tag='soc_png_ideal')], {'soc_png_ideal': rows},
                         grids.break_even_xtol_kmh, 'Fig. 8 break-even (ideal)')
    entry = {'speed_png': saved_rows(free_rows), 'soc_png_real': saved_rows(fixed_rows),
             'soc_png_ideal': saved_rows(rows),
             'break_even_kmh': {'speed_png': free_be_row['speed_kmh'] if free_be_row else None,
                                'soc_png_ideal': be[0]['speed_kmh'] if be else None}}
    return entry, rows


def effective_efficiency(p: HEVParams, rows: list[dict]) -> np.ndarray:
    """Average engine-equivalent efficiency of solved plans: P_d / (fuel chemical power); NaN if unsolved."""
    out = []
    for r in rows:
        fuel = r.get('fuel_l_per_100km')
        if not r.get('success') or fuel is None or not math.isfinite(fuel):
            out.append(math.nan)
            continue
        v = r['v_kmh'] / 3.6
        fuel_w = fuel * v / 1e5 * p.fuel.energy_per_litre
        out.append(float(mechanism.demand_power_w(p, v) / fuel_w))
    return np.array(out)


def mechanism_entry(p: HEVParams, mech: dict, free_rows, fixed_rows, ideal_rows) -> dict:
    """Fig. 9: the mechanism curves and where the full optimisation's points lie against them."""
    return {'curves': mech, 'full_optimisation': {
        'free_demand_kw': column(free_rows, 'cs_engine_power_kw'),
        'free_efficiency': effective_efficiency(p, free_rows),
        'fixed_demand_kw': column(fixed_rows, 'cs_engine_power_kw'),
        'fixed_efficiency': effective_efficiency(p, fixed_rows),
        'ideal_demand_kw': column(ideal_rows, 'cs_engine_power_kw'),
        'ideal_efficiency': effective_efficiency(p, ideal_rows)}}


def rule_grid(rows: list[dict], speeds_kmh, accels_mps2, key: str = 'fuel_saving_percent') -> np.ndarray:
    """A field of rule rows on the (acceleration cap, speed) grid; NaN where no verified solution."""
    z = np.full((len(accels_mps2), len(speeds_kmh)), np.nan)
    index = {(float(r['v_kmh']), float(r['value'])): r for r in rows}
    for i, a in enumerate(accels_mps2):
        for j, v in enumerate(speeds_kmh):
            r = index.get((float(v), float(a)))
            if r is not None and r.get('success'):
                z[i, j] = r.get(key, np.nan)
    return z


def rule_maps(p: HEVParams, grids: StudyGrids, runner: Runner):
    """Fig. 10: Rules A and B over speed and acceleration cap. The tasks start at once on ``runner``; returns a
    function that waits for them and returns the figure's entry."""
    sp, ac = list(grids.rule_speeds_kmh), list(grids.rule_accels_mps2)
    # one task per rule and speed, the caps solved by continuation (analysis.rules.solve_rule_over_caps)
    results = runner.start([Task('rule_caps', p, v, inner=k, caps=tuple(ac), tag=k) for k in ('rule_a', 'rule_b')
                            for v in sp], 'Fig. 10 rule maps')

    def entry() -> dict:
        rows = [row for chain in results() for row in chain['rows']]
        rows_a = [r for r in rows if r['kind'] == 'rule_a']
        rows_b = [r for r in rows if r['kind'] == 'rule_b']
        return {'speeds_kmh': sp, 'accels_mps2': ac,
                'rule_a_saving_percent': rule_grid(rows_a, sp, ac), 'rule_b_saving_percent': rule_grid(rows_b, sp, ac),
                'rule_a_mean_pulse_accel_mps2': rule_grid(rows_a, sp, ac, 'mean_pulse_accel_mps2'),
                'rule_b_mean_pulse_accel_mps2': rule_grid(rows_b, sp, ac, 'mean_pulse_accel_mps2'),
                'rule_b_pulse_engine_power_kw': rule_grid(rows_b, sp, ac, 'pulse_engine_power_kw'),
                'rule_a_rows': saved_rows(rows_a), 'rule_b_rows': saved_rows(rows_b)}
    return entry


def rule_difference(fig10: dict) -> dict:
    """Fig. 11: saving of Rule A minus Rule B, percentage points, on the grid of Fig. 10."""
    diff = np.asarray(fig10['rule_a_saving_percent']) - np.asarray(fig10['rule_b_saving_percent'])
    return {'speeds_kmh': fig10['speeds_kmh'], 'accels_mps2': fig10['accels_mps2'], 'a_minus_b_percent_points': diff}


# --- the whole study ----------------------------------------------------------------------------------

def _log_to_stderr(message: str) -> None:
    print(message, file=sys.stderr)


@contextmanager
def _timed(timings: dict, log, key: str):
    """Record the wall time of a block under ``timings[key]`` (s) and log it."""
    t0 = time.perf_counter()
    yield
    timings[key] = time.perf_counter() - t0
    log(f'{key}: {timings[key]:.1f} s')


def settings_entry(p: HEVParams, grids: StudyGrids, quick: bool) -> dict:
    return {'quick': quick, 'config': p.source_path, 'grids': grids.to_dict(),
            'free_horizon_s': PERIODIC_HORIZON_S['free'], 'fixed_horizon_s': PERIODIC_HORIZON_S['fixed'],
            'rule_horizon_s': RULE_HORIZON_S, 'break_even_definition': BREAK_EVEN_DEFINITION}


def compute_study(params: HEVParams | None = None, quick: bool = False, grids: StudyGrids | None = None,
                  executor=None, workers: int | None = None, progress: bool = True, log=None,
                  scheduler: str | None = None, while_waiting=None) -> dict:
    """Run the whole study and return its results dictionary (the content of ``figures_data.json``).

    ``grids`` default to :meth:`StudyGrids.quick` or :meth:`StudyGrids.full` by ``quick``; ``executor``,
    ``workers``, ``scheduler``: see :class:`Runner`; ``log(message)`` gets one line per figure (default: stderr).
    ``while_waiting(partial)``, if given, is called with the results of Figs. 2(b) to 9 (JSON-ready, as in the
    returned dictionary) while Fig. 10's tasks may still be running, e.g. to draw those figures meanwhile.
    ``timings_s`` holds the compute time of each figure's step, s (Fig. 10's from its start, overlapping the others).
    """
    log = log or _log_to_stderr
    p = params or load_params()
    ideal = p.ideal_conversion()
    grids = grids or (StudyGrids.quick() if quick else StudyGrids.full())
    data = {'settings': settings_entry(p, grids, quick), 'timings_s': {}}
    timings = data['timings_s']

    with Runner(executor, workers, progress, scheduler) as runner:
        # Fig. 10 is most of the work (its rule chains, about 45 s of solving on the full grids): its tasks start
        # first. With the study's own process pool, the other figures are computed in this process meanwhile
        # (about 4 s serially, where on the pool they took 6.5 s of barriers, worker start-up and planner builds
        # on every worker); on a given executor or scheduler they queue behind Fig. 10's tasks.
        started = time.perf_counter()
        fig10 = rule_maps(p, grids, runner)
        here = Runner(workers=1, progress=progress) if runner.owns_pool else runner
        with _timed(timings, log, 'fig2b'):
            data['fig2b'] = engine_curve(p)
        with _timed(timings, log, 'fig3'):
            data['fig3'] = motor_map(p)
        with _timed(timings, log, 'fig4'):
            data['fig4'] = profiles(planner_for(p, 'free'), FIG4_KMH)
        with _timed(timings, log, 'fig5'):
            data['fig5'], free_rows, free_be_row = speed_png_sweep(p, grids, here)
        with _timed(timings, log, 'fig6'):
            data['fig6'] = profiles(planner_for(p, 'fixed'), FIG6_KMH)
        with _timed(timings, log, 'fig7'):
            mech = mechanism_curves(p, ideal, grids)
            data['fig7'], fixed_rows = soc_png_sweeps(p, grids, here, mech)
        with _timed(timings, log, 'fig8'):
            data['fig8'], ideal_rows = speed_vs_soc_png(ideal, grids, here, free_rows, fixed_rows, free_be_row)
        with _timed(timings, log, 'fig9'):
            data['fig9'] = mechanism_entry(p, mech, free_rows, fixed_rows, ideal_rows)
        if while_waiting is not None:
            while_waiting(to_jsonable(data))
        data['fig10'] = fig10()
        timings['fig10'] = time.perf_counter() - started       # from its start, overlapping the figures above
        log(f"fig10: {timings['fig10']:.1f} s")
        with _timed(timings, log, 'fig11'):
            data['fig11'] = rule_difference(data['fig10'])
    data['files'] = dict(FIGURE_FILES)
    return to_jsonable(data)
