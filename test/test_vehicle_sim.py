"""The vehicle_sim node: real rclpy, real DDS; the published speed and SOC follow the model under a plan.

In-process: the node on its own /clock (20x real time) in a SingleThreadedExecutor thread, a probe node
publishing plans and recording ~/state, vehicle_speed and soc. As a process: the console script, its
exits on SIGINT/SIGTERM and on bad start-up parameters.
"""

import math
import threading

import numpy as np
import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from ros_helpers import (
    NodeProcess,
    Spinner,
    process_domain_id,
    ros_context,
    ros_env,
    script,
    unique_namespace,
    wait_until,
)
from rosgraph_msgs.msg import Clock
from scipy.integrate import solve_ivp
from std_msgs.msg import Float64, Float64MultiArray, MultiArrayDimension

from hev_cruise_planner.ros.vehicle_sim import (
    MEASUREMENT_QOS,
    STATE_FIELDS,
    STATE_LABEL,
    STATE_QOS,
    VehicleSimNode,
    parse_setpoints,
)
from hev_cruise_planner.ros.wire import PLAN_QOS, to_multiarray
from hev_cruise_planner.vehicle import model
from hev_cruise_planner.vehicle.loader import load_params
from hev_cruise_planner.vehicle.road import GradeProfile, parse_layout_label

pytestmark = pytest.mark.wall_clock     # real nodes on the wall clock: runs alone (conftest)

PARAMS = load_params()
V0 = 60 / 3.6
STEP_NS = 10_000_000                      # the node's default step_s = 0.01 s
FIELD = {name: i for i, name in enumerate(STATE_FIELDS)}


def setpoints(values, period_s, plan_id, stamp_ns=None):
    label = f'time;period_s={period_s!r};t0_s=0.0;plan_id={plan_id}'
    if stamp_ns is not None:
        label += f';stamp_ns={stamp_ns}'
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=label + ';unit=W', size=len(values), stride=len(values))]
    msg.data = [float(x) for x in values]
    return msg


class Probe(Node):
    def __init__(self, ctx, ns):
        super().__init__('probe', context=ctx)
        self.engine_pub = self.create_publisher(Float64MultiArray, f'{ns}/engine_power_setpoints', PLAN_QOS)
        self.motor_pub = self.create_publisher(Float64MultiArray, f'{ns}/motor_power_setpoints', PLAN_QOS)
        self.lock = threading.Lock()
        self.states, self.speeds, self.socs, self.clock = [], [], [], []
        deep = QoSProfile(depth=10000, reliability=STATE_QOS.reliability, durability=STATE_QOS.durability)
        self.create_subscription(Float64MultiArray, f'{ns}/vehicle_sim/state', self._state, deep)   # every sample
        self.create_subscription(Float64, f'{ns}/vehicle_speed', lambda m: self._add(self.speeds, m.data),
                                 MEASUREMENT_QOS)
        self.create_subscription(Float64, f'{ns}/soc', lambda m: self._add(self.socs, m.data), MEASUREMENT_QOS)
        self.create_subscription(Clock, '/clock', lambda m: self._add(self.clock, m.clock.sec + m.clock.nanosec * 1e-9),
                                 10)

    def _add(self, where, value):
        with self.lock:
            where.append(value)

    def _state(self, msg):
        assert msg.layout.dim[0].label == STATE_LABEL
        self._add(self.states, np.asarray(msg.data))

    def state_array(self):
        with self.lock:
            return np.array(self.states)

    def last_time(self):
        with self.lock:
            return self.states[-1][FIELD['t_s']] if self.states else -math.inf

    def publish_plan(self, engine_w, motor_w, period_s, plan_id, stamp_ns=None):
        self.engine_pub.publish(setpoints(engine_w, period_s, plan_id, stamp_ns))
        self.motor_pub.publish(setpoints(motor_w, period_s, plan_id, stamp_ns))


@pytest.fixture
def sim():
    """sim(**parameters) -> (node, probe), the node at 20x real time on its own /clock, discovered."""
    with ros_context() as ctx:
        started = []

        def start(**parameters):
            parameters.setdefault('real_time_factor', 20.0)
            ns = unique_namespace()
            node = VehicleSimNode(context=ctx, namespace=ns,
                                  parameter_overrides=[Parameter(k, value=v) for k, v in parameters.items()])
            probe = Probe(ctx, ns)
            spinner = Spinner(ctx, node, probe)
            started.append((spinner, node, probe))
            assert wait_until(lambda: probe.engine_pub.get_subscription_count() > 0
                              and probe.motor_pub.get_subscription_count() > 0 and len(probe.states) > 5, 20.0)
            return node, probe

        yield start
        for spinner, node, probe in started:
            spinner.stop()
            probe.destroy_node()
            node.destroy_node()


