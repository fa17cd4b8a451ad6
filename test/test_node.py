"""The planner node in-process: its SingleThreadedExecutor in a thread, driven by a test node over real DDS.

No mocks: real rclpy, real topics, services and parameter services, the real solver. Tests wait on
conditions (the node's latest inputs, replies, received messages), never on fixed sleeps.
"""

import json
import math
import threading
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.parameter import Parameter
from ros_helpers import Driver, node_starter, wait_until
from std_msgs.msg import Float64MultiArray

from hev_cruise_planner.ros.jobs import BUSY_ERROR, REPLY_KEYS
from hev_cruise_planner.ros.node import CruisePlannerNode
from hev_cruise_planner.ros.parameters import MAX_SAMPLES, ConfigError, build_planner
from hev_cruise_planner.ros.wire import SEQUENCES, layout_label, parse_layout, to_multiarray
from hev_cruise_planner.vehicle import model
from hev_cruise_planner.vehicle.loader import default_config_path, load_params

pytestmark = pytest.mark.wall_clock     # real nodes on the wall clock: runs alone (conftest)

KMH = 1 / 3.6
PARAMS = load_params()
P_E_LIMIT_W = 60e3                        # issue 3: 0 <= P_e <= 60 kW
UNITS = {'engine_power_w': 'W', 'motor_power_w': 'W', 'speed_mps': 'm/s', 'soc': '1',
         'engine_speed_radps': 'rad/s', 'cvt_ratio': '1'}


class GatedPlanner:
    """A real CruisePlanner whose solve waits until the test opens the gate (for busy/concurrency tests)."""

    def __init__(self, planner):
        self._planner = planner
        self.entered = threading.Event()
        self.gate = threading.Event()

    def __getattr__(self, name):
        return getattr(self._planner, name)

    def solve(self, *args, **kwargs):
        self.entered.set()
        assert self.gate.wait(60.0), 'gate never opened'
        return self._planner.solve(*args, **kwargs)


@pytest.fixture
def start_planner():
    """start_planner(planner_factory=None, **parameters) -> (node, driver): a planner in a fresh namespace
    on a SingleThreadedExecutor (as in production), and a driver for it."""
    with node_starter(CruisePlannerNode, Driver, 'planner services/subscriptions not discovered') as start:
        def start_planner(planner_factory=None, **parameters):
            return start(parameters, planner_factory=planner_factory)
        start_planner.ctx = start.ctx
        yield start_planner


def same(a, b):
    """Replies are strict JSON rounded to 12 significant digits; non-finite numbers are null."""
    if b is None or (isinstance(a, float) and not math.isfinite(a)):
        return b is None and not math.isfinite(a)
    return math.isclose(a, b, rel_tol=1e-10)


def publish_and_wait(node, driver, speed_mps, soc):
    """Publish both inputs and wait until the in-process node holds them."""
    def holds():
        v, s = node.inputs.latest()
        return (v is not None and s is not None and (v == speed_mps or math.isnan(v) and math.isnan(speed_mps))
                and (s == soc or math.isnan(s) and math.isnan(soc)))
    assert wait_until(lambda: (driver.publish_inputs(speed_mps, soc), holds())[1], 10.0, period_s=0.05), \
        'inputs never arrived'


def solve_ok(driver, speed_mps, soc, attempts=50):
    """Publish, solve, until the reply is for these inputs (inputs and ~/solve travel on different channels,
    and a volatile reader drops samples from a writer it has not matched yet); assert a plan."""
    for _ in range(attempts):
        driver.publish_inputs(speed_mps, soc)
        success, reply = driver.solve()
        if same(speed_mps, reply.get('target_speed_mps')) and same(soc, reply.get('soc0')):
            break
        wait_until(lambda: False, 0.05)
    assert success, reply
    assert same(speed_mps, reply['target_speed_mps']) and same(soc, reply['soc0'])
    return reply, driver.wait_for_plan(reply['plan_id'])


