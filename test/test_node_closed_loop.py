"""The planner node's closed loop, in-process: vehicle_speed and road_grade inputs, the re-plan timer, ~/solve
in re-plan mode, bad closed-loop input, skipped ticks. Real rclpy, real DDS, real IPOPT (no plant here: the
test publishes the measurements; test_closed_loop_ros.py drives vehicle_sim)."""

import math
import os
import threading
import time

import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from ros_helpers import Driver, node_starter, wait_until
from std_msgs.msg import Float64, Float64MultiArray, MultiArrayDimension

from hev_cruise_planner.planning.receding import HorizonPlanner
from hev_cruise_planner.ros.node import CruisePlannerNode
from hev_cruise_planner.ros.parameters import build_horizon_planner, replan_budget_s
from hev_cruise_planner.ros.wire import INPUT_QOS
from hev_cruise_planner.vehicle.loader import load_params
from hev_cruise_planner.vehicle.road import layout_label

pytestmark = pytest.mark.wall_clock     # real nodes on the wall clock: runs alone (conftest)

KMH = 1 / 3.6
PARAMS = load_params()


class ClosedLoopDriver(Driver):
    """The Driver with the closed-loop inputs: the measured speed and the grade preview."""

    def __init__(self, ctx, ns):
        super().__init__(ctx, ns)
        self.vehicle_speed_pub = self.create_publisher(Float64, f'{ns}/vehicle_speed', INPUT_QOS)
        self.grade_pub = self.create_publisher(Float64MultiArray, f'{ns}/road_grade', INPUT_QOS)

    def wait_ready(self, timeout_s: float = 20.0) -> bool:
        return super().wait_ready(timeout_s) and wait_until(
            lambda: self.vehicle_speed_pub.get_subscription_count() > 0
            and self.grade_pub.get_subscription_count() > 0, timeout_s)

    def grade(self, values, step_m=10.0, label=None, size=None):
        msg = Float64MultiArray()
        values = [float(x) for x in values]
        msg.layout.dim = [MultiArrayDimension(label=label or layout_label(step_m), stride=len(values),
                                              size=len(values) if size is None else size)]
        msg.data = values
        self.grade_pub.publish(msg)


class Feeder:
    """Publishes target, SOC and measured speed every 50 ms of wall time (as a vehicle would) until stopped."""

    def __init__(self, driver, target_mps, soc, speed_mps):
        self.driver, self.values = driver, [target_mps, soc, speed_mps]
        self.stop_event = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        while not self.stop_event.wait(0.05):
            target, soc, speed = self.values
            self.driver.publish_inputs(target, soc)
            if speed is not None:                     # None: the measured speed stops coming
                self.driver.vehicle_speed_pub.publish(Float64(data=float(speed)))

    def stop(self):
        self.stop_event.set()
        self.thread.join(5.0)


def solve_when_free(driver, timeout_s=120.0):
    """~/solve, again while it answers busy (the node builds its closed-loop NLPs for a new target in the
    worker, a few seconds, and the re-plan timer may be solving)."""
    deadline = time.monotonic() + timeout_s
    while True:
        success, reply = driver.solve(timeout_s)
        if reply.get('error_kind') != 'busy' or time.monotonic() > deadline:
            return success, reply
        time.sleep(0.05)


@pytest.fixture
def start():
    """start(horizon_factory=None, **parameters) -> (node, driver): a planner on a SingleThreadedExecutor."""
    with node_starter(CruisePlannerNode, ClosedLoopDriver, 'planner not discovered') as start_node:
        def make(horizon_factory=None, **parameters):
            return start_node(parameters, horizon_factory=horizon_factory)
        make.spinner = start_node.spinner
        yield make