def predict(state, pieces):
    """Speed and SOC from a ~/state sample under piecewise-constant powers [(t_end_s, P_e, P_m)], flat road.

    Independent of the plant's code path: SciPy DOP853 on the model's equations.
    """
    t, y = state[FIELD['t_s']], [state[FIELD['speed_mps']], state[FIELD['soc']]]
    out = []
    for t_end, pe, pm in pieces:
        if t_end <= t:
            continue

        def rhs(_t, x, pe=pe, pm=pm):
            return [model.acceleration(PARAMS, x[0], pe, pm),
                    model.soc_rate(PARAMS, float(model.battery_power_any_sign(PARAMS, x[0], pm)))]
        sol = solve_ivp(rhs, (t, t_end), y, method='DOP853', rtol=1e-12, atol=1e-12, dense_output=True)
        out.append((t, t_end, sol.sol))
        t, y = t_end, sol.y[:, -1]
    return out


def evaluate(prediction, t):
    for t0, t1, f in prediction:
        if t0 <= t <= t1:
            return f(t)
    raise AssertionError(f'no prediction at {t}')


def test_speed_and_soc_follow_a_stamped_plan_as_the_model_says(sim):
    node, probe = sim()
    states = probe.state_array()
    # before any plan: the baseline holds the initial speed exactly (flat road, battery unused)
    assert np.allclose(states[:, FIELD['speed_mps']], V0, rtol=1e-9) and np.all(states[:, FIELD['plan_id']] == -1)
    assert wait_until(lambda: len(probe.clock) > 3, 10.0)        # the node is the clock
    # a plan that starts 1 s of simulated time from now, on a step boundary: 10 s at 20 kW while charging
    # at 3 kW, then 20 s at 5 kW with 2 kW of motor assist (300 samples every 0.1 s)
    start_ns = (int(probe.last_time() * 1e9) // STEP_NS + 100) * STEP_NS
    engine = np.r_[np.full(100, 20e3), np.full(200, 5e3)]
    motor = np.r_[np.full(100, -3e3), np.full(200, 2e3)]
    probe.publish_plan(engine, motor, 0.1, 1, stamp_ns=start_ns)
    start = start_ns * 1e-9
    assert wait_until(lambda: probe.last_time() >= start + 25.0, 30.0), 'the simulation did not reach the plan'
    states = probe.state_array()
    following = states[states[:, FIELD['plan_id']] == 1]
    assert following.size and np.all(following[:, FIELD['t_s']] >= start - 1e-9)   # not before its stamp
    before = states[states[:, FIELD['t_s']] <= start + 1e-9]
    assert np.all(before[:, FIELD['plan_id']] == -1)
    first = following[0]
    prediction = predict(first, [(start + 10.0, 20e3, -3e3), (start + 30.0, 5e3, 2e3)])
    checked = 0
    for row in following[1:]:
        t = row[FIELD['t_s']]
        if t > start + 25.0:
            break
        speed, soc = evaluate(prediction, t)
        assert row[FIELD['speed_mps']] == pytest.approx(speed, abs=1e-7), t
        assert row[FIELD['soc']] == pytest.approx(soc, abs=1e-9), t
        level = 0 if t <= start + 10.0 + 1e-9 else 1
        assert row[FIELD['engine_power_w']] == (20e3, 5e3)[level] and row[FIELD['motor_power_w']] == (-3e3, 2e3)[level]
        checked += 1
    assert checked > 100
    v10 = evaluate(prediction, start + 10.0)[0]
    assert v10 > V0 + 2.5                                        # it accelerated (20 kW against 6.3 kW of road load)
    # the measurement topics carry the state's values (published together; a depth-1 reader may miss some
    # samples of either topic under load, so most, not all, must match)
    with probe.lock:
        speeds, socs = list(probe.speeds), list(probe.socs)
    states = probe.state_array()                                   # taken after: it holds every speed sent
    known_speeds, known_socs = set(states[:, FIELD['speed_mps']]), set(states[:, FIELD['soc']])
    assert np.mean([x in known_speeds for x in speeds]) > 0.9 and np.mean([x in known_socs for x in socs]) > 0.9
    assert max(speeds) > V0 + 2.5 and min(socs) < 0.5 < max(socs)


def test_unstamped_plans_start_at_reception_and_bad_arrays_change_nothing(sim):
    node, probe = sim()
    cs = model.constant_speed_fuel(PARAMS, V0)[0]
    # the planner's own format (node.to_multiarray, no stamp): followed from when it arrives
    probe.engine_pub.publish(to_multiarray(np.full(50, cs), 0.1, 7, 'W'))
    sent = probe.last_time()
    probe.motor_pub.publish(to_multiarray(np.full(50, 4e3), 0.1, 7, 'W'))
    assert wait_until(lambda: probe.state_array()[-1, FIELD['plan_id']] == 7, 20.0)
    states = probe.state_array()
    following = states[states[:, FIELD['plan_id']] == 7]
    assert following[0, FIELD['t_s']] >= sent
    assert np.all(following[:, FIELD['motor_power_w']] == 4e3)
    t_now = probe.last_time()
    assert wait_until(lambda: probe.last_time() > t_now + 2.0, 20.0)
    assert probe.state_array()[-1, FIELD['soc']] < 0.5                 # the motor drains the battery
    # malformed arrays are ignored: the plan being followed stays
    bad = Float64MultiArray()
    bad.layout.dim = [MultiArrayDimension(label='garbage', size=2, stride=2)]
    bad.data = [1.0, 2.0]
    probe.engine_pub.publish(bad)
    probe.engine_pub.publish(setpoints([1e3, float('nan')], 0.1, 8))
    probe.motor_pub.publish(setpoints([1e3, 1e3], 0.1, 8))
    probe.engine_pub.publish(setpoints([1e3, 1e3, 1e3], 0.1, 9))        # sizes disagree
    probe.motor_pub.publish(setpoints([1e3, 1e3], 0.1, 9))
    t_now = probe.last_time()
    assert wait_until(lambda: probe.last_time() > t_now + 3.0, 20.0)
    states = probe.state_array()
    assert np.all(states[states[:, FIELD['t_s']] >= t_now, FIELD['plan_id']] == 7)
    assert node.context.ok()


def test_real_time_mode_follows_the_node_clock_without_publishing_clock(sim):
    node, probe = sim(real_time_factor=1.0, publish_period_s=0.05)
    assert not node.own_clock and node.count_publishers('/clock') == 0
    t0 = probe.last_time()
    now = node.get_clock().now().nanoseconds * 1e-9
    assert abs(now - t0) < 5.0                                        # simulated time = the node (wall) clock
    assert wait_until(lambda: probe.last_time() > t0 + 0.5, 20.0)
    assert np.allclose(probe.state_array()[:, FIELD['speed_mps']], V0, rtol=1e-9)


def test_closed_loop_with_the_planner_node_on_the_simulated_clock(sim):
    """The planner (use_sim_time) takes its SOC from vehicle_sim, plans; vehicle_sim follows the plan."""
    from ros_helpers import Driver

    from hev_cruise_planner.ros.node import CruisePlannerNode

    node, probe = sim()
    ns = node.get_namespace()
    planner = CruisePlannerNode(context=node.context, namespace=ns, parameter_overrides=[
        Parameter('use_sim_time', value=True), Parameter('setpoint_period_s', value=0.1)])
    spinner = Spinner(node.context, planner)
    driver = Driver(node.context, ns)
    try:
        assert driver.wait_ready()
        assert wait_until(lambda: planner.inputs.latest()[1] is not None, 20.0), 'no soc from vehicle_sim'
        for _ in range(5):                                           # discovery may drop the first sample
            driver.publish_inputs(speed_mps=V0)
            success, reply = driver.solve()
            if reply.get('error_kind') != 'no_input':
                break
        assert success, reply
        assert reply['soc0'] == pytest.approx(0.5, abs=1e-9)         # the SOC the simulation measured
        assert 0.0 < reply['stamp_s'] <= node.sim_ns * 1e-9          # the planner runs on our /clock
        plan = driver.wait_for_plan(reply['plan_id'])
        engine = plan['engine_power_w']['values']
        assert wait_until(lambda: np.sum(probe.state_array()[:, FIELD['plan_id']] == reply['plan_id']) > 100, 30.0)
        states = probe.state_array()
        following = states[states[:, FIELD['plan_id']] == reply['plan_id']]
        applied = following[1:, FIELD['engine_power_w']]               # (the first row's step may predate it)
        assert np.all(np.isin(applied, engine))                       # every applied power is a plan sample
        assert applied.max() > 10e3 and applied.min() == 0.0          # the pulse and the glide reached the car
    finally:
        driver.close()
        spinner.stop()
        planner.destroy_node()


def test_grade_file_mass_error_and_the_road_grade_preview(sim, tmp_path):
    road_file = tmp_path / 'road.csv'
    road_file.write_text('distance_m,grade_percent\n0,0\n100,4\n2000,4\n2100,0\n')
    node, probe = sim(grade_file=str(road_file), mass_error_percent=5.0, grade_preview_m=500.0,
                      grade_preview_step_m=50.0)
    previews = []
    probe.create_subscription(Float64MultiArray, f'{node.get_namespace()}/road_grade',
                              lambda m: probe._add(previews, (m.layout.dim[0].label, list(m.data))), MEASUREMENT_QOS)
    assert wait_until(lambda: len(previews) > 3 and probe.last_time() > 15.0, 30.0)
    road = GradeProfile.from_csv(str(road_file))
    label, values = previews[-1]
    preview = parse_layout_label(label, values)
    assert preview.step_m == 50.0 and preview.values.size == 11
    # the preview is the road ahead of some recent state of the vehicle
    states = probe.state_array()
    ahead = 50.0 * np.arange(11)
    assert any(np.allclose(values, road.grade_percent(s + ahead)) for s in states[:, FIELD['distance_m']])
    on_hill = states[states[:, FIELD['grade_percent']] == 4.0]
    assert on_hill.size                                               # the 4 % climb is under the car ...
    assert np.all(on_hill[:, FIELD['engine_power_w']] > model.constant_speed_fuel(PARAMS, V0)[0])   # ... and costs
    assert node.plant.true_params.vehicle.mass == pytest.approx(1.05 * PARAMS.vehicle.mass)


def test_parse_setpoints_is_tolerant_and_strict_where_it_matters():
    parsed = parse_setpoints(setpoints([1.0, 2.0], 0.1, 3, stamp_ns=123))
    assert parsed['period_s'] == 0.1 and parsed['plan_id'] == 3 and parsed['stamp_ns'] == 123
    unstamped = to_multiarray(np.ones(3), 0.5, 1, 'W')
    unstamped.layout.dim[0].label = 'time;period_s=0.5;t0_s=0.0;plan_id=1;unit=W'     # a publisher without stamps
    assert parse_setpoints(unstamped)['stamp_ns'] is None
    msg = setpoints([1.0], 0.1, 3)
    msg.layout.dim[0].label += ';extra=ignored'
    assert parse_setpoints(msg)['values'].tolist() == [1.0]
    for label in ('space;period_s=0.1', 'time;plan_id=1', 'time;period_s=0;plan_id=1', 'time;period_s=x',
                  'time;period_s=0.1;unit=kW'):
        m = setpoints([1.0], 0.1, 1)
        m.layout.dim[0].label = label
        with pytest.raises(ValueError):
            parse_setpoints(m)


# --- as a process --------------------------------------------------------------------------------------

@pytest.mark.parametrize('sig', ['SIGINT', 'SIGTERM', 'SIGINT', 'SIGTERM'])
def test_console_script_publishes_and_exits_cleanly(sig):
    import signal
    domain = process_domain_id()
    ns = unique_namespace()
    proc = NodeProcess([script('vehicle_sim'), '--ros-args', '-r', f'__ns:={ns}', '-p', 'real_time_factor:=10.0',
                        '-p', 'initial_speed_mps:=20.0'], ros_env(domain))
    try:
        with ros_context(domain) as ctx:
            node = Node('listener', context=ctx)
            speeds = []
            node.create_subscription(Float64, f'{ns}/vehicle_speed', lambda m: speeds.append(m.data), MEASUREMENT_QOS)
            spinner = Spinner(ctx, node)
            try:
                assert wait_until(lambda: len(speeds) > 3, 30.0), 'no vehicle_speed from the process'
            finally:
                spinner.stop()
                node.destroy_node()
        assert speeds[-1] == pytest.approx(20.0, rel=1e-6)
        rc, _out, err = proc.stop(getattr(signal, sig))
        assert 'Traceback' not in err and rc == 0, err
        assert f'{sig}: exiting' in err, err        # the process's own handler took it (node.run)
    finally:
        proc.kill()


def test_console_script_refuses_bad_start_up_with_one_line(tmp_path):
    bad = tmp_path / 'road.csv'
    bad.write_text('distance_m,grade_percent\n0,1\n10,45\n')
    for args in (['-p', f'grade_file:={bad}'], ['-p', 'initial_soc:=0.95'], ['-p', 'mass_error_percent:=80.0']):
        proc = NodeProcess([script('vehicle_sim'), '--ros-args', *args], ros_env(process_domain_id()))
        try:
            proc.proc.wait(timeout=30.0)                     # it must end by itself
            rc, _out, err = proc.stop()
        finally:
            proc.kill()
        assert rc == 1 and 'Traceback' not in err and 'cannot start' in err, err


@pytest.mark.parametrize('plan', ['none', 'full_throttle'])
def test_lead_braking_to_a_stop_is_met_by_the_safety_filter_without_a_planner(sim, tmp_path, plan):
    """The lead brakes at 6 m/s^2 from 80 km/h to a stop; no planner runs. The car, holding its speed before any
    plan (or told to pull 60 kW by a plan that never changes), is stopped by vehicle_sim's safety filter alone:
    no collision, the gap never below d0."""
    v0, brake_at, decel = 80 / 3.6, 5.0, 6.0
    stop_at = brake_at + v0 / decel
    trace = tmp_path / 'brake.csv'
    trace.write_text('time_s,speed_mps\n' + ''.join(f'{t!r},{max(v0 - decel * max(t - brake_at, 0.0), 0.0)!r}\n'
                                                   for t in (0.0, brake_at, stop_at, 40.0)))
    node, probe = sim(lead_cycle=str(trace), initial_speed_mps=v0)
    gap0 = 5.0 + 2.1 * v0
    if plan == 'full_throttle':
        probe.publish_plan([60e3] * 400, [0.0] * 400, 0.1, 1, stamp_ns=0)
    assert wait_until(lambda: probe.last_time() >= stop_at + 5.0, 60.0)
    states = probe.state_array()
    gap, v = states[:, FIELD['gap_m']], states[:, FIELD['speed_mps']]
    assert gap[0] == pytest.approx(gap0, abs=0.5)
    assert states[-1, FIELD['collisions']] == 0 and node.scene.collisions == 0
    assert node.scene.min_gap_m >= 5.0 and gap.min() >= 5.0          # d0, at every plant step
    assert v[-1] < 2.0 and states[-1, FIELD['lead_speed_mps']] == 0.0      # from 22 m/s to the stop-and-go range
    assert states[-1, FIELD['safety_overrides']] > 0
    if plan == 'full_throttle':
        assert np.any(states[:, FIELD['plan_id']] == 1)
    print(f'lead braking at 6 m/s^2 from 80 km/h, plan {plan}: min gap {node.scene.min_gap_m:.2f} m, '
          f'{node.scene.overrides} of {node.scene.steps} steps overridden, {v[-1]:.2f} m/s at the end')


@pytest.mark.parametrize('max_age_s', [0.0, 0.2])
def test_a_stale_plan_hands_over_to_the_safe_law_behind_a_lead(sim, tmp_path, max_age_s):
    """Behind a steady 80 km/h lead, one plan of two samples asking 40 kW of the engine, then none. With
    ``max_plan_age_s`` 0.2 the car follows it for 0.2 s and then the safe law (the ACC through the filter) drives,
    every step counted as an override; with 0 (the default) it holds the last sample, 40 kW, and only the filter's
    bound stops it closing on the lead."""
    v0 = 80 / 3.6
    trace = tmp_path / 'steady.csv'
    trace.write_text(f'time_s,speed_mps\n0.0,{v0!r}\n1000.0,{v0!r}\n')
    node, probe = sim(lead_cycle=str(trace), initial_speed_mps=v0, max_plan_age_s=max_age_s)
    probe.publish_plan([40e3, 40e3], [0.0, 0.0], 0.1, 7)
    assert wait_until(lambda: node.active is not None and node.active.plan_id == 7, 20.0)
    start = node.active.start_ns * 1e-9
    assert wait_until(lambda: probe.last_time() >= start + 4.0, 60.0)
    states = probe.state_array()
    late = states[:, FIELD['t_s']] >= start + max_age_s + 0.5
    engine = states[late, FIELD['engine_power_w']]
    assert node.scene.collisions == 0 and states[:, FIELD['gap_m']].min() >= 5.0
    if max_age_s > 0:
        # the ACC holds about the lead's speed: its engine power is the cruise's, far below the stale 40 kW
        stale_steps = (states[-1, FIELD['t_s']] - start - max_age_s) / 0.01      # plant steps since it went stale
        assert node.stale_plan_steps >= stale_steps - 20
        assert np.all(engine < 30e3) and abs(states[-1, FIELD['speed_mps']] - v0) < 1.0
        assert states[-1, FIELD['safety_overrides']] >= stale_steps - 20
    else:
        assert node.stale_plan_steps == 0
        assert np.mean(np.abs(engine - 40e3) < 1.0) > 0.5     # the last sample, held (till the filter binds)
