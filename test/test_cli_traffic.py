"""The command line behind a lead: ``closed-loop --lead-cycle`` and ``traffic`` (real SUMO), as subprocesses."""

import csv
import json
import os
import subprocess
import sys

import pytest

from hev_cruise_planner.vehicle.loader import load_params

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
LEAD_KEYS = ('fuel_saving_percent', 'baseline', 'collisions', 'min_gap_m', 'time_gap_s', 'safety_override_fraction',
             'replan_time_ms')


def run(*args, **env_vars):
    env = dict(os.environ, PYTHONPATH=ROOT, MPLBACKEND='Agg', **env_vars)
    return subprocess.run([sys.executable, '-m', 'hev_cruise_planner', *args], capture_output=True, text=True,
                          env=env, timeout=300)


def _check_lead_report(d):
    for key in LEAD_KEYS:
        assert key in d, key
    assert d['baseline'] == 'acc' and isinstance(d['collisions'], int) and d['collisions'] == 0
    assert d['min_gap_m'] >= 5.0
    assert set(d['time_gap_s']) == {'p5', 'p50', 'p95'} and set(d['replan_time_ms']) == {'p50', 'p99', 'max'}
    assert 0.0 <= d['safety_override_fraction'] <= 1.0
    assert isinstance(d['fuel_saving_percent'], float)
    assert set(d['step_time_ms']) == {'median', 'p99', 'max'} and d['step_time_ms']['max'] > 0
    # the saving with the planner's start penalty charged for every engine start of both egos
    starts, base_starts, pen = d['engine_starts'], d['baseline_engine_starts'], d['start_penalty_l']
    assert isinstance(starts, int) and isinstance(base_starts, int) and pen > 0
    ours = d['corrected_fuel_l_per_100km'] + starts * pen / d['distance_m'] * 1e5
    acc = d['baseline_corrected_fuel_l_per_100km'] + base_starts * pen / d['baseline_distance_m'] * 1e5
    assert d['fuel_saving_with_start_penalty_percent'] == pytest.approx((1 - ours / acc) * 100, abs=1e-9)


def test_closed_loop_behind_hwfet(tmp_path):
    csv_path, png = tmp_path / 'trace.csv', tmp_path / 'drive.png'
    out = run('closed-loop', '--mode', 'free', '--speed-kmh', '130', '--duration-s', '60', '--replan-period-s', '0.1',
              '--lead-cycle', 'hwfet', '--json', '--trace-csv', str(csv_path), '--plot', str(png))
    assert out.returncode == 0, out.stderr
    d = json.loads(out.stdout)
    _check_lead_report(d)
    assert d['lead'].startswith('hwfet') and d['duration_s'] == 60.0
    assert d['fuel_saving_percent'] == pytest.approx(
        (1 - d['corrected_fuel_l_per_100km'] / d['baseline_corrected_fuel_l_per_100km']) * 100)
    # the trace: both drives, every step boundary, the lead's gap and speed and the override flag beside the
    # free road's columns; it reproduces the report's figures
    assert png.stat().st_size > 10000
    with open(csv_path, newline='') as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == ['controller', 'time_s', 'distance_m', 'speed_mps', 'soc', 'grade_percent',
                             'engine_power_w', 'motor_power_w', 'brake_power_w', 'fuel_g', 'gap_m', 'lead_speed_mps',
                             'safety_override']
    for name, fuel_key in (('pulse_glide_follower', 'fuel_l'), ('acc', None)):
        mine = [r for r in rows if r['controller'] == name]
        assert len(mine) == 601 and mine[-1]['engine_power_w'] == '' and mine[-1]['safety_override'] == ''
        assert float(mine[-1]['time_s']) == pytest.approx(60.0)
        gaps = [float(r['gap_m']) for r in mine]
        assert min(gaps) >= 5.0 and all(float(r['lead_speed_mps']) >= 0 for r in mine)
        if fuel_key:
            assert min(gaps) == pytest.approx(d['min_gap_m'])
            assert float(mine[-1]['distance_m']) == pytest.approx(d['distance_m'])
            density = load_params().fuel.density
            assert float(mine[-1]['fuel_g']) == pytest.approx(d['fuel_l'] * density * 1e3, rel=1e-12)
            flags = [int(r['safety_override']) for r in mine[:-1]]
            assert sum(flags) / len(flags) == pytest.approx(d['safety_override_fraction'])


