"""The traffic study (study.traffic, ``traffic-study``): cycles x SUMO followers x modes on the study's executors (a
process pool and a Dask cluster), real IPOPT and real SUMO, short drives; its table, JSON and figures."""

import json

import pytest

from hev_cruise_planner.cli import main
from hev_cruise_planner.study.traffic import (
    TrafficCase,
    run_traffic_case,
    traffic_study_cases,
    traffic_study_table,
)

DURATION = '60'
GRID = ['--lead-cycles', 'hwfet,us06', '--followers', '0,3', '--duration-s', DURATION, '--no-progress']


def _without_timings(row: dict) -> dict:
    return {k: v for k, v in row.items() if 'wall_time' not in k and not k.endswith('time_ms')}


@pytest.fixture(scope='module')
def pool_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp('traffic_study')
    out, fuel, gs = folder / 'study.json', folder / 'fuel.png', folder / 'gap_speed.png'
    code = main(['traffic-study', *GRID, '--workers', '2', '--json', str(out), '--plot-fuel', str(fuel),
                 '--plot-gap-speed', str(gs)])
    return code, json.loads(out.read_text(encoding='utf-8')), fuel, gs, out


def test_the_grid_on_a_process_pool(pool_run, capsys):
    code, data, fuel, gs, _ = pool_run
    assert code == 0
    rows = data['drives']
    assert [(r['case']['cycle'], r['case']['followers']) for r in rows] == [
        ('hwfet', 0), ('hwfet', 3), ('us06', 0), ('us06', 3)]
    for r in rows:
        assert r['success'], r['status']
        assert r['baseline'] == 'acc' and r['collisions'] == 0 and r['baseline_collisions'] == 0
        assert r['min_gap_m'] >= 5.0 and r['duration_s'] == float(DURATION)
        assert set(r['time_gap_s']) == {'p5', 'p50', 'p95'} and 0.0 <= r['safety_override_fraction'] <= 1.0
        assert len(r['traces']['follower']['t_s']) == len(r['traces']['acc']['gap_m']) == int(DURATION) + 1
        if r['case']['followers'] == 0:
            assert r['where'] == 'harness' and 'followers_fuel_change_percent' not in r
        else:
            assert r['where'] == 'SUMO 1.28.0'
            assert isinstance(r['followers_fuel_change_percent'], float)
            assert r['emergency_braking'] == {'lead': 0, 'ego': 0, 'followers': 0}
    assert data['settings']['lead_cycles'] == ['hwfet', 'us06'] and data['settings']['modes'] == ['free']
    assert 'process pool of 2 workers' in data['settings']['executor']
    for png in (fuel, gs):
        assert png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n' and png.stat().st_size > 10_000


def test_a_row_depends_on_its_case_only(pool_run, params):
    """The same case in this process gives the pool's row (iteration budgets, SUMO's fixed seed)."""
    _, data, *_ = pool_run
    again = run_traffic_case(TrafficCase('hwfet', 3, duration_s=float(DURATION), params=params))
    pooled = data['drives'][1]
    assert json.loads(json.dumps(_without_timings(again))) == _without_timings(pooled)


def test_the_dask_cluster_gives_the_pools_rows(pool_run, tmp_path, capsys):
    from dask.distributed import Client, LocalCluster
    _, data, *_ = pool_run
    out = tmp_path / 'dask.json'
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster, \
            Client(cluster):
        code = main(['traffic-study', *GRID, '--scheduler', cluster.scheduler_address, '--json', str(out)])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert f'4 traffic drive pairs on Dask scheduler {cluster.scheduler_address}' in captured.out
    dask_rows = json.loads(out.read_text(encoding='utf-8'))['drives']
    assert [_without_timings(r) for r in dask_rows] == [_without_timings(r) for r in data['drives']]


def test_figures_redraw_from_the_saved_file(pool_run, tmp_path, capsys):
    _, data, _, _, saved = pool_run
    capsys.readouterr()
    png = tmp_path / 'again.png'
    assert main(['traffic-study', '--from-json', str(saved), '--plot-gap-speed', str(png),
                 '--plot-followers', '3']) == 0
    out = capsys.readouterr().out
    assert traffic_study_table(data['drives'])[2] in out and png.stat().st_size > 10_000
    assert '| HWFET | 0 | free |' in out and '| US06 | 3 | free |' in out


def test_an_unknown_mode_is_refused():
    with pytest.raises(ValueError, match="unknown mode 'eco'"):
        traffic_study_cases(['hwfet'], (0,), ('eco',))
    row = run_traffic_case(TrafficCase('hwfet', 0, mode='eco', duration_s=10.0))
    assert not row['success'] and "unknown mode 'eco'" in row['status']


def test_both_modes_in_one_study(tmp_path, capsys):
    """``--modes free,fixed``: a row per mode, the fixed-mode follower's on the ACC's speed (same gap, same
    time gaps), both against the same ACC."""
    out = tmp_path / 'modes.json'
    assert main(['traffic-study', '--lead-cycles', 'udds', '--followers', '0', '--modes', 'free,fixed',
                 '--duration-s', '120', '--workers', '1', '--no-progress', '--json', str(out)]) == 0
    text = capsys.readouterr().out
    assert '| UDDS | 0 | free |' in text and '| UDDS | 0 | fixed |' in text
    free, fixed = json.loads(out.read_text(encoding='utf-8'))['drives']
    assert (free['case']['mode'], fixed['case']['mode']) == ('free', 'fixed') and fixed['mode'] == 'fixed'
    assert fixed['success'] and fixed['baseline'] == 'acc' and fixed['collisions'] == 0 and fixed['min_gap_m'] >= 5.0
    assert fixed['baseline_corrected_fuel_l_per_100km'] == free['baseline_corrected_fuel_l_per_100km']
    assert fixed['time_gap_s'] == fixed['baseline_time_gap_s'] and fixed['replans'] == 0
    assert 0.0 < fixed['pulse_glide_fraction'] < 1.0 and fixed['engine_starts'] > 0


@pytest.mark.parametrize('args, words', [
    (['--lead-cycles', 'hwfet,nedc'], '--lead-cycles: nedc: cannot read the speed trace'),
    (['--lead-cycles', 'hwfet,,udds'], 'comma-separated'),
    (['--followers', '0,-1'], '--followers must be whole numbers within [0, 200]'),
    (['--followers', '2.5'], '--followers must be whole numbers'),
    (['--modes', 'fixed,eco'], "--modes: unknown mode 'eco'"),
    (['--lanes', '2'], '--lanes 2 is a SUMO road'),
    (['--duration-s', '0'], '--duration-s must be within (0'),
    (['--speed-kmh', 'fast'], "--speed-kmh: not a number: 'fast'"),
    (['--workers', '2', '--scheduler', 'tcp://127.0.0.1:8786'], '--workers does not apply with --scheduler'),
    (['--json', '/nonexistent/study.json'], '--json'),
    (['--plot-fuel', '/nonexistent/f.png'], '--plot-fuel'),
    (['--from-json', '/nonexistent/study.json'], '--from-json /nonexistent/study.json: not a traffic-study file'),
    (['--followers', '5', '--plot-gap-speed', 'gs.png'], '--plot-followers 0 is not in --followers 5'),
])
def test_bad_arguments_exit_2_with_one_line(args, words, capsys):
    assert main(['traffic-study', *args]) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and words in lines[0], captured.err
    assert captured.out == ''
