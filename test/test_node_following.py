"""The planner node in traffic, launch-free and in-process: real rclpy, real DDS, real IPOPT, no mocks.

The drive: ``vehicle_sim`` with an HWFET lead (``lead_cycle: hwfet``) on its own ``/clock`` in lockstep (it
stops at every 0.1 s until the plan made from that period's measurement has arrived, so the drive is the same
however loaded the machine is), and the planner on that clock (``use_sim_time``) re-planning every 0.1 s through
the pulse-and-glide follower. The test only publishes the set speed and records what goes over the wire.

The inputs: bad lead and speed-limit values are refused and change nothing; a lead that stops coming is stale
after 3 re-plan periods (no lead, said on /diagnostics).
"""

import math
import threading
import time

import numpy as np
import pytest
from rclpy.parameter import Parameter
from ros_helpers import Driver, DriveRecorder, Spinner, node_starter, ros_context, unique_namespace, wait_until
from std_msgs.msg import Float64, Float64MultiArray

from hev_cruise_planner.ros.lead import LEAD_MAX_AGE_PERIODS, LeadStatus
from hev_cruise_planner.ros.node import CruisePlannerNode
from hev_cruise_planner.ros.vehicle_sim import STATE_FIELDS, VehicleSimNode
from hev_cruise_planner.ros.wire import INPUT_QOS, PLAN_QOS, parse_layout, speed_limit_to_multiarray
from hev_cruise_planner.traffic.cycles import standard_cycle
from hev_cruise_planner.traffic.safety import GapBand

pytestmark = pytest.mark.wall_clock     # real nodes on the wall clock: runs alone (conftest)

KMH = 1 / 3.6
SET_SPEED = 100 * KMH              # above HWFET's top speed (96.4 km/h): the lead sets the pace
REPLAN_PERIOD_S = 0.1              # 10 Hz, the issue's
LEAD_START_S = 60.0                # HWFET from 60 s (19.9 m/s) to 120 s: after its start from rest, which is
DRIVE_S = 60.0                     # below the planner's speed range (the node refuses vehicle_speed <= 1 m/s)
FIELD = {name: i for i, name in enumerate(STATE_FIELDS)}
BAND = GapBand()


class Recorder(DriveRecorder):
    """Publishes the set speed; records plan_info, gap_setpoints, ~/state and /diagnostics."""

    def __init__(self, ctx, ns, set_speed=SET_SPEED):
        super().__init__(ctx, ns, set_speed, plan_depth=5000)
        self.gaps = {}
        self.create_subscription(Float64MultiArray, f'{ns}/gap_setpoints', self._on_gap, self.deep)

    def _on_gap(self, msg):
        layout = parse_layout(msg)
        with self.lock:
            self.gaps[layout['plan_id']] = layout


def drive_behind(cycle: str, start_s: float, v0: float, drive_s: float, set_speed: float = SET_SPEED,
                 **planner_parameters) -> dict:
    """planner + vehicle_sim (lockstep) behind ``cycle`` from ``start_s`` for ``drive_s`` of simulated time."""
    ns = unique_namespace()
    clock = ['--ros-args', '-r', f'/clock:={ns}/clock']      # no other simulation on this machine drives ours
    with ros_context() as ctx:
        planner = CruisePlannerNode(context=ctx, namespace=ns, cli_args=clock, parameter_overrides=[
            Parameter(k, value=v) for k, v in dict(planner_parameters, use_sim_time=True,
                                                     replan_period_s=REPLAN_PERIOD_S).items()])
        rec = Recorder(ctx, ns, set_speed)
        spinners = [Spinner(ctx, planner), Spinner(ctx, rec)]
        sim = None
        try:
            # the planner prepares its free-road closed loop for the set speed before the clock starts
            assert wait_until(lambda: planner.health.closed_loop_target_mps == pytest.approx(set_speed), 120.0)
            sim = VehicleSimNode(context=ctx, namespace=ns, cli_args=clock, parameter_overrides=[
                Parameter(k, value=v) for k, v in {
                    'lead_cycle': cycle, 'lead_cycle_start_s': start_s, 'initial_speed_mps': v0,
                    'real_time_factor': 100.0, 'lockstep': True, 'lockstep_timeout_s': 10.0}.items()])
            spinners.append(Spinner(ctx, sim))
            wall = time.monotonic()
            assert wait_until(lambda: rec.sim_time() >= drive_s, 900.0), f'the drive stopped at {rec.sim_time()} s'
            wall = time.monotonic() - wall
            out = {'scene': sim.scene, 'follower': planner._follow.follower, 'timeouts': sim.lockstep_timeouts,
                   'min_gap': sim.scene.min_gap_m, 'steps': sim.scene.steps, 'overrides': sim.scene.overrides,
                   'wall': wall}
            assert wait_until(lambda: rec.diagnostics and rec.diagnostics[-1]['lead'] == LeadStatus.FRESH, 5.0)
            out['diag'] = rec.diagnostics[-1]
        finally:
            for spinner in reversed(spinners):
                spinner.stop()
            for node in (sim, rec, planner):
                if node is not None:
                    node.destroy_node()
    with rec.lock:
        states, infos, gaps = np.array(rec.states), list(rec.infos), dict(rec.gaps)
    window = states[states[:, FIELD['t_s']] <= drive_s + 1e-9]
    v, gap = window[:, FIELD['speed_mps']], window[:, FIELD['gap_m']]
    time_gap = gap / v
    out.update(window=window, time_gap=time_gap, gaps=gaps,
               share=float(np.mean((time_gap >= BAND.min_time_gap_s) & (time_gap <= BAND.max_time_gap_s))),
               plans=[i for i in infos if i['family'] == 'following' and i['stamp_s'] <= drive_s])
    return out


