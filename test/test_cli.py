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


# --- output that cannot be written, argparse's errors, the re-plan period, long numbers (issue 29) -----------

def one_line_error(out, *reasons):
    lines = out.stderr.strip().splitlines()
    assert out.returncode == 2, (out.returncode, out.stderr)
    assert len(lines) == 1 and 'Traceback' not in out.stderr, out.stderr
    for reason in reasons:
        assert reason in lines[0], lines[0]
    return lines[0]


SOLVE = ['solve', '--mode', 'fixed', '--speed-kmh', '20', '--nodes', '5']
CLOSED_LOOP = ['closed-loop', '--mode', 'fixed', '--speed-kmh', '20', '--duration-s', '5', '--replan-period-s', '1']
STUDY = ['closed-loop-study', '--speeds-kmh', '60', '--modes', 'fixed', '--duration-s', '2', '--workers', '1',
         '--no-progress']


@pytest.mark.parametrize('command, option, target, reason', [
    (SOLVE, '--plot', '/dev/full', 'not a regular file'),        # exited 0 having written nothing
    (SOLVE, '--plot', '/proc/x.png', 'takes no new file'),       # refused only after the solve
    (CLOSED_LOOP, '--plot', '/dev/full', 'not a regular file'),
    (CLOSED_LOOP, '--plot', '/proc/x.png', 'takes no new file'),
    (CLOSED_LOOP, '--trace-csv', '/dev/full', 'not a regular file'),
    (CLOSED_LOOP, '--trace-csv', '/proc/x.csv', 'takes no new file'),
    (STUDY, '--json', '/dev/full', 'not a regular file'),        # OSError: [Errno 28] after the study
    (STUDY, '--json', '/proc/x.json', 'takes no new file'),      # FileNotFoundError after the study
    (STUDY, '--plot', '/dev/full', 'not a regular file'),
    (STUDY, '--plot', '/proc/x.png', 'takes no new file'),       # a 31-line traceback after the study
])
def test_an_output_that_cannot_be_written_is_refused_before_anything_is_run(command, option, target, reason):
    out = run(*command, option, target)
    one_line_error(out, option, target, reason)
    assert out.stdout == ''


@pytest.mark.skipif(os.geteuid() == 0, reason='root may write a read-only file')
def test_an_existing_read_only_file_is_refused_before_anything_is_run(tmp_path):
    png = tmp_path / 'plan.png'
    png.write_bytes(b'old')
    png.chmod(0o444)
    one_line_error(run(*SOLVE, '--plot', str(png)), '--plot', 'cannot be written')
    assert png.read_bytes() == b'old'


@pytest.mark.parametrize('args', [SOLVE + ['--json'], SOLVE, STUDY])
def test_output_into_a_full_stdout_exits_2_with_one_line(args):
    """Was a traceback (OSError: [Errno 28] at print); now one line, and nothing more from Python at exit."""
    env = dict(os.environ, PYTHONPATH=ROOT, MPLBACKEND='Agg')
    with open('/dev/full', 'w') as full:
        out = subprocess.run([sys.executable, '-m', 'hev_cruise_planner', *args], stdout=full,
                             stderr=subprocess.PIPE, text=True, env=env, timeout=300)
    one_line_error(out, 'cannot write to stdout: No space left on device')


def test_a_json_file_that_cannot_be_written_in_full_exits_2_and_keeps_the_old_file(tmp_path):
    """A disk that fills up while the study's JSON is written (here: a file-size limit of 100 bytes): one line,
    status 2, and the file that was there before is still whole (nothing half-written)."""
    import resource
    import signal

    def limit_file_size():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (100, 100))
    target = tmp_path / 'study.json'
    target.write_text('{"old": true}\n', encoding='utf-8')
    env = dict(os.environ, PYTHONPATH=ROOT, MPLBACKEND='Agg', PYTHONDONTWRITEBYTECODE='1')
    out = subprocess.run([sys.executable, '-m', 'hev_cruise_planner', *STUDY, '--json', str(target)],
                         capture_output=True, text=True, env=env, timeout=300, preexec_fn=limit_file_size)
    one_line_error(out, '--json', 'cannot write it')
    assert 'wrote' not in out.stdout
    assert target.read_text(encoding='utf-8') == '{"old": true}\n'
    assert sorted(p.name for p in tmp_path.iterdir()) == ['study.json']       # no scratch file left