def check_sequences(received, reply, period_s):
    """Layout, lengths, units, stamps, bounds, and the fuel of the published engine setpoints vs the plan's."""
    horizon = reply['horizon_s']
    n = math.floor(horizon / period_s + 1e-9) + 1
    for key in SEQUENCES:
        seq, raw = received[key], received['raw'][key]
        assert seq['period_s'] == period_s and seq['t0_s'] == 0.0 and seq['unit'] == UNITS[key]
        assert seq['plan_id'] == reply['plan_id'] and seq['size'] == n == seq['stride'] == len(raw.data)
        assert seq['stamp_ns'] == reply['stamp_ns'] > 0
        assert raw.layout.data_offset == 0 and raw.layout.dim[0].label.startswith('time;')
        assert np.all(np.isfinite(seq['values']))
    info = received['info']
    assert info['plan_id'] == reply['plan_id'] and info['setpoint_period_s'] == period_s
    assert info['num_samples'] == n and info['fuel_l_per_100km'] == reply['fuel_l_per_100km']
    pe = received['engine_power_w']['values']
    assert pe.min() >= 0.0 and pe.max() <= min(P_E_LIMIT_W, PARAMS.engine.power_max) + 1e-6
    soc = received['soc']['values']
    assert soc[0] == pytest.approx(reply['soc0'], abs=1e-9)
    assert np.all((soc >= PARAMS.battery.soc_min) & (soc <= PARAMS.battery.soc_max))
    speed = received['speed_mps']['values']
    assert np.all(speed > 0) and speed.max() <= PARAMS.max_speed + 1e-9
    # Engine speed and CVT ratio: zero exactly where the engine is off, positive where it is on.
    on = pe > 10.0
    w, ratio = received['engine_speed_radps']['values'], received['cvt_ratio']['values']
    assert np.all(w[on] > 0) and np.all(w[~on] == 0) and np.all(ratio[on] > 0) and np.all(ratio[~on] == 0)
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


def assert_nothing_published_before(driver, mark, next_plan_id, speed_mps, soc):
    """After a failed request: the next good request publishes plan ``next_plan_id``, and that plan is all
    that arrived on any plan topic since ``mark`` (so the failure published nothing)."""
    reply, _ = solve_ok(driver, speed_mps, soc)
    assert reply['plan_id'] == next_plan_id
    received = driver.since(mark)
    assert all(ids == [next_plan_id] for ids in received.values()), received
    return reply


# --- pure helpers ------------------------------------------------------------------------------------

def test_layout_round_trip():
    msg = to_multiarray(np.array([1.0, 2.0, 3.0]), 0.1, 7, 'W', 1234567890123)
    assert msg.layout.dim[0].label == layout_label(0.1, 7, 'W', 1234567890123) == \
        'time;period_s=0.1;t0_s=0.0;stamp_ns=1234567890123;plan_id=7;unit=W'
    seq = parse_layout(msg)
    assert seq['period_s'] == 0.1 and seq['plan_id'] == 7 and seq['size'] == 3 and seq['unit'] == 'W'
    assert seq['stamp_ns'] == 1234567890123 and seq['values'].tolist() == [1.0, 2.0, 3.0]
    with pytest.raises(ValueError):
        parse_layout(Float64MultiArray())


# --- solving and publishing --------------------------------------------------------------------------

def test_solve_publishes_six_sequences_that_reproduce_the_fuel(start_planner):
    node, driver = start_planner(setpoint_period_s=0.01)
    reply, received = solve_ok(driver, 20 * KMH, 0.5)
    for key in REPLY_KEYS + ('plan_id', 'setpoint_period_s', 'num_samples', 'stamp_s', 'stamp_ns'):
        assert key in reply
    assert 'error' not in reply and 'warning' not in reply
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
    # The engine speed on the best-BSFC line at that power, and the CVT ratio of eq. (5).
    w0 = received['engine_speed_radps']['values'][0]
    assert w0 == pytest.approx(float(model.engine_speed_radps(PARAMS, pe[0])), rel=1e-9)
    assert received['cvt_ratio']['values'][0] == pytest.approx(
        float(model.cvt_ratio(PARAMS, speed[0], pe[0])), rel=1e-9)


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
    ('nodes_per_phase', 61, 'out of range'),
    ('setpoint_period_s', 0.0, 'out of range'),
    ('horizon_s', -1.0, 'out of range'),
    ('horizon_s', 1e-9, 'horizon_s must be 0'),
    ('horizon_s', 30, 'Wrong parameter type'),
    ('max_wall_time_s', 0.0, 'out of range'),
    ('max_input_age_s', -1.0, 'out of range'),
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
    assert '\n' not in result.reason
    assert driver.get_parameters(name) == before
    reply, received = solve_ok(driver, 20 * KMH, 0.5)      # the old configuration still plans
    assert reply['mode'] == 'fixed' and reply['num_samples'] == 20001