def test_the_timer_re_plans_from_the_measured_speed_without_requests(start):
    node, driver = start(replan_period_s=0.5)
    feeder = Feeder(driver, 60 * KMH, 0.5, 55 * KMH)
    try:
        assert wait_until(lambda: len(driver.infos) >= 4, 60.0), 'no re-plans'
    finally:
        feeder.stop()
    infos = list(driver.infos)
    assert all(i['family'] == 'closed_loop' and i['trigger'] == 'timer' for i in infos)
    assert node.health.requests == 0 and node.health.replans >= 4
    stamps = [i['stamp_ns'] for i in infos]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)
    last = driver.wait_for_plan(infos[-1]['plan_id'])
    # the plan starts at the measured state: its first speed sample is the measured speed, its first SOC
    # sample the measured SOC, and it is stamped with the measurement's arrival
    assert last['speed_mps']['values'][0] == pytest.approx(55 * KMH, abs=1e-6)
    assert last['soc']['values'][0] == pytest.approx(0.5, abs=1e-6)
    assert last['speed_mps']['stamp_ns'] == last['info']['stamp_ns'] > 0
    assert last['info']['measured_speed_mps'] == pytest.approx(55 * KMH)
    # a pulse-and-glide plan around the target
    assert last['engine_power_w']['values'].max() > 10e3 and last['engine_power_w']['values'].min() == 0.0
    assert last['speed_mps']['values'].max() > 60 * KMH > last['speed_mps']['values'].min()
    values = {}
    node.publish_diagnostics()
    from hev_cruise_planner.ros.diagnostics import to_status
    for kv in to_status(node.health, 'x', 5.0).values:
        values[kv.key] = kv.value
    assert values['replan_period_s'] == '0.5' and int(values['replans']) >= 4
    assert values['closed_loop_target_mps'] == f'{60 * KMH:.3f}' and values['grade_source'] == 'road_grade_percent'
    assert float(values['last_replan_stamp_s']) == pytest.approx(infos[-1]['stamp_s'], abs=1.0)


def _thread_cpu_s(native_id: int) -> float:
    """CPU time (user + system, s) that a thread of this process has used so far (Linux /proc)."""
    with open(f'/proc/self/task/{native_id}/stat') as stat:
        fields = stat.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def test_the_executor_thread_sleeps_while_the_worker_builds_the_closed_loop(start):
    # the executor thread awaits the worker's job (here the closed-loop NLPs for a new target, 1-2 s): it must
    # not spin meanwhile (rclpy resumes an awaiting coroutine at every turn of its loop and does not block while
    # one is pending; awaiting the future itself spent a whole core there and took the GIL from the worker)
    node, driver = start(replan_period_s=100.0)
    thread = start.spinner(node).thread.native_id
    cpu, wall = _thread_cpu_s(thread), time.monotonic()
    feeder = Feeder(driver, 60 * KMH, 0.5, 58 * KMH)
    try:
        assert wait_until(lambda: node.health.closed_loop_target_mps is not None, 60.0), 'no preparation'
    finally:
        feeder.stop()
    cpu, wall = _thread_cpu_s(thread) - cpu, time.monotonic() - wall
    assert wall > 0.5 and cpu < 0.3 * wall, (cpu, wall)


def test_replan_period_switches_between_the_periodic_and_the_closed_loop_plan(start):
    node, driver = start()
    feeder = Feeder(driver, 60 * KMH, 0.5, 58 * KMH)
    try:
        assert wait_until(lambda: node.inputs.measured()[0] == 58 * KMH, 10.0)
        success, reply = driver.solve()
        assert success and reply['family'] == 'periodic'
        (result,) = driver.set_parameters(replan_period_s=1.0)
        assert result.successful
        assert wait_until(lambda: node.health.replans >= 2, 60.0)
        success, reply = solve_when_free(driver)      # ~/solve still works: a closed-loop plan at once
        assert success and reply['family'] == 'closed_loop' and reply['trigger'] == 'service', (
            reply.get('error_kind'), reply.get('error'))
        assert reply['measured_speed_mps'] == pytest.approx(58 * KMH)
        (result,) = driver.set_parameters(replan_period_s=0.0)
        assert result.successful
        replans = node.health.replans
        wait_until(lambda: False, 1.0)
        assert node.health.replans <= replans + 1           # (one that was running may still publish)
        success, reply = driver.solve()
        assert success and reply['family'] == 'periodic'
    finally:
        feeder.stop()


