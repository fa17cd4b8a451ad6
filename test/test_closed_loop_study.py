"""The closed-loop study (hev_cruise_planner.study.closed_loop): the same drives on the process pool and on a
real dask.distributed.LocalCluster of two worker processes, and the ``closed-loop-study`` command's checks.

The study is small: 30 km/h and 60 km/h x plant mass +0 % and +5 % x free and fixed mode on a flat road,
30 s drives re-planned every 3 s (fixed mode at 60 km/h is skipped: SOC-PnG does not pay there), six drive
pairs. Each re-plan is budgeted in solver iterations (the default), not in wall time: a drive depends on
nothing but its case, also on a loaded machine, and the two executors must give the same rows.
The whole file: 45 to 73 s in three runs in a row on the two shared cores (load average 2.2 to 3.3),
of which 10 s waiting for an unreachable scheduler.
"""

import json
import os
import sys

import pytest

from hev_cruise_planner.cli import main
from hev_cruise_planner.planning.horizon_defaults import DEFAULT_PLAN_ITERATIONS
from hev_cruise_planner.study import compute
from hev_cruise_planner.study.closed_loop import ClosedLoopCase, run_case, run_study, study_cases

SPEEDS_KMH = (30, 60)
MASS_ERRORS_PERCENT = (0, 5)
OPTIONS = dict(replan_period_s=3.0)
DURATION_S = 30.0
CLI_GRID = ['--speeds-kmh', '30,60', '--mass-errors-percent', '0,5', '--modes', 'free,fixed',
            '--duration-s', '30', '--replan-period-s', '3', '--no-progress']
TIMING_KEYS = {'wall_time_s', 'worker_wall_time_s', 'build_time_s', 'replan_time_ms'}   # wall clock


@pytest.fixture(scope='module')
def grid(params):
    return study_cases(SPEEDS_KMH, (0.0,), MASS_ERRORS_PERCENT, ('free', 'fixed'), duration_s=DURATION_S,
                       params=params, **OPTIONS)


@pytest.fixture(scope='module')
def pool_rows(grid):
    cases, _ = grid
    return run_study(cases, workers=2, progress=False)


def _without_timings(row):
    return {k: v for k, v in row.items() if k not in TIMING_KEYS}


def test_the_grid_skips_only_where_pulse_and_glide_does_not_pay(grid):
    cases, skipped = grid
    assert [(c.mode, c.speed_kmh, c.mass_error_percent) for c in cases] == [
        ('free', 30.0, 0.0), ('free', 60.0, 0.0), ('free', 30.0, 5.0), ('free', 60.0, 5.0),
        ('fixed', 30.0, 0.0), ('fixed', 30.0, 5.0)]
    assert [(s['mode'], s['speed_kmh']) for s in skipped] == [('fixed', 60.0)]
    assert 'break-even' in skipped[0]['reason']


def test_process_pool_study_drives_are_real_and_deterministic(grid, pool_rows):
    cases, _ = grid
    assert len(pool_rows) == len(cases)
    for case, row in zip(cases, pool_rows):
        assert row['success'] and row['status'] == 'ok', row['status']
        assert row['case']['mode'] == case.mode and row['case']['speed_kmh'] == case.speed_kmh
        assert row['mode'] == case.mode and row['mass_error_percent'] == case.mass_error_percent
        assert row['plans'] == 10 and row['plan_failures'] == 0
        assert row['replans_out_of_time'] == 0, row['case']       # no flat re-plan spends its budget
        assert row['replan_budget_iterations'] == DEFAULT_PLAN_ITERATIONS
        assert row['road'] == 'constant 0 %'
    by_case = {(r['case']['mode'], r['case']['speed_kmh'], r['case']['mass_error_percent']): r for r in pool_rows}
    # a real saving where the paper's mechanism has the most to give (free mode, 30 km/h). A 30 s drive
    # ends in its first pulse, faster than it started (observed 42 km/h): its fuel has bought kinetic energy
    # that was not used, so the saving with the kinetic energy put back is the one to compare (observed 37 %;
    # without it -6 %). Fixed mode holds the speed: its saving needs no such correction (observed 26 %).
    free30, fixed30 = by_case['free', 30.0, 0.0], by_case['fixed', 30.0, 0.0]
    assert free30['final_speed_mps'] > 35 / 3.6 and free30['energy_corrected_saving_percent'] > 20.0
    assert fixed30['final_speed_mps'] == pytest.approx(30 / 3.6, abs=0.01) and fixed30['fuel_saving_percent'] > 15.0
    # a heavier plant costs the baseline fuel
    for mode, v in (('free', 30.0), ('free', 60.0), ('fixed', 30.0)):
        light, heavy = by_case[mode, v, 0.0], by_case[mode, v, 5.0]
        assert heavy['baseline_fuel_l_per_100km'] > light['baseline_fuel_l_per_100km']
    # the same case in this process gives the pool's row: a drive depends on its case only
    again = run_case(cases[0])
    assert _without_timings(again) == _without_timings(pool_rows[0])