def test_a_planner_build_that_raises_anything_is_a_rejected_change(start_planner):
    """The last-resort guard: whatever the core raises while building, the change is rejected, not fatal."""
    def factory(cfg):
        if cfg['nodes_per_phase'] == 13:
            raise ZeroDivisionError('float division by zero')
        return build_planner(cfg)
    node, driver = start_planner(planner_factory=factory)
    (result,) = driver.set_parameters(nodes_per_phase=13)
    assert not result.successful and 'ZeroDivisionError: float division by zero' in result.reason
    reply, _ = solve_ok(driver, 30 * KMH, 0.5)
    assert reply['strategy'] == 'speed_png'


@pytest.mark.parametrize('outcome', ['accepted', 'refused'])
def test_a_slow_planner_build_never_stops_the_node_answering(start_planner, tmp_path, outcome):
    """A vehicle_config change builds the new planner off the executor thread (issue 29: a degenerate file
    froze the node for 30 s): meanwhile ~/solve plans with the old planner, parameters and diagnostics are
    served, and the change is answered when the build is ready or refused."""
    slow = str(tmp_path / 'slow.yaml')
    with open(default_config_path(), encoding='utf-8') as f, open(slow, 'w', encoding='utf-8') as out:
        out.write(f.read())
    entered, gate = threading.Event(), threading.Event()

    def factory(cfg):
        if cfg['vehicle_config'] == slow:
            entered.set()
            assert gate.wait(60.0), 'gate never opened'
            if outcome == 'refused':
                raise ConfigError('vehicle_config refused by the test')
        return build_planner(cfg)
    node, driver = start_planner(planner_factory=factory)
    diagnostics = []
    driver.create_subscription(DiagnosticArray, '/diagnostics', diagnostics.append, 10)
    solve_ok(driver, 30 * KMH, 0.5)
    change = driver.params.set_parameters([Parameter('vehicle_config', value=slow)])
    try:
        assert entered.wait(30.0), 'the build never started'
        publish_and_wait(node, driver, 31 * KMH, 0.5)                   # inputs are taken
        success, reply = driver.solve(timeout_s=10.0)                   # the old planner still plans
        assert success and same(31 * KMH, reply['target_speed_mps']), reply
        assert driver.get_parameters('vehicle_config', timeout_s=10.0) == {'vehicle_config': ''}
        seen = len(diagnostics)
        assert wait_until(lambda: len(diagnostics) > seen + 1, 5.0)     # health keeps coming
        assert not change.done()
    finally:
        gate.set()
    assert wait_until(change.done, 30.0), 'the change was never answered'
    (result,) = change.result().results
    if outcome == 'accepted':
        assert result.successful, result.reason
        assert driver.get_parameters('vehicle_config') == {'vehicle_config': slow}
    else:
        assert not result.successful and 'refused by the test' in result.reason
        assert driver.get_parameters('vehicle_config') == {'vehicle_config': ''}
    reply, _ = solve_ok(driver, 32 * KMH, 0.5)
    assert reply['strategy'] == 'speed_png'


# --- bad input changes nothing -------------------------------------------------------------------------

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
    mark = driver.mark()
    publish_and_wait(node, driver, speed_kmh * KMH, soc)
    success, reply = driver.solve()
    assert not success and fragment in reply['error'] and reply['error_kind'] == 'invalid_request'
    assert all(reply[k] is None for k in REPLY_KEYS if k != 'solve_time_s')
    assert_nothing_published_before(driver, mark, good['plan_id'] + 1, 30 * KMH, 0.5)


@pytest.mark.parametrize('missing', ['target_speed', 'soc'])
def test_no_input_received_yet(start_planner, missing):
    node, driver = start_planner()
    if missing == 'soc':
        assert wait_until(lambda: (driver.publish_inputs(speed_mps=20 * KMH), node.inputs.latest()[0])[1], 10.0,
                          period_s=0.05)
    mark = driver.mark()
    success, reply = driver.solve()
    assert not success and reply['error_kind'] == 'no_input'
    assert f'{node.get_namespace()}/{missing}' in reply['error']
    success, reply = driver.solve()                          # still answers
    assert not success and reply['error_kind'] == 'no_input'
    assert_nothing_published_before(driver, mark, 1, 20 * KMH, 0.5)


