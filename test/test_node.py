"""The planner node in-process: a MultiThreadedExecutor in a thread, driven by a test node over real DDS.

No mocks: real rclpy, real topics, services and parameter services, the real solver.
"""

import json
import math
import time

import numpy as np
import pytest
from rclpy.parameter import Parameter
from std_msgs.msg import Float64MultiArray

from hev_cruise_planner import model
from hev_cruise_planner.node import (BUSY_ERROR, MAX_SAMPLES, REPLY_KEYS, SEQUENCES, CruisePlannerNode,
                                     layout_label, parse_layout, reply_json, to_multiarray)
from hev_cruise_planner.params import default_config_path, load_params

from ros_helpers import Driver, Spinner, ros_context, unique_namespace, wait_until

KMH = 1 / 3.6
PARAMS = load_params()
P_E_LIMIT_W = 60e3                        # issue 3: 0 <= P_e <= 60 kW
QUIET_S = 0.3                             # how long "nothing new was published" is watched


@pytest.fixture
def start_planner():
    """start_planner(**parameters) -> (node, driver): a planner in a fresh namespace and a driver for it."""
    with ros_context() as ctx:
        started = []

        def start(**parameters):
            ns = unique_namespace()
            node = CruisePlannerNode(context=ctx, namespace=ns,
                                     parameter_overrides=[Parameter(k, value=v) for k, v in parameters.items()])
            spinner = Spinner(ctx, node, multi=True)
            driver = Driver(ctx, ns)
            started.append((spinner, node, driver))
            assert driver.wait_ready(), 'planner services/subscriptions not discovered'
            return node, driver

        start.ctx = ctx
        yield start
        for spinner, node, driver in reversed(started):
            driver.close()
            spinner.stop()
            node.destroy_node()


def solve_ok(driver, speed_mps, soc, attempts=5):
    # Discovery is asymmetric: the driver may see the planner's subscription before the planner has
    # matched the driver's publisher, and a volatile reader drops samples from a writer it does not know
    # yet. A 'no_input' answer publishes nothing, so publishing again and repeating is harmless.
    for _ in range(attempts):
        driver.publish_inputs(speed_mps, soc)
        success, reply = driver.solve()
        if reply.get('error_kind') != 'no_input':
            break
    assert success, reply
    assert reply['target_speed_mps'] == speed_mps and reply['soc0'] == soc
    return reply, driver.wait_for_plan(reply['plan_id'])


def check_sequences(received, reply, period_s):
    """Layout, lengths, units, bounds, and the fuel of the published engine setpoints vs the plan's."""
    horizon = reply['horizon_s']
    n = math.floor(horizon / period_s + 1e-9) + 1
    units = {'engine_power_w': 'W', 'motor_power_w': 'W', 'speed_mps': 'm/s', 'soc': '1'}
    for key in SEQUENCES:
        seq, raw = received[key], received['raw'][key]
        assert seq['period_s'] == period_s and seq['t0_s'] == 0.0 and seq['unit'] == units[key]
        assert seq['plan_id'] == reply['plan_id'] and seq['size'] == n == seq['stride'] == len(raw.data)
        assert raw.layout.data_offset == 0 and raw.layout.dim[0].label.startswith('time;')
        assert np.all(np.isfinite(seq['values']))
    info = received['info']
    assert info['plan_id'] == reply['plan_id'] and info['setpoint_period_s'] == period_s
    assert info['num_samples'] == n and info['fuel_l_per_100km'] == reply['fuel_l_per_100km']
    pe = received['engine_power_w']['values']
    assert pe.min() >= 0.0 and pe.max() <= min(P_E_LIMIT_W, PARAMS.engine.power_max) + 1e-6
    soc = received['soc']['values']
    assert soc[0] == pytest.approx(reply['soc0'], abs=1e-9)
    assert np.all((soc >= PARAMS.battery.soc_min - 1e-9) & (soc <= PARAMS.battery.soc_max + 1e-9))
    speed = received['speed_mps']['values']
    assert np.all(speed > 0) and speed.max() <= PARAMS.max_speed + 1e-9
    # Fuel: trapezoid integral of the fuel rate of the published P_e vs the plan's l/100 km x distance.
    # Inside a phase the samples follow a smooth interpolant (error << 0.1 %). Each engine on/off jump
    # between two samples costs at most period * (rate jump) / 2; a pulse has two, so one period at the
    # peak rate bounds their sum. Tolerance = that + 0.1 % of the fuel.
    t = np.arange(n) * period_s
    rate = model.fuel_rate_l_per_s(PARAMS, pe)
    fuel_published = float(np.trapezoid(rate, t))
    fuel_plan = reply['fuel_l_per_100km'] * reply['target_speed_mps'] * horizon / 1e5
    tol = period_s * float(rate.max()) + 1e-3 * fuel_plan
    assert abs(fuel_published - fuel_plan) <= tol, (fuel_published, fuel_plan, tol)
    return fuel_published, fuel_plan, tol