def check_drive(r: dict, drive_s: float, label: str, modes=('png', 'follow')) -> None:
    """What every drive in traffic must show, and one line of figures; ``modes``: the follower's modes."""
    window, plans, gaps = r['window'], r['plans'], r['gaps']
    # safety: no collision, and the gap never below d0 (the safety filter's bound), at every plant step
    assert window[-1, FIELD['collisions']] == 0 and r['min_gap'] >= BAND.standstill_gap_m, r['min_gap']
    # the time gap in the band [1.2, 3.0] s (the issue: at least 95 % of the time)
    assert r['share'] >= 0.95, (r['share'], np.percentile(r['time_gap'], [0, 5, 50, 95, 100]))
    # re-plans at 10 Hz through the follower, each carrying the gap it predicts
    assert len(plans) >= 0.95 * drive_s / REPLAN_PERIOD_S, (len(plans), r['timeouts'])
    assert all(i['trigger'] == 'timer' and i['lead_gap_m'] is not None for i in plans)
    for info in plans:
        g = gaps[info['plan_id']]
        assert g['unit'] == 'm' and g['stamp_ns'] == info['stamp_ns'] and g['size'] == info['num_samples']
        if info['replanned']:                                   # made now: it starts at the measured gap
            assert g['values'][0] == pytest.approx(info['lead_gap_m'], abs=1e-9)
            assert info['stamp_ns'] == info['measurement_stamp_ns']
        else:                                                   # the rest of a plan made less than a period ago
            assert 0 <= info['measurement_stamp_ns'] - info['stamp_ns'] < REPLAN_PERIOD_S * 1e9
        assert info['predicted_min_gap_m'] == pytest.approx(float(np.min(g['values'])))
    # the plans are the ones vehicle_sim followed: it took each (lockstep) and the plan ids it drove on go up
    followed = window[:, FIELD['plan_id']]
    assert np.all(np.diff(followed) >= 0) and len(np.unique(followed)) >= 0.9 * len(plans)
    # the lead and the follower on /diagnostics
    diag = r['diag']
    assert diag['follower_mode'] in modes and float(diag['lead_age_s']) <= 3 * REPLAN_PERIOD_S
    assert all(i['follower_mode'] in modes for i in plans)

    png = float(np.mean([i['follower_mode'] == 'png' for i in plans]))
    reasons = {}
    for i in plans:
        reasons[i['follow_reason']] = reasons.get(i['follow_reason'], 0) + 1
    p5, p50, p95 = np.percentile(r['time_gap'], [5, 50, 95])
    follower = r['follower']
    nlp_ms = np.asarray(getattr(follower, 'probe_times_s', []) + getattr(follower, 'replan_times_s', [])) * 1e3
    nlp = (f'{nlp_ms.size} NLP plans, p50 {np.median(nlp_ms):.0f} ms, max {nlp_ms.max():.0f} ms' if nlp_ms.size
           else 'no NLP plan')
    print(f'{label} in ROS at 10 Hz: {len(plans)} plans ({png:.1%} pulse and glide; reasons {reasons}), '
          f'{r["timeouts"]} lockstep timeouts; min gap {r["min_gap"]:.2f} m, time gap p5/p50/p95 '
          f'{p5:.2f}/{p50:.2f}/{p95:.2f} s, {r["share"]:.1%} in [1.2, 3.0] s; safety overrides '
          f'{r["overrides"] / r["steps"]:.1%} of {r["steps"]} steps; {nlp}; wall {r["wall"]:.1f} s for {drive_s:g} s')