def test_closed_loop_behind_a_csv_lead_with_a_speed_limit(tmp_path):
    lead = tmp_path / 'lead.csv'
    lead.write_text('time_s,speed_mps\n0,22.2222\n200,22.2222\n')
    limits = tmp_path / 'limits.csv'
    limits.write_text('distance_m,speed_limit_kmh\n0,100\n600,60\n')
    out = run('closed-loop', '--mode', 'free', '--speed-kmh', '90', '--duration-s', '60', '--replan-period-s', '0.1',
              '--lead-cycle', str(lead), '--lead-initial-gap-m', '50', '--speed-limit-file', str(limits), '--json')
    assert out.returncode == 0, out.stderr
    d = json.loads(out.stdout)
    _check_lead_report(d)
    assert d['speed_limit_file'] == str(limits)


def test_traffic_with_a_forced_cut_in():
    out = run('traffic', '--lead-cycle', 'hwfet', '--lanes', '2', '--followers', '2', '--duration-s', '60',
              '--cut-in-at-s', '30', '--json')
    assert out.returncode == 0, out.stderr
    d = json.loads(out.stdout)
    _check_lead_report(d)
    cut = d['cut_in']
    assert 30.0 <= cut['time_s'] <= 30.5 and cut['gap_m'] < cut['gap_before_m'] and d['ego_leader_changes'] == 1
    assert d['collisions'] == 0 and d['emergency_braking']['cut_in'] == 0


def test_free_road_with_a_speed_limit(tmp_path):
    """closed-loop --speed-limit-file without a lead: the follower on the free road against the cruise control."""
    limits = tmp_path / 'limits.csv'
    limits.write_text('distance_m,speed_limit_kmh\n0,80\n200,50\n')
    out = run('closed-loop', '--mode', 'free', '--speed-kmh', '40', '--duration-s', '30', '--replan-period-s', '0.1',
              '--speed-limit-file', str(limits), '--json')
    assert out.returncode == 0, out.stderr
    d = json.loads(out.stdout)
    assert d['baseline'] == 'cruise_control' and d['lead'] == 'none' and d['speed_limit_file'] == str(limits)
    assert isinstance(d['fuel_saving_percent'], float) and d['collisions'] == 0 and d['min_gap_m'] is None
    grade = tmp_path / 'grade.csv'
    grade.write_text('distance_m,grade_percent\n0,0\n1000,1\n')
    out = run('closed-loop', '--mode', 'free', '--speed-kmh', '40', '--duration-s', '30', '--replan-period-s', '0.1',
              '--speed-limit-file', str(limits), '--grade-file', str(grade))
    assert out.returncode == 2 and '--grade-file with --speed-limit-file' in out.stderr


def test_fixed_mode_behind_udds_on_the_harness_and_in_sumo():
    """``closed-loop --mode fixed --lead-cycle`` and ``traffic --mode fixed``: the fixed-mode follower (the ACC's
    speed, SOC pulse and glide) against the ACC, the report's keys as in free mode."""
    out = run('closed-loop', '--mode', 'fixed', '--speed-kmh', '130', '--duration-s', '120', '--replan-period-s',
              '0.1', '--lead-cycle', 'udds', '--json')
    assert out.returncode == 0, out.stderr
    d = json.loads(out.stdout)
    _check_lead_report(d)
    assert d['mode'] == 'fixed' and d['controller'] == 'fixed_mode_follower' and d['replans'] == 0
    assert d['time_gap_s'] == d['baseline_time_gap_s'] and d['min_gap_m'] == d['baseline_min_gap_m']
    assert 0.0 < d['pulse_glide_fraction'] <= 1.0 and d['safety_override_fraction'] == 0.0
    out = run('traffic', '--mode', 'fixed', '--lead-cycle', 'udds', '--followers', '2', '--duration-s', '120',
              '--json')
    assert out.returncode == 0, out.stderr
    s = json.loads(out.stdout)
    _check_lead_report(s)
    assert s['mode'] == 'fixed' and s['emergency_braking'] == {'lead': 0, 'ego': 0, 'followers': 0}
    # SUMO moves the ego by the plant: the same drive as the harness's
    assert s['corrected_fuel_l_per_100km'] == pytest.approx(d['corrected_fuel_l_per_100km'], rel=1e-6)


