"""The study (hev_cruise_planner.study) end to end: computed, written, drawn, redrawn, and run on Dask.

`python -m hev_cruise_planner figures --quick` runs as a user would (a subprocess, two worker processes),
so the process-pool path, the progress bar and the JSON table are all exercised; its figures_data.json
is then redrawn without solving, and the same study is computed on a real dask.distributed LocalCluster
and compared with it. Quick grids: about 20 s for the CLI run and 20 s for the Dask run on two quiet cores
(both scale with the load of a shared machine: 40-90 s each were seen under a load of 4-6).
"""

import json
import os
import re
import subprocess
import sys

import matplotlib.image
import numpy as np
import pytest

from hev_cruise_planner.cli import main
from hev_cruise_planner.study import DATA_FILE, FIGURE_FILES, compute, compute_study

TIMING_KEYS = {'timings_s', 'solve_time_s', 'wall_time_s'}     # wall-clock times: differ from run to run


def _cli(*args, timeout=600):
    env = dict(os.environ, MPLBACKEND='Agg')
    return subprocess.run([sys.executable, '-m', 'hev_cruise_planner', 'figures', *map(str, args)],
                          capture_output=True, text=True, env=env, timeout=timeout)


@pytest.fixture(scope='module')
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp('figures')
    return out, _cli('--out', out, '--quick', '--workers', '2')


@pytest.fixture(scope='module')
def quick_data(quick_run):
    out, proc = quick_run
    assert proc.returncode == 0, proc.stderr[-3000:]
    with open(out / DATA_FILE, encoding='utf-8') as fh:
        return json.load(fh)                                  # strict JSON: NaN was written as null


def _assert_same_results(a, b, where=''):
    """Equal structure, strings, flags and None; numbers equal to 1e-7 relative (1e-6 absolute near 0).

    Tolerance: a planner re-planning warm equals a cold plan to 1e-7 (test_planner), and on another executor
    the tasks meet each worker's cached planners in another order. (Observed: identical to 12 digits.)
    """
    if isinstance(a, dict) and isinstance(b, dict):
        assert set(a) == set(b), (where, sorted(set(a) ^ set(b)))
        for key in a:
            if key not in TIMING_KEYS:
                _assert_same_results(a[key], b[key], f'{where}.{key}')
    elif isinstance(a, list) and isinstance(b, list):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            _assert_same_results(x, y, f'{where}[{i}]')
    elif isinstance(a, float) or isinstance(b, float):
        assert a == pytest.approx(b, rel=1e-7, abs=1e-6), where
    else:
        assert a == b, where


def test_quick_run_writes_every_figure(quick_run):
    out, proc = quick_run
    assert proc.returncode == 0, proc.stderr[-3000:]
    # the figures other than Fig. 10 are computed in the CLI's own process; the solvers' C-level warnings
    # stay off its stderr there as on the workers
    assert 'CasADi' not in proc.stderr and 'WARNING' not in proc.stderr, proc.stderr[-3000:]
    for key, name in FIGURE_FILES.items():
        path = out / name
        assert path.is_file(), key
        with open(path, 'rb') as fh:
            assert fh.read(8) == b'\x89PNG\r\n\x1a\n'
        assert path.stat().st_size > 10_000, key            # a drawn figure, not an empty canvas
    assert 'Speed-PnG break-even' in proc.stdout
    # the progress bar of the rule maps: one task per rule and speed (2 x 2), the caps solved inside it
    assert re.search(r'Fig\. 10 rule maps\s+\[#+\] 4/4 ', proc.stderr), proc.stderr[-2000:]


def test_quick_run_data_table(quick_data):
    data = quick_data
    for key in FIGURE_FILES:
        assert key in data, key
    assert data['settings']['quick'] is True
    # coarse but real numbers: the break-evens are bracketed and refined even in the quick run
    # (0.5 km/h bisection tolerance there, plus the 1 km/h mechanism agreement of test_analysis)
    assert abs(data['fig5']['break_even_kmh'] - data['fig5']['mechanism_break_even_kmh']) < 1.5
    assert 40.0 < data['fig7']['break_even_kmh']['soc_png'] < 55.0
    rows = {r['v_kmh']: r for r in data['fig5']['rows']}
    assert rows[20.0]['strategy'] == 'speed_png' and rows[20.0]['fuel_saving_percent'] > 40.0
    a = data['fig10']['rule_a_saving_percent']
    b = data['fig10']['rule_b_saving_percent']
    assert len(a) == len(data['fig10']['accels_mps2']) and len(a[0]) == len(data['fig10']['speeds_kmh'])
    diff = data['fig11']['a_minus_b_percent_points']
    assert diff[0][0] == pytest.approx(a[0][0] - b[0][0])
    assert set(data['timings_s']) == set(FIGURE_FILES)
    # the project's JSON rule: floats to 12 significant digits, so 60 / 3.6 * 3.6 is written as 60
    assert [case['target_speed_kmh'] for case in data['fig4']['cases']] == [20.0, 60.0, 120.0]


