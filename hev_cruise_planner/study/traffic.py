"""The traffic study: the followers (free and fixed mode) against the ACC behind standard drive cycles, with and
without SUMO.

One **case** (:class:`TrafficCase`) is one drive pair behind a lead driving a cycle (``hwfet``, ``udds``, ``us06`` or
a ``time_s,speed_mps`` CSV, :func:`~..traffic.cycles.lead_trace`): the follower of the case's mode
(:func:`make_follower`) and, from the same start, the ACC
(:class:`~..traffic.pg_follower.SpeedLimitedAcc`). With ``followers`` 0 both drive the plain following harness
(:func:`~..traffic.following.follow`, the ``closed-loop --lead-cycle`` drive); with ``followers`` N > 0 both drive
in the same SUMO traffic with N SUMO cars behind them (:func:`~..traffic.sumo.run_traffic`, the ``traffic``
command). :func:`following_pair` and :func:`sumo_pair` are those two commands' drives (their one home);
:func:`run_traffic_case` is a study task (case in, JSON-ready row out, never raising for a failed drive).

**Modes in following.** The mode is the follower's: ``free`` is speed pulse-and-glide (the receding-horizon
planner in free mode, where the gap band allows it, the eco-following law where not,
:class:`~..traffic.pg_follower.PulseGlideFollower`); ``fixed`` is SOC pulse-and-glide: the ACC's own speed law with
the fixed mode's charge-sustaining power split (:class:`~..traffic.fixed_follow.FixedModeFollower`). Both against
the same ACC from the same start.

The **study** (:func:`traffic_study_cases`, :func:`run_traffic_study`) is the grid cycles x followers x modes on the
figures study's :class:`~.compute.Runner` (a process pool, any ``concurrent.futures`` executor, a Dask client or a
scheduler address): each drive pair is independent, and libsumo's one simulation per process is one per worker.
Each row keeps the speed and gap traces of both egos every ``trace_every_s`` for the figures
(:mod:`.traffic_plots`).

Deterministic: the follower's re-plans are budgeted in solver iterations and SUMO runs with a fixed seed, so a row
depends on its case only (the wall times are measured and reported, never used). Pure Python, no ROS.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from .. import jsonio
from ..errors import InvalidRequest, PlanningError
from ..sim.plant import PlantError
from ..traffic.cycles import SpeedTrace, lead_trace
from ..traffic.fixed_follow import FixedModeFollower
from ..traffic.following import follow
from ..traffic.lead import LeadVehicle
from ..traffic.pg_follower import DEFAULT_REPLAN_PERIOD_S, PulseGlideFollower, SpeedLimitedAcc
from ..traffic.speed_limit import SpeedLimit, read_speed_limit_csv
from ..vehicle.loader import load_params
from ..vehicle.params import HEVParams
from .closed_loop import engine_starts
from .compute import Runner, unexpected_failure

FOLLOWING_MODES = ('free', 'fixed')
DEFAULT_FOLLOWING_MODES = ('free',)
TRACE_EVERY_S = 1.0                    # the rows keep the traces every 1 s (HWFET: 766 samples a drive)
TRACE_KEYS = ('t_s', 'speed_mps', 'gap_m', 'lead_speed_mps')


def check_mode(mode: str) -> None:
    """ValueError, one line, for a mode not in FOLLOWING_MODES."""
    if mode not in FOLLOWING_MODES:
        raise ValueError(f'unknown mode {mode!r}; the followers have {", ".join(FOLLOWING_MODES)}')


def make_follower(params: HEVParams, mode: str, target_speed_mps: float, *, speed_limit: SpeedLimit | None = None,
                  replan_period_s: float = DEFAULT_REPLAN_PERIOD_S) -> PulseGlideFollower | FixedModeFollower:
    """The follower of ``mode`` (FOLLOWING_MODES; ValueError, one line, for another)."""
    check_mode(mode)
    kind = PulseGlideFollower if mode == 'free' else FixedModeFollower
    return kind(params, target_speed_mps, speed_limit=speed_limit, replan_period_s=replan_period_s)


def start_penalty_keys(follower: PulseGlideFollower | FixedModeFollower, result: dict, result_traces: dict, acc: dict,
                       acc_traces: dict) -> dict:
    """The engine starts of both egos and the saving with the planner's start penalty charged for each
    (``fuel_saving_with_start_penalty_percent``, as the closed loop's: the plant charges no fuel for a start);
    ``result``/``acc``: the drives' following reports (:meth:`~..traffic.following.FollowingResult.to_dict`)."""
    penalty = follower.start_penalty_l
    starts, base_starts = engine_starts(result_traces['engine_power_w']), engine_starts(acc_traces['engine_power_w'])

    def with_starts(r, n):
        return (r['fuel_l'] + r['soc_fuel_equivalent_l'] + n * penalty) / r['distance_m'] * 1e5
    base = with_starts(acc, base_starts)
    return {'engine_starts': starts, 'baseline_engine_starts': base_starts, 'start_penalty_l': penalty,
            'baseline_distance_m': acc['distance_m'],
            'fuel_saving_with_start_penalty_percent': (base - with_starts(result, starts)) / base * 100.0}


def follower_report(d: dict, follower: PulseGlideFollower | FixedModeFollower, mode: str) -> dict:
    """``d`` (a drive's report) with the follower's own figures: re-plan and probe times, plans, the share of
    steps it pulsed and glided, why it followed, its ``mode`` and ``baseline: "acc"``."""
    st = follower.stats()
    # every 10 Hz step of the follower as the harness timed it (what a host stepping it waits for), then its plans
    d['step_time_ms'] = d.get('replan_time_ms')
    d.update({'baseline': 'acc', 'replan_time_ms': st['replan_time_ms'], 'probe_time_ms': st['probe_time_ms'],
              'replans': st['replans'], 'probes': st['probes'], 'pulse_glide_fraction': st['pulse_glide_fraction'],
              'eco_follow_fraction': st['eco_follow_fraction'],
              'follow_reasons': st['follow_reasons'], 'replan_period_s': follower.replan_period_s,
              'mode': mode})
    for key in ('soc_pulse_fraction', 'electric_fraction'):
        if key in st:
            d[key] = st[key]
    return d


def following_pair(params: HEVParams, trace: SpeedTrace | None, target_speed_mps: float, *,
                   speed_limit: SpeedLimit | None = None, replan_period_s: float = DEFAULT_REPLAN_PERIOD_S,
                   mode: str = 'free', **common):
    """The follower and the ACC behind ``trace`` in the plain harness (``closed-loop --lead-cycle``); ``common``:
    :func:`~..traffic.following.follow`'s keywords. Returns (report, follower's drive, ACC's drive).

    ``trace`` None: the free road (``closed-loop --speed-limit-file`` without a lead): the same follower, without
    a lead, plans to a virtual vehicle at the set speed or the limit ahead, whichever is lower, and the ACC without
    a lead is the cruise-control baseline (to the last bit) at that set speed: ``baseline`` is then
    ``cruise_control``; ``initial_speed_mps`` is needed."""
    follower = make_follower(params, mode, target_speed_mps, speed_limit=speed_limit, replan_period_s=replan_period_s)
    result = follow(params, follower, None if trace is None else LeadVehicle(trace), **common)
    acc = follow(params, SpeedLimitedAcc(params, target_speed_mps, speed_limit=speed_limit),
                 None if trace is None else LeadVehicle(trace), **common)
    d = result.to_dict()
    d.update({'baseline_fuel_l_per_100km': acc.fuel_l_per_100km,
              'baseline_corrected_fuel_l_per_100km': acc.corrected_fuel_l_per_100km,
              'fuel_saving_percent': (1.0 - result.corrected_fuel_l_per_100km / acc.corrected_fuel_l_per_100km) * 100.0,
              'baseline_collisions': acc.collisions, 'baseline_min_gap_m': acc.min_gap_m,
              'baseline_time_gap_s': acc.time_gap_s, 'target_speed_kmh': target_speed_mps * 3.6})
    d.update(start_penalty_keys(follower, d, result.traces, acc.to_dict(), acc.traces))
    d = follower_report(d, follower, mode)
    if trace is None:
        d['baseline'] = 'cruise_control'
    return d, result, acc


def sumo_pair(params: HEVParams, trace: SpeedTrace, target_speed_mps: float, scenario, *,
              speed_limit: SpeedLimit | None = None, mode: str = 'free', **common):
    """The follower and the ACC in the same SUMO traffic (``traffic``); ``scenario``: a
    :class:`~..traffic.sumo.TrafficScenario`, ``common``: :func:`~..traffic.sumo.run_traffic`'s keywords. Returns
    (report with the changes against the ACC ego, follower's run, ACC's run)."""
    from ..traffic.sumo import compare, run_traffic
    follower = make_follower(params, mode, target_speed_mps, speed_limit=speed_limit)
    result = run_traffic(params, follower, trace, scenario=scenario, **common)
    acc = run_traffic(params, SpeedLimitedAcc(params, target_speed_mps, speed_limit=speed_limit), trace,
                      scenario=scenario, **common)
    d = compare(result, acc)
    d.update({'baseline_corrected_fuel_l_per_100km': acc.ego['corrected_fuel_l_per_100km'],
              'baseline_collisions': acc.collisions, 'baseline_emergency_braking': acc.emergency_braking,
              'baseline_min_gap_m': acc.ego['min_gap_m'], 'baseline_time_gap_s': acc.ego['time_gap_s'],
              'baseline_followers_fuel_l_per_100km': acc.followers_fuel_l_per_100km,
              'baseline_followers_travel_time_s': acc.followers_travel_time_s,
              'target_speed_kmh': target_speed_mps * 3.6})
    d.update(start_penalty_keys(follower, result.ego, result.traces, acc.ego, acc.traces))
    return follower_report(d, follower, mode), result, acc


@dataclass(frozen=True)
class TrafficCase:
    """One drive pair of the traffic study (speeds km/h, times s): behind ``cycle``, ``followers`` SUMO cars behind
    the ego (0: the plain harness, no SUMO) on ``lanes`` lanes, the follower's ``mode``; ``duration_s`` None: the
    cycle's; ``params``: the vehicle (default: the bundled file)."""

    cycle: str
    followers: int = 0
    mode: str = 'free'
    lanes: int = 1
    duration_s: float | None = None
    speed_kmh: float = 130.0
    initial_gap_m: float | None = None
    speed_limit_file: str | None = None
    trace_every_s: float = TRACE_EVERY_S
    params: HEVParams | None = field(default=None, repr=False, compare=False)

    def settings(self) -> dict:
        d = {k: v for k, v in asdict(self).items() if k != 'params'}
        d['config'] = self.params.source_path if self.params is not None else None
        return d


def _sampled(traces: dict, every_s: float, step_s: float) -> dict:
    k = max(1, int(round(every_s / step_s)))
    return {key: np.asarray(traces[key], dtype=float)[::k].tolist() for key in TRACE_KEYS if key in traces}


def drive_traffic_case(case: TrafficCase) -> tuple[dict, dict, dict]:
    """(report, follower's traces, ACC's traces) of one case in this process; ValueError for a bad case (before
    anything is driven), RuntimeError from SUMO, PlanningError/PlantError from a drive."""
    check_mode(case.mode)
    p = case.params or load_params()
    trace = lead_trace(case.cycle)
    limit = read_speed_limit_csv(case.speed_limit_file) if case.speed_limit_file else None
    target = case.speed_kmh / 3.6
    if case.followers == 0:
        if case.lanes != 1:
            raise ValueError('the plain harness (0 followers) has one lane; lanes 2 is a SUMO scenario')
        d, result, acc = following_pair(p, trace, target, speed_limit=limit,
                                        duration_s=trace.duration_s if case.duration_s is None else case.duration_s,
                                        initial_gap_m=case.initial_gap_m, mode=case.mode)
        traces, base, step = result.traces, acc.traces, result.step_s
        d['where'] = 'harness'
    else:
        from ..traffic.sumo import TrafficScenario
        scenario = TrafficScenario(lanes=case.lanes, followers=case.followers)
        d, result, acc = sumo_pair(p, trace, target, scenario, speed_limit=limit, duration_s=case.duration_s,
                                   initial_gap_m=case.initial_gap_m, mode=case.mode)
        traces, base, step = result.traces, acc.traces, float(d['step_s'])
        d['where'] = d['sumo_version']
    return d, _sampled(traces, case.trace_every_s, step), _sampled(base, case.trace_every_s, step)


def run_traffic_case(case: TrafficCase) -> dict:
    """A study task (module level, so it pickles): the report of :func:`drive_traffic_case` with ``case`` (its
    settings), ``traces`` (``follower`` and ``acc``), ``success`` and ``status``; JSON-ready. A failed drive is a
    row with ``success`` False and the reason (an unexpected exception with its file and line)."""
    started = time.perf_counter()
    row = {'case': case.settings()}
    try:
        d, traces, base = drive_traffic_case(case)
    except (InvalidRequest, PlantError, PlanningError, ValueError, RuntimeError) as exc:
        row.update({'success': False, 'status': f'{type(exc).__name__}: {exc}'})
    except Exception as exc:       # a bug: kept with where it happened, so that one drive does not end a study
        row.update({'success': False, 'status': unexpected_failure(exc)})
    else:
        row.update(d)
        row.update({'success': True, 'status': 'ok', 'traces': {'follower': traces, 'acc': base}})
    row['worker_wall_time_s'] = time.perf_counter() - started
    return jsonio.to_jsonable(row)


def traffic_study_cases(cycles, followers=(0, 5), modes=DEFAULT_FOLLOWING_MODES, *, params: HEVParams | None = None,
                        **options) -> list[TrafficCase]:
    """The grid in the order mode, cycle, followers; ``options``: the other :class:`TrafficCase` fields. ValueError
    (one line) for an unknown mode or a bad count."""
    for mode in modes:
        check_mode(mode)
    for n in followers:
        if not (isinstance(n, int) and 0 <= n <= 200):
            raise ValueError(f'followers must be whole numbers in [0, 200], got {n!r}')
    return [TrafficCase(str(c), int(n), mode, params=params, **options) for mode in modes for c in cycles
            for n in followers]


def run_traffic_study(cases, executor=None, workers: int | None = None, scheduler: str | None = None,
                      progress: bool = True) -> list[dict]:
    """:func:`run_traffic_case` for every case on a :class:`~.compute.Runner`; rows in case order."""
    with Runner(executor, workers, progress, scheduler) as runner:
        return runner.run(list(cases), 'traffic drives', run_traffic_case)


def cycle_name(row: dict) -> str:
    c = row['case']['cycle']
    return os.path.basename(c) if c.lower().endswith('.csv') else c.upper()


def _fmt(x, spec: str = '.2f', none: str = 'n/a') -> str:
    return none if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, spec)