def test_fixed_mode_closed_loop_plans_from_the_measured_speed(start):
    node, driver = start(mode='fixed', replan_period_s=100.0)
    feeder = Feeder(driver, 30 * KMH, 0.5, 28 * KMH)
    try:
        assert wait_until(lambda: node.inputs.measured()[0] == 28 * KMH, 10.0)
        success, reply = solve_when_free(driver)
        assert success and reply['family'] == 'closed_loop' and reply['mode'] == 'fixed', reply.get('error')
        plan = driver.wait_for_plan(reply['plan_id'])
    finally:
        feeder.stop()
    speed = plan['speed_mps']['values']
    assert speed[0] == pytest.approx(28 * KMH, abs=1e-6)
    assert speed[-1] == pytest.approx(30 * KMH, abs=0.05)                # driven to the target, then held


def test_bad_closed_loop_inputs_are_refused_and_change_nothing(start):
    node, driver = start(replan_period_s=100.0, road_grade_percent=-1.0)
    driver.publish_inputs(60 * KMH, 0.5)
    assert wait_until(lambda: node.inputs.latest() == (60 * KMH, 0.5), 10.0)
    success, reply = solve_when_free(driver)
    assert not success and reply['error_kind'] == 'no_input' and 'vehicle_speed' in reply['error']
    feeder = Feeder(driver, 60 * KMH, 0.5, 50 * KMH)
    assert wait_until(lambda: node.inputs.measured()[0] == 50 * KMH, 10.0)
    feeder.stop()
    wait_until(lambda: False, 0.3)
    try:
        taken = node.inputs.taken
        for bad in (math.nan, math.inf, -3.0, 0.0, 500.0):
            driver.vehicle_speed_pub.publish(Float64(data=bad))
        for values, kwargs in (([1.0, math.nan], {}), ([1.0, 45.0], {}), ([1.0], {}), ([1.0, 2.0], {'size': 3}),
                               ([1.0, 2.0], {'label': 'time;period_s=0.1'}),
                               ([1.0, 2.0], {'label': 'distance;step_m=10;unit=degrees'}),
                               ([1.0, 2.0], {'label': 'distance;step_m=-5'})):
            driver.grade(values, **kwargs)
        wait_until(lambda: False, 1.0)
        assert node.inputs.measured()[0] == 50 * KMH and node.inputs.grade is None and node.inputs.taken == taken
        assert node.context.ok()
        feeder = Feeder(driver, 60 * KMH, 0.5, 50 * KMH)
        # no preview yet: the constant grade parameter
        success, reply = solve_when_free(driver)
        assert success and reply['grade_source'] == 'road_grade_percent', (reply.get('error_kind'), reply.get('error'))
        # a preview of a 4 % climb wins over the parameter while it is fresh ...
        driver.grade([4.0] * 300, step_m=10.0)
        assert wait_until(lambda: node.inputs.grade is not None, 10.0)
        success, climb = solve_when_free(driver)
        assert success and climb['grade_source'] == 'road_grade', (climb.get('error_kind'), climb.get('error'))
        # ... and costs more fuel than the -1 % of the parameter
        assert climb['hold_corrected_fuel_l_per_100km'] > reply['hold_corrected_fuel_l_per_100km'] + 1.0
        # once older than max_input_age_s the parameter is used again
        (result,) = driver.set_parameters(max_input_age_s=0.5)
        assert result.successful
        wait_until(lambda: False, 1.0)
        success, reply = solve_when_free(driver)
        assert success and reply['grade_source'] == 'road_grade_percent', (reply.get('error_kind'), reply.get('error'))
        # a measured speed that stops coming goes stale like the other inputs
        feeder.values[2] = None
        wait_until(lambda: False, 1.0)
        success, reply = solve_when_free(driver)
        assert not success and reply['error_kind'] == 'stale_input' and 'vehicle_speed' in reply['error'], reply
    finally:
        feeder.stop()