@pytest.mark.parametrize('args, reason', [
    (['solve', '--mode', 'free', '--speed-kmh', '50', '--nodes', '1e3'], "argument --nodes: invalid int value: '1e3'"),
    (['solve', '--mode', 'free', '--speed-kmh', 'abc'], "argument --speed-kmh: not a number: 'abc'"),
    (['solve', '--mode', 'bogus', '--speed-kmh', '50'], "argument --mode: invalid choice: 'bogus'"),
    (['solve', '--speed-kmh', '50'], 'the following arguments are required: --mode'),
    (['closed-loop', '--mode', 'free', '--speed-kmh', '50', '--duration-s', 'x', '--replan-period-s', '1'],
     'argument --duration-s'),
    ([], 'the following arguments are required: command'),
])
def test_argparse_errors_are_one_line_and_the_usage_stays_in_help(args, reason):
    out = run(*args)
    line = one_line_error(out, reason, '--help')
    assert 'usage' not in out.stderr and out.stdout == ''
    assert len(line) < 200


@pytest.mark.parametrize('command', ['solve', 'closed-loop', 'closed-loop-study'])
def test_help_still_shows_the_usage(command):
    out = run(command, '--help')
    assert out.returncode == 0 and out.stdout.startswith('usage: python -m hev_cruise_planner ' + command)


@pytest.mark.parametrize('args, reason', [
    (['closed-loop', '--mode', 'free', '--speed-kmh', '50', '--duration-s', '10', '--replan-period-s', '1e-9'],
     '--replan-period-s must be at least the simulation step, 0.1 s'),
    (['closed-loop', '--mode', 'free', '--speed-kmh', '50', '--duration-s', '10', '--replan-period-s', '0.09'],
     '--replan-period-s must be at least the simulation step, 0.1 s'),
    (STUDY[:-1] + ['--replan-period-s', '1e-9'], '--replan-period-s must be within [0.1, 2]'),
])
def test_a_replan_period_below_the_simulation_step_is_refused(args, reason):
    one_line_error(run(*args), reason)


@pytest.mark.parametrize('args, reason', [
    (['solve', '--mode', 'free', '--speed-kmh', '1e300'], '--speed-kmh 1e+300 is outside [6.427, 142.9] km/h'),
    (['closed-loop', '--mode', 'free', '--speed-kmh', '1e300', '--duration-s', '10', '--replan-period-s', '1'],
     '--speed-kmh 1e+300 is outside [6.427, 142.9] km/h'),
    (['closed-loop', '--mode', 'free', '--speed-kmh', '50', '--duration-s', '10', '--replan-period-s', '1',
      '--initial-speed-kmh', '1e300'], '--initial-speed-kmh 1e+300 is outside (3.6, 142.9] km/h'),
    (['closed-loop', '--mode', 'free', '--speed-kmh', '50', '--duration-s', '10', '--replan-period-s', '1',
      '--initial-speed-kmh', '1'], '--initial-speed-kmh 1 is outside (3.6, 142.9] km/h'),
])
def test_numbers_in_error_lines_are_compact(args, reason):
    line = one_line_error(run(*args), reason)
    assert len(line) < 200, len(line)


def test_every_figure_writer_says_when_nothing_could_be_written(params, tmp_path):
    """matplotlib's savefig to /dev/full returns as if it had written the figure; the package's writers raise
    (what the CLI turns into one line), for the plan, drive, study and paper figures alike."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    from hev_cruise_planner.sim.baseline import BaselineCruiseController
    from hev_cruise_planner.sim.drive import drive
    from hev_cruise_planner.study import draw, plotting
    result = drive(params, BaselineCruiseController(params, 20 / 3.6), duration_s=2.0, initial_speed_mps=20 / 3.6)
    with pytest.raises(OSError, match='No space left'):
        plotting.plot_drive([result], '/dev/full')
    with pytest.raises(OSError, match='No space left'):
        plotting.plot_motor_map(params, '/dev/full')
    fig = plt.figure()
    with pytest.raises(OSError, match='No space left'):
        draw._save(plt, fig, '/dev/full')
    assert not plt.fignum_exists(fig.number)                 # closed all the same
    png = tmp_path / 'drive.png'
    plotting.plot_drive([result], str(png))                  # and a file that can be written is written whole
    assert png.read_bytes().startswith(b'\x89PNG') and sorted(p.name for p in tmp_path.iterdir()) == ['drive.png']