def test_traffic_in_sumo():
    out = run('traffic', '--lead-cycle', 'hwfet', '--followers', '3', '--duration-s', '60', '--json')
    assert out.returncode == 0, out.stderr
    d = json.loads(out.stdout)
    _check_lead_report(d)
    assert d['sumo_version'].startswith('SUMO ') and d['followers'] == 3 and d['lanes'] == 1
    for key in ('followers_fuel_change_percent', 'followers_travel_time_change_percent'):
        assert key in d
    assert isinstance(d['followers_fuel_change_percent'], float)
    assert d['emergency_braking'] == {'lead': 0, 'ego': 0, 'followers': 0}


CL = ['closed-loop', '--mode', 'free', '--speed-kmh', '100', '--duration-s', '30', '--replan-period-s', '0.1']


@pytest.mark.parametrize('args, reason', [
    (CL + ['--lead-cycle', 'nosuch'], '--lead-cycle'),
    (CL + ['--lead-cycle', '/nonexistent/lead.csv'], 'cannot read'),
    (CL + ['--lead-cycle', 'hwfet', '--lead-initial-gap-m', '1'], '--lead-initial-gap-m'),
    (CL + ['--lead-cycle', 'hwfet', '--lead-initial-gap-m', 'nan'], '--lead-initial-gap-m'),
    (CL + ['--lead-cycle', 'hwfet', '--speed-limit-file', '/nonexistent.csv'], '--speed-limit-file'),
    (CL + ['--speed-limit-file', '/nonexistent.csv'], '--speed-limit-file: /nonexistent.csv'),
    (CL + ['--lead-initial-gap-m', '20'], '--lead-initial-gap-m needs --lead-cycle'),
    (['closed-loop', '--mode', 'fixed', '--speed-kmh', '30', '--duration-s', '30', '--replan-period-s', '0.1',
      '--speed-limit-file', '/nonexistent.csv'], '--speed-limit-file without --lead-cycle needs --mode free'),
    (['traffic', '--lead-cycle', 'hwfet', '--mode', 'eco'], 'invalid choice'),
    (CL + ['--lead-cycle', 'hwfet', '--trace-csv', '/nonexistent/folder/x.csv'], '--trace-csv'),
    (CL + ['--speed-limit-file', '/nonexistent.csv', '--plot', 'x.png'], '--plot with --speed-limit-file needs'),
    (['traffic', '--lead-cycle', 'hwfet', '--cut-in-at-s', '100'], '--cut-in-at-s needs --lanes 2'),
    (['traffic', '--lead-cycle', 'hwfet', '--lanes', '2', '--cut-in-at-s', '900'], '--cut-in-at-s must be within'),
    (CL + ['--lead-cycle', 'hwfet', '--plot', '/nonexistent/folder/x.png'], '--plot'),
    (['traffic', '--followers', '3'], 'needs --lead-cycle'),
    (['traffic', '--lead-cycle', 'hwfet', '--followers', '-1'], '--followers'),
    (['traffic', '--lead-cycle', 'hwfet', '--lanes', '3'], 'lanes'),
    (['traffic', '--lead-cycle', 'hwfet', '--duration-s', '0'], '--duration-s'),
    (['traffic', '--lead-cycle', 'hwfet', '--speed-kmh', 'x'], 'not a number'),
])
def test_bad_lead_arguments_exit_2_with_one_line(args, reason):
    out = run(*args)
    assert out.returncode == 2, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and reason in lines[0] and out.stdout == ''


def test_us06_without_its_wheel_says_the_download_command(tmp_path):
    out = run(*CL, '--lead-cycle', 'us06', HEV_CYCLE_CACHE=str(tmp_path))
    assert out.returncode == 2 and out.stdout == ''
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and '--lead-cycle: us06' in lines[0] and 'pip download' in lines[0]


def test_a_bad_lead_file_names_its_line(tmp_path):
    lead = tmp_path / 'lead.csv'
    lead.write_text('time_s,speed_mps\n0,20\n0,21\n')
    out = run(*CL, '--lead-cycle', str(lead))
    assert out.returncode == 2 and 'line 3' in out.stderr and len(out.stderr.strip().splitlines()) == 1
