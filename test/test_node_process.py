"""The planner as a separate process: the ``planner`` console script, and a colcon-built install.

Each test runs its processes in its own ROS_DOMAIN_ID and namespace, with LOCALHOST discovery.
"""

import contextlib
import json
import math
import os
import shutil
import signal
import subprocess
import sys

import pytest

from hev_cruise_planner.node import SEQUENCES

from ros_helpers import (Driver, NodeProcess, process_domain_id, ros_context, ros_env, script, unique_namespace,
                         wait_until)
from test_node import KMH, assert_nothing_new, check_sequences, solve_ok

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PARAMS_FILE = os.path.join(REPO, 'config', 'planner.yaml')


def assert_clean_exit(rc, err, expected=0):
    assert 'Traceback' not in err, err
    assert rc == expected, f'exit code {rc}; stderr:\n{err}'


@pytest.fixture
def planner_process():
    """planner_process(*ros_args, command=None) -> (process, driver, namespace, domain_id).

    Starts ``command`` (default: the ``planner`` console script) with ``--ros-args -r __ns:=<unique>
    *ros_args`` in a fresh ROS_DOMAIN_ID, and a driver node that has discovered it.
    """
    with contextlib.ExitStack() as stack:
        def start(*ros_args, command=None, env_extra=None, cwd=None):
            domain = process_domain_id()
            ns = unique_namespace()
            argv = [*(command or [script('planner')]), '--ros-args', '-r', f'__ns:={ns}', *ros_args]
            proc = NodeProcess(argv, ros_env(domain, **(env_extra or {})), cwd=cwd)
            stack.callback(proc.kill)
            ctx = stack.enter_context(ros_context(domain))
            driver = Driver(ctx, ns)
            stack.callback(driver.close)
            if not driver.wait_ready(30.0):
                proc.kill()
                raise AssertionError(f'planner not discovered; stderr:\n{proc.proc.stderr.read()}')
            return proc, driver, ns, domain
        yield start


def test_console_script_plans_latches_refuses_and_exits_cleanly_on_sigint(planner_process):
    proc, driver, ns, domain = planner_process('--params-file', PARAMS_FILE, '-p', 'setpoint_period_s:=0.05')
    reply, received = solve_ok(driver, 20 * KMH, 0.5)
    assert reply['strategy'] == 'speed_png' and reply['setpoint_period_s'] == 0.05
    check_sequences(received, reply, 0.05)
    # Bad input: refused, nothing published, the node keeps answering.
    count = driver.count()
    driver.publish_inputs(float('nan'), 0.5)
    success, bad = driver.solve()
    assert not success and bad['error_kind'] == 'invalid_request' and bad['target_speed_mps'] == 'nan'
    assert_nothing_new(driver, count, reply['plan_id'])
    # The shipped client, as a newcomer would use it from another shell.
    client = subprocess.run([script('plan_client'), '--speed-kmh', '20', '--soc', '0.6', '--node',
                             f'{ns}/hev_cruise_planner', '--timeout', '30'], env=ros_env(domain),
                            capture_output=True, text=True, timeout=90)
    assert client.returncode == 0, client.stderr
    lines = client.stdout.splitlines()
    client_reply = json.loads(lines[0])
    assert client_reply['plan_id'] == reply['plan_id'] + 1 and client_reply['soc0'] == 0.6
    for key, (topic, _unit) in SEQUENCES.items():
        assert any(line.startswith(f'{ns}/{topic}: plan {client_reply["plan_id"]}, 401 samples every 0.05 s')
                   for line in lines[1:]), client.stdout
    refused = subprocess.run([script('plan_client'), '--speed-kmh', '500', '--node', f'{ns}/hev_cruise_planner',
                              '--timeout', '30'], env=ros_env(domain), capture_output=True, text=True, timeout=90)
    assert refused.returncode == 1 and 'outside' in json.loads(refused.stdout)['error']
    # A controller that starts late gets the client's plan (latched, transient local).
    late = Driver(driver.context, ns, node_name='late_controller')
    try:
        assert late.wait_for_plan(client_reply['plan_id'])['soc']['values'][0] == pytest.approx(0.6)
    finally:
        late.close()
    rc, out, err = proc.stop(signal.SIGINT)
    assert_clean_exit(rc, err)
    assert 'plan 2: speed_png' in err + out