def test_stale_input_is_refused(start_planner):
    node, driver = start_planner(max_input_age_s=0.2)
    good, _ = solve_ok(driver, 30 * KMH, 0.5)
    mark = driver.mark()
    # Wait (on the node's own view) until its inputs are older than max_input_age_s, then ask.
    assert wait_until(lambda: node.health.input_age_s() > 0.3, 10.0)
    success, reply = driver.solve()
    assert not success and reply['error_kind'] == 'stale_input' and 'max_input_age_s' in reply['error']
    assert_nothing_published_before(driver, mark, good['plan_id'] + 1, 30 * KMH, 0.5)
    (result,) = driver.set_parameters(max_input_age_s=0.0)     # 0 = off
    assert result.successful
    assert wait_until(lambda: node.health.input_age_s() > 0.3, 10.0)
    success, reply = driver.solve()
    assert success, reply


def test_solver_time_out_is_refused_and_the_last_plan_stays(start_planner):
    node, driver = start_planner()
    good, _ = solve_ok(driver, 20 * KMH, 0.5)
    mark = driver.mark()
    (result,) = driver.set_parameters(max_wall_time_s=0.001)
    assert result.successful, result.reason
    publish_and_wait(node, driver, 23 * KMH, 0.5)          # a new target: no memo, a real solve
    success, reply = driver.solve()
    assert not success and reply['error_kind'] == 'planning_error', reply
    assert 'max_wall_time_s' in reply['error'] and reply['strategy'] is None
    (result,) = driver.set_parameters(max_wall_time_s=30.0)
    assert result.successful
    assert_nothing_published_before(driver, mark, good['plan_id'] + 1, 20 * KMH, 0.5)


def test_error_kinds_do_not_depend_on_what_failed_before(start_planner):
    """rclpy refuses one log call site at two severities; the node logs each kind from its own site."""
    node, driver = start_planner()
    success, reply = driver.solve()
    assert reply['error_kind'] == 'no_input'
    publish_and_wait(node, driver, float('nan'), 0.5)
    assert driver.solve()[1]['error_kind'] == 'invalid_request'
    (result,) = driver.set_parameters(max_wall_time_s=0.001)
    assert result.successful
    publish_and_wait(node, driver, 23 * KMH, 0.5)
    assert driver.solve()[1]['error_kind'] == 'planning_error'
    publish_and_wait(node, driver, float('nan'), 0.5)
    assert driver.solve()[1]['error_kind'] == 'invalid_request'


# --- concurrency ---------------------------------------------------------------------------------------

def test_during_a_solve_a_second_request_is_busy_and_inputs_parameters_diagnostics_flow(start_planner):
    gated = []

    def factory(cfg):
        gated.append(GatedPlanner(build_planner(cfg)))
        return gated[-1]
    node, driver = start_planner(planner_factory=factory)
    diagnostics = []
    driver.create_subscription(DiagnosticArray, '/diagnostics', diagnostics.append, 10)
    planner = gated[-1]
    publish_and_wait(node, driver, 30 * KMH, 0.5)
    first = driver.call_async()
    assert planner.entered.wait(10.0) and node.solving
    # Inputs taken during the solve.
    publish_and_wait(node, driver, 40 * KMH, 0.55)
    # A second request is refused at once.
    second_success, second = driver.solve(timeout_s=10.0)
    assert not second_success and second['error'] == BUSY_ERROR and second['error_kind'] == 'busy'
    # A parameter that does not rebuild the planner is accepted during the solve.
    (result,) = driver.set_parameters(setpoint_period_s=0.2)
    assert result.successful
    # Diagnostics keep coming (the busy refusal publishes one at once, with WARN).
    assert wait_until(lambda: any(d.status[0].level == DiagnosticStatus.WARN for d in diagnostics), 10.0)
    assert not first.done()
    planner.gate.set()
    assert wait_until(first.done, 60.0)
    first_reply = json.loads(first.result().message)
    assert first.result().success, first_reply
    assert same(30 * KMH, first_reply['target_speed_mps'])       # the inputs at request time
    reply, received = solve_ok(driver, 40 * KMH, 0.55)            # the latest inputs win next time
    assert reply['plan_id'] == first_reply['plan_id'] + 1 and reply['setpoint_period_s'] == 0.2