def test_planner_and_vehicle_sim_follow_an_hwfet_lead_at_10_hz():
    trace = standard_cycle('hwfet')
    v0 = float(np.interp(LEAD_START_S, trace.t_s, trace.speed_mps))
    r = drive_behind('hwfet', LEAD_START_S, v0, DRIVE_S)
    check_drive(r, DRIVE_S, f'HWFET lead {LEAD_START_S:g}-{LEAD_START_S + DRIVE_S:g} s')


def test_fixed_mode_follows_with_the_soc_split(tmp_path):
    """mode fixed: the node's follower is the fixed-mode one (the ACC's speed law, the SOC pulse-and-glide split;
    traffic/fixed_follow.py), every plan the command of one period, and the steps it drove are the ones published.
    Behind a steady 35 km/h lead (set speed 40 km/h), below the fixed-mode break-even (41 km/h), where the split
    pays: the engine pulses and the motor glides. (A set speed near HWFET's would do the same, but the
    fixed-mode closed loop of the free road, which the node prepares for the set speed, takes minutes to build on
    a grade preview at 100 km/h.)"""
    v, drive_s = 35 * KMH, 30.0
    trace = tmp_path / 'steady.csv'
    trace.write_text(f'time_s,speed_mps\n0.0,{v!r}\n1000.0,{v!r}\n')
    r = drive_behind(str(trace), 0.0, v, drive_s, set_speed=40 * KMH, mode='fixed')
    modes = ('soc_pulse', 'soc_glide', 'electric', 'acc')
    check_drive(r, drive_s, 'fixed mode, steady 35 km/h lead', modes)
    follower = r['follower']
    assert type(follower).__name__ == 'FixedPlanningFollower'
    assert all(i['mode'] == 'fixed' and i['plan_kind'] == 'follow' and i['num_samples'] == 2 for i in r['plans'])
    published = {m: sum(i['follower_mode'] == m for i in r['plans']) for m in modes}
    # every step of the follower was published (the plans counted here end at drive_s; the follower drove on a
    # little until the test stopped it)
    assert all(published[m] <= follower.mode_steps[m] for m in modes), (published, follower.mode_steps)
    assert sum(published.values()) >= 0.95 * sum(follower.mode_steps.values()) - 10, (published, follower.mode_steps)
    print(f'fixed-mode follower steps {follower.mode_steps}, published {published}')
    assert published['soc_glide'] > 0 and published['soc_pulse'] > 0, published   # the split pulses and glides


def test_pulse_and_glide_behind_a_steady_lead_publishes_the_plans_gap(tmp_path):
    """A steady 80 km/h lead, every orbit allowed (follow_min_cycle_saving_percent 0, as test_traffic_pg's steady
    lead): the follower pulses and glides, and each such plan carries the gap it predicts over its horizon."""
    v, drive_s = 80 * KMH, 30.0
    trace = tmp_path / 'steady.csv'
    trace.write_text(f'time_s,speed_mps\n0.0,{v!r}\n1000.0,{v!r}\n')
    r = drive_behind(str(trace), 0.0, v, drive_s, follow_min_cycle_saving_percent=0.0)
    check_drive(r, drive_s, 'steady 80 km/h lead')
    png = [i for i in r['plans'] if i['follower_mode'] == 'png']
    fresh = sum(i['replanned'] for i in png)
    print(f'{fresh} of {len(png)} pulse-and-glide plans made at their step, the others the rest of the plan of the '
          'step before (a measurement stamped less than a period after that plan\'s)')
    # pulse and glide once a probe is on time (the first, cold, may take longer than the 0.1 s period: late)
    assert len(png) >= 0.25 * len(r['plans']), len(png)
    for info in png:
        g = r['gaps'][info['plan_id']]['values']
        assert info['plan_kind'] == 'pulse_glide' and g.size > 100          # a horizon of tens of seconds
        assert np.all(g > BAND.standstill_gap_m + BAND.min_time_gap_s * v * 0.8)