def test_dask_cluster_gives_the_process_pools_drives(grid, pool_rows, tmp_path, capsys):
    # The --scheduler path of the command line, on a real LocalCluster of two worker processes; the rows
    # written to --json must equal the process pool's (both rounded to 12 significant digits by the JSON
    # rule; observed: identical), timings aside.
    from dask.distributed import Client, LocalCluster
    out, plot = tmp_path / 'study.json', tmp_path / 'study.png'
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        code = main(['closed-loop-study', *CLI_GRID, '--scheduler', cluster.scheduler_address,
                     '--json', str(out), '--plot', str(plot)])
        ran_drives = client.run(lambda: 'hev_cruise_planner.study.closed_loop' in sys.modules)
        pids = client.run(os.getpid)
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert len(set(pids.values())) == 2 and os.getpid() not in pids.values()
    assert list(ran_drives.values()) == [True, True]          # both worker processes drove
    assert f'6 closed-loop drive pairs on Dask scheduler {cluster.scheduler_address}' in captured.out
    assert '| free | 30 | flat | +0 % |' in captured.out and 'skipped: fixed at 60 km/h' in captured.out
    data = json.loads(out.read_text(encoding='utf-8'))
    assert data['settings']['speeds_kmh'] == [30.0, 60.0] and data['settings']['duration_s'] == DURATION_S
    assert [(s['mode'], s['speed_kmh']) for s in data['skipped']] == [('fixed', 60.0)]
    assert len(data['drives']) == len(pool_rows)
    for dask_row, pool_row in zip(data['drives'], pool_rows):
        assert dask_row['replans_out_of_time'] == 0
        assert _without_timings(dask_row) == _without_timings(pool_row), dask_row['case']
    assert plot.stat().st_size > 10_000


@pytest.mark.parametrize('args, words', [
    (['--speeds-kmh', 'fast'], "--speeds-kmh: not a number: 'fast'"),
    (['--speeds-kmh', '40,,60'], 'comma-separated'),
    (['--speeds-kmh', '400'], '--speeds-kmh must be within'),
    (['--speeds-kmh', '60,60'], 'lists 60 more than once'),
    (['--hills-percent', '-3'], '--hills-percent must be within [0, 10]'),
    (['--hills-percent', 'nan'], '--hills-percent'),
    (['--mass-errors-percent', '80'], '--mass-errors-percent must be within [-50, 50]'),
    (['--modes', 'free,eco'], '--modes'),
    (['--duration-s', '0'], '--duration-s must be within (0'),
    (['--duration-s', '9000'], '--duration-s'),
    (['--replan-period-s', '100'], '--replan-period-s must be within [0.1, 30]'),
    (['--replan-iterations', '0'], '--replan-iterations must be within [1, 1e+06]'),
    (['--replan-iterations', '2.5'], '--replan-iterations must be a whole number'),
    (['--horizon-s', '2'], '--horizon-s'),
    (['--soc', '0.95'], '--soc'),
    (['--workers', '0'], '--workers must be at least 1'),
    (['--workers', 'two'], '--workers must be a whole number'),
    (['--workers', '2', '--scheduler', 'tcp://127.0.0.1:8786'], '--workers does not apply with --scheduler'),
    (['--json', '/nonexistent/study.json'], '--json'),
    (['--plot', '/nonexistent/study.png'], '--plot'),
    (['--config', '/nonexistent/vehicle.yaml'], 'cannot load vehicle config'),
])
def test_bad_arguments_exit_2_with_one_line_and_drive_nothing(args, words, capsys):
    base = {'--speeds-kmh': '60', '--duration-s': '30', '--replan-period-s': '3'}
    argv = ['closed-loop-study', '--no-progress']
    for k, v in base.items():
        if k not in args:
            argv += [k, v]
    assert main(argv + args) == 2, args
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith('error: ') and words in lines[0], (args, captured.err)
    assert captured.out == ''                                 # nothing was driven (no table, no summary)


def test_an_unreachable_scheduler_is_one_line(capsys, tmp_path, monkeypatch):
    monkeypatch.setattr(compute, 'SCHEDULER_TIMEOUT_S', 1.0)     # nothing answers: no need to wait 10 s
    out = tmp_path / 'study.json'
    code = main(['closed-loop-study', '--speeds-kmh', '60', '--duration-s', '30', '--no-progress',
                 '--scheduler', 'tcp://127.0.0.1:9', '--json', str(out)])
    captured = capsys.readouterr()
    assert code == 2
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and 'cannot connect to the Dask scheduler at tcp://127.0.0.1:9' in lines[0], captured.err
    assert not out.exists()


def test_a_failed_drive_is_a_row_not_a_crash(params):
    row = run_case(ClosedLoopCase('free', 60.0, 30.0, grade_file='/nonexistent/road.csv', params=params))
    assert row['success'] is False and 'cannot read the grade file' in row['status']
    assert row['case']['grade_file'] == '/nonexistent/road.csv'