def _pixels(path):
    return matplotlib.image.imread(str(path))


def test_figures_are_redrawn_from_the_data_file_alone(quick_run, quick_data, tmp_path):
    # A fresh process with nothing but figures_data.json draws the same ten figures, pixel for pixel.
    out, _ = quick_run
    redrawn = tmp_path / 'redrawn'
    proc = _cli('--out', redrawn, '--from-data', out / DATA_FILE, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert 'redrew 10 figures' in proc.stdout
    assert sorted(os.listdir(redrawn)) == sorted(FIGURE_FILES.values())
    for key, name in FIGURE_FILES.items():
        np.testing.assert_array_equal(_pixels(redrawn / name), _pixels(out / name), err_msg=key)


def test_redraw_refuses_bad_input_and_changes_nothing(quick_data, tmp_path, capsys):
    # in this process (the CLI's main): an exception would fail the test, so there is no traceback path
    target = tmp_path / 'target'
    incomplete = tmp_path / 'incomplete.json'
    incomplete.write_text(json.dumps({k: v for k, v in quick_data.items() if k != 'fig9'}), encoding='utf-8')
    broken = tmp_path / 'broken.json'                      # every key present, one figure's content damaged
    damaged = dict(quick_data, fig10={k: v for k, v in quick_data['fig10'].items() if k != 'speeds_kmh'})
    broken.write_text(json.dumps(damaged), encoding='utf-8')
    not_json = tmp_path / 'not.json'
    not_json.write_text('{"settings": ', encoding='utf-8')
    for args, reason in (((tmp_path / 'absent.json',), 'cannot read'), ((not_json,), 'not JSON'),
                         ((incomplete,), 'missing: fig9'), ((broken,), 'does not hold a complete study'),
                         ((broken, '--quick'), '--quick does not apply')):
        assert main(['figures', '--out', str(target), '--from-data', *map(str, args)]) == 2, args
        captured = capsys.readouterr()
        lines = captured.err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith('error: ') and reason in lines[0], (args, captured.err)
        assert not target.exists(), args
    assert sorted(os.listdir(tmp_path)) == ['broken.json', 'incomplete.json', 'not.json']   # no scratch left


def test_bad_worker_count_is_rejected(tmp_path):
    proc = _cli('--out', tmp_path, '--quick', '--workers', '0', timeout=120)
    assert proc.returncode == 2 and 'workers' in proc.stderr


def test_an_output_that_is_not_a_folder_is_refused_before_any_work(quick_run, tmp_path, capsys):
    out, _ = quick_run
    a_file = tmp_path / 'a_file'
    a_file.write_text('keep me', encoding='utf-8')
    for extra in (['--quick'], ['--from-data', str(out / DATA_FILE)]):
        assert main(['figures', '--out', str(a_file), *extra]) == 2, extra
        assert capsys.readouterr().err.strip().splitlines() == [f'error: --out {a_file} exists and is not a folder']
        assert a_file.read_text(encoding='utf-8') == 'keep me'


def test_dask_cluster_gives_the_process_pools_results(quick_data, monkeypatch):
    # The Dask path of the docs, on a real cluster: a LocalCluster of two worker processes, the study's
    # sweeps submitted through the Client; compared with the CLI's process-pool run of the same grids.
    # Figs. 4 and 6 are solved in the calling process, on its cached planners: here without the last
    # optima that the tests before this one left in them (with one, a request starts warm from it, and its
    # plan's start says 'warm' where the CLI's fresh process says which cold start won)
    from dask.distributed import Client, LocalCluster

    from hev_cruise_planner.analysis import sweeps
    monkeypatch.setattr(sweeps._LOCAL, 'planners', {}, raising=False)     # none if no test before solved here
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        data = compute_study(quick=True, executor=client, progress=False, log=lambda message: None)
        ran_tasks = client.run(lambda: 'hev_cruise_planner.analysis.sweeps' in sys.modules)
        pids = client.run(os.getpid)
    assert len(set(pids.values())) == 2 and os.getpid() not in pids.values()
    assert list(ran_tasks.values()) == [True, True]           # both worker processes ran study tasks
    _assert_same_results(data, quick_data)


def test_scheduler_arguments_are_checked_before_any_work(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(compute, 'SCHEDULER_TIMEOUT_S', 1.0)     # nothing answers: no need to wait 10 s
    # --scheduler is connected before the output folder is made: an address with no scheduler (nothing
    # listens on port 9 here) is one line and leaves nothing behind; --workers does not go with it
    out = tmp_path / 'figures'
    for extra, reason in ((['--scheduler', 'tcp://127.0.0.1:9'], 'cannot connect to the Dask scheduler at'),
                          (['--scheduler', 'tcp://127.0.0.1:9', '--workers', '2'], '--workers does not apply')):
        assert main(['figures', '--out', str(out), '--quick', *extra]) == 2, extra
        lines = capsys.readouterr().err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith('error: ') and reason in lines[0], lines
        assert not out.exists()
