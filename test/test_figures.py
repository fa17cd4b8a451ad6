"""`python -m hev_cruise_planner figures --quick` end to end: every PNG and the data table are written.

Runs the real CLI in a subprocess (as a user would) with two worker processes, so the process-pool path,
the progress bar and the JSON table are all exercised. Quick grids: ~25 s on two cores.
"""

import json
import os
import subprocess
import sys

import pytest

from hev_cruise_planner.figures import FIGURE_FILES


@pytest.fixture(scope='module')
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp('figures')
    env = dict(os.environ, MPLBACKEND='Agg')
    proc = subprocess.run([sys.executable, '-m', 'hev_cruise_planner', 'figures', '--out', str(out), '--quick',
                           '--workers', '2'], capture_output=True, text=True, env=env, timeout=600)
    return out, proc


def test_quick_run_writes_every_figure(quick_run):
    out, proc = quick_run
    assert proc.returncode == 0, proc.stderr[-3000:]
    for key, name in FIGURE_FILES.items():
        path = out / name
        assert path.is_file(), key
        with open(path, 'rb') as fh:
            assert fh.read(8) == b'\x89PNG\r\n\x1a\n'
        assert path.stat().st_size > 10_000, key            # a drawn figure, not an empty canvas
    assert 'Speed-PnG break-even' in proc.stdout
    assert '/12' in proc.stderr                              # the progress bar of the rule maps (12 tasks)


def test_quick_run_data_table(quick_run):
    out, proc = quick_run
    with open(out / 'figures_data.json', encoding='utf-8') as fh:
        data = json.load(fh)                                  # strict JSON: NaN was written as null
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


def test_bad_worker_count_is_rejected(tmp_path):
    proc = subprocess.run([sys.executable, '-m', 'hev_cruise_planner', 'figures', '--out', str(tmp_path),
                           '--quick', '--workers', '0'], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and 'workers' in proc.stderr