# --- pure helpers ------------------------------------------------------------------------------------

def test_layout_round_trip_and_strict_json():
    msg = to_multiarray(np.array([1.0, 2.0, 3.0]), 0.1, 7, 'W')
    assert msg.layout.dim[0].label == layout_label(0.1, 7, 'W') == 'time;period_s=0.1;t0_s=0.0;plan_id=7;unit=W'
    seq = parse_layout(msg)
    assert seq['period_s'] == 0.1 and seq['plan_id'] == 7 and seq['size'] == 3 and seq['unit'] == 'W'
    assert seq['values'].tolist() == [1.0, 2.0, 3.0]
    bad = Float64MultiArray()
    with pytest.raises(ValueError):
        parse_layout(bad)
    line = reply_json({'a': float('nan'), 'b': np.float64(2.0), 'c': [float('inf')], 'e': 'x\ny'})
    assert '\n' not in line and json.loads(line) == {'a': 'nan', 'b': 2.0, 'c': ['inf'], 'e': 'x y'}


# --- solving and publishing --------------------------------------------------------------------------

def test_solve_publishes_four_sequences_that_reproduce_the_fuel(start_planner):
    node, driver = start_planner(setpoint_period_s=0.01)
    reply, received = solve_ok(driver, 20 * KMH, 0.5)
    for key in REPLY_KEYS + ('plan_id', 'setpoint_period_s', 'num_samples', 'stamp_s'):
        assert key in reply
    assert 'error' not in reply
    assert reply['mode'] == 'free' and reply['strategy'] == 'speed_png'
    assert reply['fuel_l_per_100km'] == pytest.approx(2.054, abs=0.01)
    assert reply['fuel_saving_percent'] > 40
    check_sequences(received, reply, 0.01)
    # Free mode: the distance is target speed x horizon (eq. 9), so the mean published speed is the target.
    speed = received['speed_mps']['values']
    assert np.trapezoid(speed, dx=0.01) / reply['horizon_s'] == pytest.approx(20 * KMH, rel=2e-3)
    # A pulse: the engine is on at the start (~18.5 kW, the best-efficiency point) and off later.
    pe = received['engine_power_w']['values']
    assert pe[0] == pytest.approx(18.5e3, rel=0.03) and pe[-1] < 10.0


def test_late_joining_subscriber_gets_the_latched_plan(start_planner):
    node, driver = start_planner()
    reply, received = solve_ok(driver, 120 * KMH, 0.5)
    assert reply['strategy'] == 'cs'
    check_sequences(received, reply, 0.1)
    late = Driver(start_planner.ctx, node.get_namespace(), node_name='late_controller')
    try:
        got = late.wait_for_plan(reply['plan_id'])
        for key in SEQUENCES:
            assert got[key]['values'].tolist() == received[key]['values'].tolist()
        assert got['info']['plan_id'] == reply['plan_id']
    finally:
        late.close()