def test_an_input_flood_during_a_solve_is_taken_at_most_ten_times_a_second(start_planner):
    """The mechanism that keeps a flood from starving the solver: during a solve each input topic is taken
    at most every INPUT_PERIOD_DURING_SOLVE_S; the latest value still wins afterwards."""
    from hev_cruise_planner.ros.worker import INPUT_PERIOD_DURING_SOLVE_S
    gated = []

    def factory(cfg):
        gated.append(GatedPlanner(build_planner(cfg)))
        return gated[-1]
    node, driver = start_planner(planner_factory=factory)
    planner = gated[-1]
    publish_and_wait(node, driver, 30 * KMH, 0.5)
    first = driver.call_async()
    assert planner.entered.wait(10.0)
    taken0, t0 = node.inputs.taken, time.monotonic()
    for k in range(4000):                                # about 1 s of messages from this thread
        driver.publish_inputs(float('nan') if k % 2 else 1e308, 50.0)
    elapsed = time.monotonic() - t0
    taken = node.inputs.taken - taken0
    assert taken <= 2 * (elapsed / INPUT_PERIOD_DURING_SOLVE_S + 2), (taken, elapsed)
    planner.gate.set()
    assert wait_until(first.done, 60.0) and first.result().success
    publish_and_wait(node, driver, 40 * KMH, 0.55)      # after the solve every message is taken again
    reply, _ = solve_ok(driver, 40 * KMH, 0.55)
    assert reply['strategy'] == 'speed_png'


# --- diagnostics -------------------------------------------------------------------------------------

def test_diagnostics_once_a_second_and_after_each_request(start_planner):
    node, driver = start_planner(max_input_age_s=2.0)
    got = []
    lock = threading.Lock()

    def record(msg):
        with lock:
            got.append(msg)
    driver.create_subscription(DiagnosticArray, '/diagnostics', record, 10)
    name = f'hev_cruise_planner: {node.get_fully_qualified_name()}'

    def latest(pred=lambda s: True):
        with lock:
            ours = [m.status[0] for m in got if m.status and m.status[0].name == name]
        return next((s for s in reversed(ours) if pred(s)), None)

    def values(status):
        return {kv.key: kv.value for kv in status.values}
    assert wait_until(lambda: latest() is not None, 5.0)             # the periodic one
    solve_ok(driver, 30 * KMH, 0.5)
    ok = latest(lambda s: values(s)['plans_published'] == '1')
    assert wait_until(lambda: latest(lambda s: values(s)['plans_published'] == '1') is not None, 5.0)
    ok = latest(lambda s: values(s)['plans_published'] == '1')
    assert ok.level == DiagnosticStatus.OK and 'plan 1 published' in ok.message
    v = values(ok)
    for key in ('plans_published', 'requests_refused', 'last_solve_time_ms', 'last_error_kind',
                'solve_time_ms_p99', 'mode', 'uptime_s'):
        assert key in v
    assert v['mode'] == 'free' and float(v['last_solve_time_ms']) > 0 and v['last_error_kind'] == ''
    publish_and_wait(node, driver, float('nan'), 0.5)
    driver.solve()
    assert wait_until(lambda: latest(lambda s: values(s)['last_error_kind'] == 'invalid_request') is not None, 5.0)
    warn = latest(lambda s: values(s)['last_error_kind'] == 'invalid_request')
    assert warn.level == DiagnosticStatus.WARN and values(warn)['requests_refused'] == '1'
    # No valid input for max_input_age_s: ERROR (the last input was NaN, so none is valid).
    assert wait_until(lambda: (latest() is not None and latest().level == DiagnosticStatus.ERROR), 10.0)
    assert 'no valid input' in latest().message
    # Counting once per second: two periodic messages arrive about a second apart.
    with lock:
        n = len(got)
    assert wait_until(lambda: len(got) >= n + 2, 5.0)


def test_use_sim_time_without_clock_warns(start_planner):
    node, driver = start_planner(use_sim_time=True)
    publish_and_wait(node, driver, 30 * KMH, 0.5)
    success, reply = driver.solve()
    assert success and reply['stamp_ns'] == 0 and 'use_sim_time' in reply['warning']
    assert driver.wait_for_plan(reply['plan_id'])['speed_mps']['stamp_ns'] == 0