class TrafficDriver(Driver):
    """The Driver with the closed-loop and traffic inputs."""

    def __init__(self, ctx, ns):
        super().__init__(ctx, ns)
        self.pubs = {name: self.create_publisher(kind, f'{ns}/{name}', INPUT_QOS) for name, kind in (
            ('vehicle_speed', Float64), ('lead_gap', Float64), ('lead_speed', Float64),
            ('speed_limit', Float64MultiArray))}

    def wait_ready(self, timeout_s: float = 20.0) -> bool:
        return super().wait_ready(timeout_s) and wait_until(
            lambda: all(p.get_subscription_count() > 0 for p in self.pubs.values()), timeout_s)

    def send(self, name, value):
        self.pubs[name].publish(value if isinstance(value, Float64MultiArray) else Float64(data=float(value)))


def test_bad_lead_and_speed_limit_are_refused_and_a_silent_lead_goes_stale():
    with node_starter(CruisePlannerNode, TrafficDriver, 'planner not discovered') as start:
        node, driver = start({'replan_period_s': 100.0})        # re-planning on, no tick during the test
        traffic = node.traffic
        driver.send('vehicle_speed', 20.0)
        driver.send('lead_gap', 40.0)
        driver.send('lead_speed', 19.0)
        driver.send('speed_limit', speed_limit_to_multiarray([25.0, 22.0], 100.0))
        assert wait_until(lambda: traffic.taken == 3, 10.0)
        lead, status, _ = traffic.lead(node._now_ns(), node.lead_max_age_s)
        assert status == LeadStatus.FRESH and (lead.gap_m, lead.speed_mps) == (40.0, 19.0)
        limit = traffic.fresh_speed_limit(0.0)
        origin = node.inputs.measured()[1]
        assert limit.at(origin + 50.0) == 25.0 and limit.at(origin + 150.0) == 22.0

        # refused, nothing changes: a gap that is not > 0, a negative or NaN speed, a limit with a bad unit or value
        for name, value in (('lead_gap', 0.0), ('lead_gap', math.nan), ('lead_gap', -3.0), ('lead_speed', -1.0),
                            ('lead_speed', math.inf)):
            driver.send(name, value)
        bad_unit = speed_limit_to_multiarray([25.0], 10.0)
        bad_unit.layout.dim[0].label = bad_unit.layout.dim[0].label.replace('unit=m/s', 'unit=percent')
        for msg in (bad_unit, speed_limit_to_multiarray([25.0, -1.0], 10.0),
                    speed_limit_to_multiarray([math.nan], 10.0)):
            driver.send('speed_limit', msg)
        driver.send('vehicle_speed', 20.0)                   # a good message after the bad ones: all were taken
        assert wait_until(lambda: node.inputs.taken >= 2, 10.0)
        time.sleep(0.3)
        assert traffic.taken == 3 and (traffic.gap_m, traffic.speed_mps) == (40.0, 19.0)
        assert traffic.fresh_speed_limit(0.0) is limit

        # a lead that stops coming: no lead after LEAD_MAX_AGE_PERIODS re-plan periods
        assert node.lead_max_age_s == LEAD_MAX_AGE_PERIODS * 100.0
        assert all(r.successful for r in driver.set_parameters(replan_period_s=0.1))
        assert wait_until(lambda: node.config.replan_period_s == 0.1, 30.0)
        assert wait_until(lambda: traffic.lead(node._now_ns(), node.lead_max_age_s)[1] == LeadStatus.STALE, 5.0)
        node.publish_diagnostics()
        assert node.health.lead_status == LeadStatus.STALE and 'no lead' in node.health.lead_text
        assert all(r.successful for r in driver.set_parameters(replan_period_s=0.0))
        assert wait_until(lambda: node.config.replan_period_s == 0.0, 30.0)
        assert traffic.lead(node._now_ns(), node.lead_max_age_s)[1] == LeadStatus.UNUSED