def test_parameter_changes_through_the_parameter_services(start_planner, tmp_path):
    node, driver = start_planner()
    results = driver.set_parameters(mode='fixed', setpoint_period_s=0.5)
    assert all(r.successful for r in results), [r.reason for r in results]
    assert driver.get_parameters('mode', 'setpoint_period_s') == {'mode': 'fixed', 'setpoint_period_s': 0.5}
    reply, received = solve_ok(driver, 20 * KMH, 0.5)
    assert reply['mode'] == 'fixed' and reply['horizon_s'] == 100.0 and reply['strategy'] == 'soc_png'
    assert reply['fuel_l_per_100km'] == pytest.approx(3.22, abs=0.02)
    check_sequences(received, reply, 0.5)
    speed = received['speed_mps']['values']
    assert np.allclose(speed, 20 * KMH, rtol=1e-6)            # fixed mode holds the speed
    # A heavier vehicle through vehicle_config: takes effect for the next solve.
    text = open(default_config_path(), encoding='utf-8').read()
    assert 'value: 1450.0' in text
    heavy = tmp_path / 'heavy.yaml'
    heavy.write_text(text.replace('value: 1450.0', 'value: 1800.0', 1), encoding='utf-8')
    results = driver.set_parameters(vehicle_config=str(heavy), horizon_s=50.0)
    assert all(r.successful for r in results), [r.reason for r in results]
    reply2, received2 = solve_ok(driver, 20 * KMH, 0.5)
    assert reply2['horizon_s'] == 50.0 and received2['soc']['size'] == 101
    assert reply2['cs_fuel_l_per_100km'] > reply['cs_fuel_l_per_100km']


@pytest.mark.parametrize('name, value, reason', [
    ('mode', 'bogus', "'free' or 'fixed'"),
    ('nodes_per_phase', 2, 'out of range'),
    ('setpoint_period_s', 0.0, 'out of range'),
    ('horizon_s', -1.0, 'out of range'),
    ('horizon_s', 30, 'Wrong parameter type'),
    ('max_wall_time_s', 0.0, 'out of range'),
    ('vehicle_config', '/nonexistent/vehicle.yaml', 'cannot be loaded'),
    ('vehicle_config', 'BAD_FILE', 'cannot be loaded'),
    ('horizon_s', 3600.0, f'more than {MAX_SAMPLES}'),    # with setpoint_period_s = 0.005 below
])
def test_bad_parameter_values_are_rejected_with_a_reason(start_planner, tmp_path, name, value, reason):
    node, driver = start_planner(setpoint_period_s=0.005, mode='fixed')
    if value == 'BAD_FILE':
        value = str(tmp_path / 'bad.yaml')
        (tmp_path / 'bad.yaml').write_text('vehicle: {mass: {value: heavy}}\n', encoding='utf-8')
    before = driver.get_parameters(name)
    (result,) = driver.set_parameters(**{name: value})
    assert not result.successful and reason in result.reason, result.reason
    assert driver.get_parameters(name) == before
    reply, received = solve_ok(driver, 20 * KMH, 0.5)      # the old configuration still plans
    assert reply['mode'] == 'fixed' and reply['num_samples'] == 20001


# --- bad input changes nothing -------------------------------------------------------------------------

def assert_nothing_new(driver, count_before, plan_id):
    time.sleep(QUIET_S)
    assert driver.count() == count_before, 'a failed solve published something'
    for key in SEQUENCES:
        latest = driver.latest(key)
        assert (latest['plan_id'] if latest else None) == plan_id


