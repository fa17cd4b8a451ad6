"""The command line and its JSON contract, run as a real subprocess."""

import json
import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def run(*args):
    env = dict(os.environ, PYTHONPATH=ROOT, MPLBACKEND='Agg')
    return subprocess.run([sys.executable, '-m', 'hev_cruise_planner', *args], capture_output=True, text=True,
                          env=env, timeout=300)


def test_json_contract():
    out = run('solve', '--mode', 'free', '--speed-kmh', '20', '--json')
    assert out.returncode == 0, out.stderr
    d = json.loads(out.stdout)
    assert d['mode'] == 'free' and d['strategy'] == 'speed_png' and d['converged'] is True
    for key in ('fuel_l_per_100km', 'cs_fuel_l_per_100km', 'fuel_saving_percent', 'pulse_engine_power_kw',
                'speed_swing_percent', 'soc_swing_percent', 'knot_times_s', 'solve_time_s'):
        assert isinstance(d[key], (float, int, list)), key
    assert set(d['forward_sim']) == {'fuel_rel_error', 'terminal_speed_error_mps', 'terminal_soc_error'}
    assert set(d['trajectory']) == {'t_s', 'distance_m', 'speed_mps', 'soc', 'engine_power_w', 'motor_power_w'}


def test_summary_and_plot(tmp_path):
    png = tmp_path / 'plan.png'
    out = run('solve', '--mode', 'fixed', '--speed-kmh', '20', '--horizon-s', '100', '--soc', '0.5',
              '--nodes', '12', '--plot', str(png))
    assert out.returncode == 0, out.stderr
    assert 'soc_png' in out.stdout and 'l/100 km' in out.stdout
    assert png.stat().st_size > 10_000


@pytest.mark.parametrize('args, reason', [
    (['--speed-kmh', '-10'], 'positive'),
    (['--speed-kmh', 'nan'], 'positive'),
    (['--speed-kmh', '150'], 'outside'),
    (['--speed-kmh', '50', '--soc', '0.95'], 'SOC'),
    (['--speed-kmh', '50', '--nodes', '2'], 'nodes'),
    (['--speed-kmh', '50', '--horizon-s', '0'], 'horizon'),
    (['--speed-kmh', '50', '--config', '/nonexistent.yaml'], 'config'),
    (['--speed-kmh', '50', '--config', os.path.join(ROOT, 'config')], 'cannot read'),
    (['--speed-kmh', '50', '--horizon-s', '1e308'], '--horizon-s'),
    (['--speed-kmh', '20', '--horizon-s', '1'], '--horizon-s'),
    (['--speed-kmh', '50', '--nodes', '100'], '--nodes'),
    (['--speed-kmh', '50', '--plot', '/nonexistent/folder/plan.png'], 'does not exist'),
    (['--speed-kmh', '50', '--plot', ROOT], 'is a folder'),
])
def test_bad_arguments_exit_nonzero_with_one_line(args, reason):
    out = run('solve', '--mode', 'free', *args)
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and reason in lines[0] and out.stdout == ''


@pytest.mark.parametrize('group, name, value, reason', [
    ('engine', 'power_max', 1000.0, 'engine.power_max = 1000 W is outside its plausible range'),
    ('engine', 'eta_0', 0.0, 'engine efficiency'),
    ('vehicle', 'drag_coefficient', -0.28, 'drag_coefficient'),
    ('vehicle', 'drag_coefficient', 0.0, 'drag_coefficient must be > 0'),     # was a ZeroDivisionError
    ('vehicle', 'mass', 1e-9, 'vehicle.mass = 1e-09 kg is outside'),        # was a minute of solving
    ('battery', 'internal_resistance', 1000.0, 'internal_resistance = 1000 ohm is outside'),
    ('motor', 'speed_max', 10.0, 'speed'),
])
def test_inconsistent_vehicle_file_exits_2_with_one_line(tmp_path, group, name, value, reason):
    import yaml
    with open(os.path.join(ROOT, 'config', 'vehicle.yaml'), encoding='utf-8') as stream:
        raw = yaml.safe_load(stream)
    raw[group][name]['value'] = value
    path = tmp_path / 'vehicle.yaml'
    path.write_text(yaml.safe_dump(raw), encoding='utf-8')
    out = run('solve', '--mode', 'free', '--speed-kmh', '50', '--config', str(path))
    assert out.returncode == 2, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and reason in lines[0] and 'Traceback' not in out.stderr


def test_json_is_strict_and_free_of_float_noise():
    out = run('solve', '--mode', 'free', '--speed-kmh', '60', '--json')
    assert out.returncode == 0, out.stderr
    assert 'NaN' not in out.stdout and 'Infinity' not in out.stdout
    d = json.loads(out.stdout)
    assert d['target_speed_kmh'] == 60.0