def test_absent_lead_is_free_road():
    with ros_context() as ctx:
        node = CruisePlannerNode(context=ctx, namespace=unique_namespace(),
                                 parameter_overrides=[Parameter('replan_period_s', value=100.0)])
        try:
            lead, status, text = node.traffic.lead(node._now_ns(), node.lead_max_age_s)
            assert lead is None and status == LeadStatus.ABSENT and 'lead_gap and lead_speed never received' in text
        finally:
            node.destroy_node()


def test_re_plans_follow_the_lead_while_it_is_there_and_the_free_road_after():
    """Wall clock, re-plans every 0.2 s; a feeder publishes the set speed, SOC and measured speed every 50 ms, and
    the lead while ``with_lead`` is set. With the lead the plans are the follower's (with gap_setpoints); once it is
    stale they are the free road's closed loop again, started afresh."""
    with node_starter(CruisePlannerNode, TrafficDriver, 'planner not discovered') as start:
        node, driver = start({'replan_period_s': 0.2})
        gaps = []
        driver.create_subscription(Float64MultiArray, f'{node.get_namespace()}/gap_setpoints',
                                   lambda m: gaps.append(parse_layout(m)), PLAN_QOS)
        with_lead, stop = threading.Event(), threading.Event()
        with_lead.set()

        def feed():
            while not stop.wait(0.05):
                driver.publish_inputs(60 * KMH, 0.5)
                driver.send('vehicle_speed', 55 * KMH)
                if with_lead.is_set():
                    driver.send('lead_gap', 45.0)
                    driver.send('lead_speed', 55 * KMH)
        feeder = threading.Thread(target=feed, daemon=True)
        feeder.start()
        try:
            assert wait_until(lambda: sum(i['family'] == 'following' for i in list(driver.infos)) >= 3, 120.0)
            generation = node.inputs.generation
            with_lead.clear()
            n = len(driver.infos)
            assert wait_until(lambda: any(i['family'] == 'closed_loop' for i in list(driver.infos)[n:]), 120.0)
        finally:
            stop.set()
            feeder.join(5.0)
        infos = list(driver.infos)
        following = [i for i in infos if i['family'] == 'following']
        assert all(i['lead_gap_m'] == 45.0 and i['lead_speed_mps'] == pytest.approx(55 * KMH) for i in following)
        ids = {g['plan_id'] for g in gaps}
        assert all(i['plan_id'] in ids for i in following)                   # each with its gap_setpoints
        free = [i for i in infos[n:] if i['family'] == 'closed_loop']
        assert free and all(i['plan_id'] not in ids for i in free)           # no gap without a lead
        assert node.inputs.generation > generation                           # the free road started afresh
        assert node.health.lead_status == LeadStatus.STALE and node.health.follower_mode == ''


def test_a_speed_limit_without_a_lead_caps_the_follower_and_publishes_no_gap():
    with node_starter(CruisePlannerNode, TrafficDriver, 'planner not discovered') as start:
        node, driver = start({'replan_period_s': 0.2})
        gaps = []
        driver.create_subscription(Float64MultiArray, f'{node.get_namespace()}/gap_setpoints',
                                   lambda m: gaps.append(parse_layout(m)), PLAN_QOS)
        stop = threading.Event()

        def feed():
            while not stop.wait(0.05):
                driver.publish_inputs(60 * KMH, 0.5)
                driver.send('vehicle_speed', 52 * KMH)
                driver.send('speed_limit', speed_limit_to_multiarray([50 * KMH], 100.0))
        feeder = threading.Thread(target=feed, daemon=True)
        feeder.start()
        try:
            assert wait_until(lambda: sum(i['family'] == 'following' for i in list(driver.infos)) >= 3, 120.0)
        finally:
            stop.set()
            feeder.join(5.0)
        following = [i for i in list(driver.infos) if i['family'] == 'following']
        for info in following:
            assert info['lead_gap_m'] is None and info['speed_limit_source'] == 'speed_limit'
            assert info['speed_cap_mps'] == pytest.approx(50 * KMH)          # the limit, below the set speed
            assert 'gap_m' not in info['topics']
        assert not gaps and node.health.lead_status == LeadStatus.ABSENT
        plan = driver.wait_for_plan(following[-1]['plan_id'])
        assert plan['speed_mps']['values'][0] == pytest.approx(52 * KMH, abs=1e-9)