def test_sigterm_during_a_solve_exits_cleanly(planner_process):
    proc, driver, ns, domain = planner_process('-p', 'nodes_per_phase:=40')
    driver.publish_inputs(10 * KMH, 0.5)
    future = driver.call_async()
    wait_until(future.done, 0.5)                        # let the solve start (it takes seconds today)
    rc, out, err = proc.stop(signal.SIGTERM, timeout_s=60.0)
    assert_clean_exit(rc, err)
    # Normally the signal lands mid-solve and the node exits without waiting for the solver; a solver
    # fast enough to have answered already is fine too.
    assert 'exiting during a solve' in err or future.done(), err


@pytest.mark.parametrize('override, reason', [
    ('vehicle_config:=/nonexistent/vehicle.yaml', 'cannot be loaded'),
    ('mode:=bogus', "'free' or 'fixed'"),
    ('nodes_per_phase:=2', 'out of range'),
    ('horizon_s:=30', 'horizon_s'),             # an integer for a double parameter
])
def test_bad_configuration_at_start_up_is_a_clear_error(override, reason):
    proc = NodeProcess([script('planner'), '--ros-args', '-p', override], ros_env(process_domain_id()))
    assert wait_until(lambda: proc.proc.poll() is not None, 30.0)
    rc, out, err = proc.stop()
    assert_clean_exit(rc, err, expected=1)
    assert 'cannot start' in err and reason in err, err


def test_colcon_build_and_the_installed_planner_executable(tmp_path, planner_process):
    """The `ros2 run hev_cruise_planner planner` path: colcon build, source install/setup.bash, run the
    installed executable. Built from a copy of the package so nothing is written into the repository."""
    src = tmp_path / 'src' / 'hev_cruise_planner'
    src.mkdir(parents=True)
    for name in ('setup.py', 'setup.cfg', 'package.xml'):
        shutil.copy(os.path.join(REPO, name), src / name)
    for name in ('resource', 'config', 'hev_cruise_planner'):
        shutil.copytree(os.path.join(REPO, name), src / name,
                        ignore=shutil.ignore_patterns('__pycache__', '*.pyc', '*.egg-info'))
    bindir = os.path.dirname(sys.executable)
    env = dict(os.environ, PATH=bindir + os.pathsep + os.environ.get('PATH', ''))
    build = subprocess.run([os.path.join(bindir, 'colcon'), '--log-base', str(tmp_path / 'log'), 'build',
                            '--base-paths', str(tmp_path / 'src'), '--build-base', str(tmp_path / 'build'),
                            '--install-base', str(tmp_path / 'install'), '--event-handlers', 'console_cohesion-'],
                           cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert build.returncode == 0, build.stdout + build.stderr
    install = tmp_path / 'install'
    exe = install / 'hev_cruise_planner' / 'lib' / 'hev_cruise_planner' / 'planner'
    assert exe.is_file()
    assert (install / 'hev_cruise_planner' / 'share' / 'hev_cruise_planner' / 'config' / 'planner.yaml').is_file()
    # What `ros2 run` needs: the workspace sourced over the environment that has rclpy (here: this venv).
    launcher = tmp_path / 'ros2_run_planner.sh'
    launcher.write_text(f'export AMENT_PREFIX_PATH="{sys.prefix}${{AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}}"\n'
                        f'. "{install}/setup.sh"\n'
                        'python3 -c "import hev_cruise_planner as m; print(m.__file__)" >&2\n'
                        f'exec "{exe}" "$@"\n')
    share = install / 'hev_cruise_planner' / 'share' / 'hev_cruise_planner'
    proc, driver, ns, domain = planner_process('--params-file', str(share / 'config' / 'planner.yaml'),
                                               command=['/bin/sh', str(launcher)],
                                               env_extra={'PATH': env['PATH']}, cwd=str(tmp_path))
    reply, received = solve_ok(driver, 20 * KMH, 0.5)
    check_sequences(received, reply, 0.1)
    rc, out, err = proc.stop(signal.SIGINT)
    assert_clean_exit(rc, err)
    first_line = err.splitlines()[0]
    assert first_line.startswith(str(install)), f'the installed package was not the one imported: {first_line}'
