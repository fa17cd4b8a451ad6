"""Sweeps of the study as independent tasks, run serially or on any ``concurrent.futures`` executor.

A :class:`Task` is one solve (a planner request, a fixed-power SOC-PnG variant, a Rule A / Rule B case, a
rule over a grid of caps by continuation, or a whole break-even search, :func:`break_even_tasks`);
:func:`run_task` executes it and returns a small JSON-ready dict. Each worker process (and thread) keeps its
planners and transcriptions in caches, so a planner is built once per worker and (vehicle, mode, horizon,
nodes), not once per speed.

Executors: by default :func:`run_tasks` starts a ``ProcessPoolExecutor(max_workers=workers)``; pass
``executor=`` to use your own, e.g. a ``ThreadPoolExecutor`` or, on a cluster, a Dask
``distributed.Client`` (its ``client.get_executor()`` is a ``concurrent.futures.Executor``; a Client passed
directly is converted that way). Tasks and results are plain picklable data.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import sys
import threading
import time
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed
from contextlib import contextmanager
from dataclasses import dataclass, field

from ..errors import InvalidRequest, PlanningError
from ..planning.periodic import CruisePlanner
from ..vehicle.params import HEVParams
from .breakeven import THRESHOLD_PERCENT, bisect_break_even, bracket
from .common import pulse_metrics
from .rules import solve_rule_a, solve_rule_b, solve_rule_over_caps
from .variants import solve_soc_png_fixed_power

# Per process *and* per thread: a CasADi solver must not be called from two threads at once, so a
# ThreadPoolExecutor gets one planner per thread (a process pool, one per process).
_LOCAL = threading.local()


def planner_for(params: HEVParams, mode: str, horizon_s: float | None = None, nodes: int = 15) -> CruisePlanner:
    """One CruisePlanner per process and (vehicle, mode, horizon, nodes)."""
    cache = getattr(_LOCAL, 'planners', None)
    if cache is None:
        cache = _LOCAL.planners = {}
    key = (params, mode, horizon_s, nodes)
    planner = cache.get(key)
    if planner is None:
        # Fixed mode's seeds (factorisations that save about 5 ms a first request) cost about 0.17 s to build,
        # as much as the few dozen fixed-mode plans of a process of the study save (bench/bench_figures.py
        # measured no gain with them, when they cost 0.25-0.3 s), and the study keeps the path it had. Free
        # mode's seeds pay: its cold solves cost 20-170 ms each.
        planner = CruisePlanner(params, mode=mode, horizon_s=horizon_s, nodes_per_phase=nodes,
                                seed_speeds_kmh=() if mode == 'fixed' else None)
        cache[key] = planner
    return planner


@dataclass(frozen=True)
class Task:
    """One unit of work. ``kind``: 'plan' (CruisePlanner in ``mode``), 'soc_fixed_power' (``value`` = pulse
    power W), 'rule_a' / 'rule_b' (``value`` = acceleration cap m/s^2), 'rule_caps' (``inner`` = 'rule_a' or
    'rule_b' over the acceleration caps ``caps``, m/s^2, by continuation: one row per cap) or 'break_even'
    (``inner`` = the kind searched, ``bracket`` = km/h interval with saving above / at-or-below the
    threshold)."""

    kind: str
    params: HEVParams
    v_kmh: float = math.nan
    mode: str = 'free'
    value: float = math.nan
    horizon_s: float | None = None
    nodes: int = 15
    tag: str = ''
    inner: str = ''
    bracket: tuple = ()
    threshold_percent: float = THRESHOLD_PERCENT
    xtol_kmh: float = 0.02
    caps: tuple = ()
    meta: dict = field(default_factory=dict, hash=False, compare=False)


def _summary_from_plan(plan, params) -> dict:
    m = pulse_metrics(params, plan.phases)
    return {'success': True, 'strategy': plan.strategy, 'fuel_l_per_100km': plan.fuel_l_per_100km,
            'cs_fuel_l_per_100km': plan.cs_fuel_l_per_100km, 'fuel_saving_percent': plan.fuel_saving_percent,
            'pulse_engine_power_kw': plan.pulse_engine_power_kw, 'cs_engine_power_kw': plan.cs_engine_power_w / 1e3,
            'mean_pulse_accel_mps2': m['mean_pulse_accel_mps2'], 'peak_pulse_accel_mps2': m['peak_pulse_accel_mps2'],
            'pulse_fraction': m['pulse_fraction'], 'speed_swing_percent': plan.speed_swing_percent,
            'soc_swing_percent': plan.soc_swing_percent, 'solve_time_s': plan.solve_time_s, 'start': plan.start,
            'status': 'ok'}


def evaluate(task: Task, v_kmh: float | None = None) -> dict:
    """Solve one case (at ``v_kmh`` if given, else the task's speed); never raises for solver trouble."""
    v_kmh = task.v_kmh if v_kmh is None else v_kmh
    v = v_kmh / 3.6
    p = task.params
    base = {'kind': task.kind, 'tag': task.tag, 'v_kmh': float(v_kmh), 'mode': task.mode,
            'value': task.value}
    t0 = time.perf_counter()
    try:
        if task.kind == 'plan':
            # cold (no re-plan from whatever this worker solved last): a task's result must not depend on
            # which worker ran it or in what order, so any executor gives the same study
            plan = planner_for(p, task.mode, task.horizon_s, task.nodes).solve(v, warm_start=False)
            base.update(_summary_from_plan(plan, p))
        else:
            if task.kind == 'soc_fixed_power':
                res = solve_soc_png_fixed_power(p, v, task.value, keep_phases=False)
            elif task.kind == 'rule_a':
                res = solve_rule_a(p, v, task.value, keep_phases=False)
            elif task.kind == 'rule_b':
                res = solve_rule_b(p, v, task.value, keep_phases=False)
            else:
                raise ValueError(f'unknown task kind {task.kind!r}')
            base.update(_strategy_row(res))
    except (InvalidRequest, PlanningError, RuntimeError) as exc:
        base.update({'success': False, 'status': f'{type(exc).__name__}: {exc}',
                     'fuel_saving_percent': math.nan})
    base['wall_time_s'] = time.perf_counter() - t0
    return base


def _strategy_row(res) -> dict:
    """A StrategyResult as the fields of a row (without its name and speed, which the row has)."""
    d = res.to_dict()
    for key in ('name', 'target_speed_mps', 'target_speed_kmh'):
        d.pop(key, None)
    return d


def evaluate_rule_caps(task: Task) -> dict:
    """A 'rule_caps' task: ``{'kind': 'rule_caps', 'rows': [...]}``, one row per cap of ``task.caps`` in
    that order, each like a 'rule_a' / 'rule_b' row of :func:`evaluate` (``value`` = the cap); never raises
    for solver trouble."""
    t0 = time.perf_counter()
    bases = [{'kind': task.inner, 'tag': task.tag, 'v_kmh': float(task.v_kmh), 'mode': task.mode,
              'value': float(a)} for a in task.caps]
    try:
        results = solve_rule_over_caps(task.params, task.inner, task.v_kmh / 3.6, task.caps, keep_phases=False)
        for base, res in zip(bases, results):
            base.update(_strategy_row(res))
            base['wall_time_s'] = res.solve_time_s
    except (InvalidRequest, PlanningError, RuntimeError) as exc:
        for base in bases:
            base.update({'success': False, 'status': f'{type(exc).__name__}: {exc}',
                         'fuel_saving_percent': math.nan, 'wall_time_s': math.nan})
    return {'kind': 'rule_caps', 'tag': task.tag, 'inner': task.inner, 'v_kmh': float(task.v_kmh),
            'rows': bases, 'wall_time_s': time.perf_counter() - t0}


def refine_break_even(task: Task) -> dict:
    """A 'break_even' task: bisect ``task.bracket`` (km/h) with fresh solves of the ``task.inner`` kind."""
    inner = Task(task.inner, task.params, mode=task.mode, value=task.value, horizon_s=task.horizon_s,
                 nodes=task.nodes, tag=task.tag)
    out = bisect_break_even(lambda v: evaluate(inner, v).get('fuel_saving_percent', math.nan),
                            task.bracket[0], task.bracket[1], task.threshold_percent, task.xtol_kmh)
    out.update({'kind': 'break_even', 'tag': task.tag, 'inner': task.inner, 'mode': task.mode})
    return out


def break_even_tasks(specs, threshold_percent: float = THRESHOLD_PERCENT, xtol_kmh: float = 0.02):
    """specs: list of (template Task, speeds km/h, savings %); returns (break-even Tasks, tags without bracket)."""
    tasks, missing = [], []
    for tmpl, speeds, savings in specs:
        br = bracket(speeds, savings, threshold_percent)
        if br is None:
            missing.append(tmpl.tag)
            continue
        tasks.append(Task('break_even', tmpl.params, mode=tmpl.mode, value=tmpl.value, horizon_s=tmpl.horizon_s,
                          nodes=tmpl.nodes, tag=tmpl.tag, inner=tmpl.kind, bracket=br,
                          threshold_percent=threshold_percent, xtol_kmh=xtol_kmh))
    return tasks, missing


def run_task(task: Task) -> dict:
    """Worker entry point (module level, so it pickles)."""
    if task.kind == 'break_even':
        return refine_break_even(task)
    if task.kind == 'rule_caps':
        return evaluate_rule_caps(task)
    return evaluate(task)


@contextmanager
def quiet_stderr():
    """File descriptor 2 to the null device for the duration, as on the workers (:func:`_quiet_worker`): the
    solvers' C-level warnings (e.g. CasADi's "NLP is overconstrained" for the variants with a pinned pulse
    power, whose fixed variables IPOPT removes) stay off the terminal; restored afterwards."""
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):
        yield
        return
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        try:
            os.dup2(devnull, 2)
        finally:
            os.close(devnull)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def _quiet_worker() -> None:
    """Worker initializer: silence CasADi's C-level warnings on stderr (results travel by pickle)."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, 2)
    except OSError:
        pass


class Progress:
    """A minimal stderr progress bar: ``label [#####.....] 12/40 3.1 s``."""

    def __init__(self, total: int, label: str = '', enabled: bool = True, width: int = 30, stream=None):
        self.total, self.label, self.width = max(total, 1), label, width
        self.enabled = enabled
        self.stream = stream or sys.stderr
        self.done = 0
        self.t0 = time.perf_counter()
        self._draw()

    def _draw(self):
        if not self.enabled:
            return
        fill = int(self.width * self.done / self.total)
        bar = '#' * fill + '.' * (self.width - fill)
        end = '\n' if self.done >= self.total else ''
        self.stream.write(f'\r{self.label:<28s} [{bar}] {self.done}/{self.total} '
                          f'{time.perf_counter() - self.t0:6.1f} s{end}')
        self.stream.flush()

    def update(self, n: int = 1):
        self.done += n
        self._draw()


def make_executor(workers: int | None = None) -> Executor:
    """The default executor: worker processes (spawned, so no inherited solver state), quiet stderr."""
    workers = workers or os.cpu_count() or 1
    return ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context('spawn'),
                               initializer=_quiet_worker)