@pytest.mark.parametrize('speed_kmh, soc, fragment', [
    (float('nan'), 0.5, 'finite'),
    (float('inf'), 0.5, 'finite'),
    (-20.0, 0.5, 'outside'),
    (0.0, 0.5, 'outside'),
    (3.0, 0.5, 'outside'),          # below the slowest speed the engine can hold (~6.4 km/h)
    (200.0, 0.5, 'outside'),        # above the motor's speed limit (~142.9 km/h)
    (20.0, 0.1, 'SOC'),
    (20.0, 0.95, 'SOC'),
    (20.0, 50.0, 'not %'),
    (20.0, float('nan'), 'SOC'),
    (20.0, float('-inf'), 'SOC'),
])
def test_bad_input_is_refused_and_the_last_plan_stays(start_planner, speed_kmh, soc, fragment):
    node, driver = start_planner(mode='fixed')
    good, _ = solve_ok(driver, 30 * KMH, 0.5)
    count = driver.count()
    driver.publish_inputs(speed_kmh * KMH, soc)
    assert wait_until(lambda: node.latest_inputs[1] is not None and (
        node.latest_inputs[1] == soc or math.isnan(soc)), 2.0)
    success, reply = driver.solve()
    assert not success and fragment in reply['error'] and reply['error_kind'] == 'invalid_request'
    assert all(reply[k] is None for k in REPLY_KEYS if k != 'solve_time_s')
    assert_nothing_new(driver, count, good['plan_id'])
    reply2, _ = solve_ok(driver, 30 * KMH, 0.5)             # still answers, and plans again
    assert reply2['plan_id'] == good['plan_id'] + 1


@pytest.mark.parametrize('missing', ['target_speed', 'soc'])
def test_no_input_received_yet(start_planner, missing):
    node, driver = start_planner()
    if missing == 'soc':
        driver.publish_inputs(speed_mps=20 * KMH)
    success, reply = driver.solve()
    assert not success and reply['error_kind'] == 'no_input'
    assert f'{node.get_namespace()}/{missing}' in reply['error']
    assert_nothing_new(driver, 0, None)
    success, reply = driver.solve()                          # still answers
    assert not success and reply['error_kind'] == 'no_input'


def test_solver_time_out_is_refused_and_the_last_plan_stays(start_planner):
    node, driver = start_planner()
    good, _ = solve_ok(driver, 20 * KMH, 0.5)
    count = driver.count()
    (result,) = driver.set_parameters(max_wall_time_s=0.001)
    assert result.successful, result.reason
    success, reply = driver.solve()
    assert not success and reply['error_kind'] == 'planning_error'
    assert 'max_wall_time_s' in reply['error'] and reply['strategy'] is None
    assert_nothing_new(driver, count, good['plan_id'])
    (result,) = driver.set_parameters(max_wall_time_s=30.0)
    assert result.successful
    reply2, _ = solve_ok(driver, 20 * KMH, 0.5)
    assert reply2['plan_id'] == good['plan_id'] + 1


# --- concurrency ---------------------------------------------------------------------------------------

def test_second_request_during_a_solve_is_refused_and_inputs_keep_flowing(start_planner):
    # A deliberately slow problem (10 km/h, 40 nodes per phase: seconds today). If the solver ever gets
    # so fast that the first solve ends before the second request arrives, the attempt is repeated.
    node, driver = start_planner(nodes_per_phase=40)
    driver.publish_inputs(10 * KMH, 0.5)
    for attempt in range(4):
        first = driver.call_async()
        assert wait_until(lambda: node.solving or first.done(), 10.0)
        driver.publish_inputs(12 * KMH, 0.55, settle_s=0.0)        # arrives during the solve
        inputs_flowed = wait_until(lambda: node.latest_inputs == (12 * KMH, 0.55) or first.done(), 5.0)
        inputs_flowed = inputs_flowed and not first.done()
        second_success, second = driver.solve(timeout_s=10.0)
        answered_during_solve = not first.done()
        assert wait_until(first.done, 60.0)
        first_reply = json.loads(first.result().message)
        if answered_during_solve and inputs_flowed:
            break
        driver.publish_inputs(10 * KMH, 0.5)
    else:
        pytest.skip('every solve finished before a second request could be sent')
    assert first.result().success, first_reply
    assert first_reply['target_speed_mps'] == 10 * KMH
    assert not second_success and second['error'] == BUSY_ERROR and second['error_kind'] == 'busy'
    assert node.latest_inputs == (12 * KMH, 0.55)
    reply, received = solve_ok(driver, 12 * KMH, 0.55)            # not stuck: the next request plans
    assert reply['plan_id'] == first_reply['plan_id'] + 1