def test_a_closed_loop_that_loses_its_measured_speed_stops_says_error_and_recovers(start):
    """Issue 29: vehicle_speed stops (the plant or its sensor died) while target_speed and soc keep coming.
    Within three re-plan periods (node clock) of the last measured speed no plan is published any more, the
    last plan is re-announced on ~/plan_info as stale, /diagnostics says ERROR; when the measured speed
    returns the closed loop re-plans by itself. max_input_age_s (10 s here) plays no part."""
    period = 0.5
    node, driver = start(replan_period_s=period, max_input_age_s=10.0)
    statuses = []
    name = f'hev_cruise_planner: {node.get_fully_qualified_name()}'
    driver.create_subscription(DiagnosticArray, '/diagnostics',
                               lambda m: statuses.extend(st for st in m.status if st.name == name), 10)
    feeder = Feeder(driver, 60 * KMH, 0.5, 55 * KMH)
    try:
        assert wait_until(lambda: node.health.replans >= 3, 90.0), 'no re-plans'
        feeder.values[2] = None                           # the measured speed stops coming
        wait_until(lambda: False, 3 * period + 1.5)       # three periods, and a re-plan that was running
        replans, infos = node.health.replans, len(driver.infos)
        wait_until(lambda: False, 3.0)
        assert node.health.replans == replans, 'plans published from a measured speed that stopped coming'
        assert wait_until(lambda: statuses and statuses[-1].level == DiagnosticStatus.ERROR, 5.0), (
            statuses[-1] if statuses else None)
        assert 'vehicle_speed' in statuses[-1].message
        stale = [i for i in driver.infos[infos - 1:] if i.get('stale')]
        assert stale and stale[-1]['plan_id'] == driver.infos[-1]['plan_id'] == node._plan_id, driver.infos[-2:]
        assert 'vehicle_speed' in stale[-1]['stale_reason']
        feeder.values[2] = 55 * KMH                       # the measurement returns
        assert wait_until(lambda: node.health.replans > replans, 60.0), 'the closed loop did not recover'
        assert wait_until(lambda: statuses[-1].level == DiagnosticStatus.OK, 10.0), statuses[-1]
        assert not driver.infos[-1].get('stale')
    finally:
        feeder.stop()


class GatedHorizonPlanner(HorizonPlanner):
    """A real HorizonPlanner whose plans wait until the test opens the gate."""

    gate = threading.Event()
    calls = 0

    def plan(self, *args, **kwargs):
        type(self).calls += 1
        assert self.gate.wait(60.0), 'gate never opened'
        return super().plan(*args, **kwargs)


def gated_factory(cfg):
    real = build_horizon_planner(cfg)
    return GatedHorizonPlanner(real.params, cfg['mode'], float(cfg['replan_horizon_s']),
                               nodes_per_phase=int(cfg['replan_nodes_per_phase']), max_wall_time_s=replan_budget_s(cfg))


def test_a_tick_during_a_solve_is_skipped_and_counted_not_queued(start):
    GatedHorizonPlanner.gate.clear()
    GatedHorizonPlanner.calls = 0
    node, driver = start(horizon_factory=gated_factory, replan_period_s=0.2)
    feeder = Feeder(driver, 60 * KMH, 0.5, 60 * KMH)
    try:
        assert wait_until(lambda: GatedHorizonPlanner.calls == 1, 60.0)
        wait_until(lambda: False, 3.0)
        assert GatedHorizonPlanner.calls == 1 and node.solving
        skipped = node.health.replan_ticks_skipped
        assert skipped >= 8                                            # 3 s at 0.2 s, on a loaded machine
        # inputs are still taken and a request is refused as busy meanwhile
        success, reply = driver.solve()
        assert not success and reply['error_kind'] == 'busy'
        # opened: the skipped ticks are not run now; plans follow at the timer's rate
        calls = GatedHorizonPlanner.calls
        GatedHorizonPlanner.gate.set()
        time.sleep(1.0)
        assert GatedHorizonPlanner.calls - calls <= 1.0 / 0.2 + 2 < skipped + 1
        assert wait_until(lambda: node.health.replans >= 3, 30.0)
    finally:
        GatedHorizonPlanner.gate.set()
        feeder.stop()