def _percent(x) -> str:
    """A change in per cent, or '-' where there is none (no followers, or not all of them reached the finish)."""
    return '-' if x is None else f'{x:+.2f} %'


def traffic_study_table(rows: list[dict]) -> list[str]:
    """The study as a Markdown table, one line per drive pair (failed ones with their reason)."""
    lines = ['| lead | followers | mode | follower l/100 km | ACC | saving | engine starts (ACC) | saving, starts '
             'charged | collisions (ACC) | min gap m | time gap p5 / p50 / p95 s | in [1.2, 3] s | overrides | '
             'pulse and glide | eco-following | followers fuel | followers travel time | 10 Hz steps p50 / p99 / '
             'max ms | re-plans p99 ms (n) | s |',
             '| --- | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- | ---: | ---: | ---: | ---: '
             '| ---: | --- | ---: | ---: | ---: |']
    for r in rows:
        c = r['case']
        head = f"| {cycle_name(r)} | {c['followers']} | {c['mode']} |"
        if not r['success']:
            lines.append(f"{head} failed: {r['status']} |" + ' |' * 16)
            continue
        tg, ms, step = r['time_gap_s'], r['replan_time_ms'], r.get('step_time_ms') or {}
        lines.append(
            f"{head} {r['corrected_fuel_l_per_100km']:.4f} | {r['baseline_corrected_fuel_l_per_100km']:.4f} | "
            f"{r['fuel_saving_percent']:+.2f} % | {r.get('engine_starts', 'n/a')} "
            f"({r.get('baseline_engine_starts', 'n/a')}) | "
            f"{_percent(r.get('fuel_saving_with_start_penalty_percent'))} | "
            f"{r['collisions']} ({r['baseline_collisions']}) | "
            f"{r['min_gap_m']:.2f} | {_fmt(tg['p5'])} / {_fmt(tg['p50'])} / {_fmt(tg['p95'])} | "
            f"{_fmt(r['time_gap_band_fraction'] and r['time_gap_band_fraction'] * 100, '.1f')} % | "
            f"{r['safety_override_fraction'] * 100:.2f} % | {r['pulse_glide_fraction'] * 100:.1f} % | "
            f"{_fmt(r.get('eco_follow_fraction') and r['eco_follow_fraction'] * 100, '.1f')} % | "
            f"{_percent(r.get('followers_fuel_change_percent'))} | "
            f"{_percent(r.get('followers_travel_time_change_percent'))} "
            f"| {_fmt(step.get('median'), '.2f')} / {_fmt(step.get('p99'), '.2f')} / {_fmt(step.get('max'), '.1f')} | "
            f"{_fmt(ms['p99'], '.1f', '-')} ({r.get('replans', 0)}) | "
            f"{r['worker_wall_time_s']:.0f} |")
    return lines