def start_tasks(tasks: list, executor, progress: bool = True, label: str = 'solving', function=run_task):
    """Submit ``function(task)`` for every task to ``executor`` now (a ``concurrent.futures`` executor or a
    Dask ``distributed.Client``; None: in this process, when the results are asked for) and return a function
    of no arguments that waits for the results and returns them in task order."""
    if executor is None:
        def run_here() -> list:
            bar = Progress(len(tasks), label, enabled=progress)
            out = []
            for t in tasks:
                with quiet_stderr():
                    out.append(function(t))
                bar.update()
            return out
        return run_here
    if hasattr(executor, 'get_executor') and not isinstance(executor, Executor):
        executor = executor.get_executor()          # dask.distributed.Client
    futures = {executor.submit(function, t): i for i, t in enumerate(tasks)}

    def results() -> list:
        bar = Progress(len(tasks), label, enabled=progress)
        out = [None] * len(tasks)
        for fut in as_completed(futures):
            out[futures[fut]] = fut.result()
            bar.update()
        return out
    return results


def run_tasks(tasks: list, executor=None, workers: int | None = None, progress: bool = True,
              label: str = 'solving', function=run_task) -> list[dict]:
    """Run ``function(task)`` for every task, results in task order. ``workers == 1`` and no executor: in
    this process, serially. ``function``: :func:`run_task` for the study's :class:`Task` objects, or any
    module-level function of one picklable argument (it is sent to the workers by reference)."""
    if executor is None and workers == 1:
        return start_tasks(tasks, None, progress, label, function)()
    own = executor is None
    if own:
        executor = make_executor(workers)
    try:
        return start_tasks(tasks, executor, progress, label, function)()
    finally:
        if own:
            executor.shutdown()


def sweep(params: HEVParams, mode: str, speeds_kmh, executor=None, workers: int | None = None,
          progress: bool = True, horizon_s: float | None = None, nodes: int = 15, tag: str = '') -> list[dict]:
    """The planner over mean cruising speeds (km/h): one result dict per speed, in order."""
    tasks = [Task('plan', params, float(v), mode=mode, horizon_s=horizon_s, nodes=nodes, tag=tag or mode)
             for v in speeds_kmh]
    return run_tasks(tasks, executor, workers, progress, label=f'sweep {tag or mode}')
