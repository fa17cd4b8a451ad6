"""Closed-loop cruising in ROS: the planner re-plans on its own while vehicle_sim drives (real DDS, real IPOPT).

The two console scripts run as processes, as on a vehicle: ``planner`` with ``replan_period_s:=1.0`` and
``use_sim_time:=true``, ``vehicle_sim`` as the clock at REAL_TIME_FACTOR x real time. The test process
only publishes the target speed (as a driver's set speed, every 0.2 s of wall time) and records what goes
over the wire: every plan, vehicle_sim's ``~/state`` (every sample), and ``/diagnostics``. Nobody calls
``~/solve``. The outcome is checked against the core: the baseline cruise control (drive.drive with
sim.baseline.BaselineCruiseController, no ROS) from the state the vehicle was in when the first plan started.

REAL_TIME_FACTOR: 2 on this 2-core machine (shared with other work). With the planner, vehicle_sim and this
process running, a re-plan took 0.07-0.09 s median and up to 0.6-0.9 s of wall time, against a budget of
0.8 s; at 2x a 1 s re-plan period is 0.5 s of wall time, so a slow re-plan costs a skipped tick (counted in
/diagnostics), not a stalled loop. At 3x 9-13 of 90 ticks were skipped on the loaded machine (more than the
20 % the test allows in two of four runs); 2x is the factor the machine keeps up with.
"""

import math

import numpy as np
import pytest
from ros_helpers import (
    DriveRecorder,
    NodeProcess,
    Spinner,
    process_domain_id,
    ros_context,
    ros_env,
    script,
    unique_namespace,
    wait_until,
)
from std_msgs.msg import Float64MultiArray

from hev_cruise_planner.planning.plan import ENGINE_ON_THRESHOLD_W
from hev_cruise_planner.ros.vehicle_sim import STATE_FIELDS
from hev_cruise_planner.ros.wire import parse_layout
from hev_cruise_planner.sim.baseline import BaselineCruiseController
from hev_cruise_planner.sim.drive import drive
from hev_cruise_planner.vehicle.equivalence import kinetic_fuel_equivalent_l, soc_fuel_equivalent_l
from hev_cruise_planner.vehicle.loader import load_params

pytestmark = pytest.mark.wall_clock     # real nodes on the wall clock: runs alone (conftest)

PARAMS = load_params()
TARGET = 60 / 3.6
REPLAN_PERIOD_S = 1.0
REAL_TIME_FACTOR = 2.0
DRIVE_S = 90.0                      # simulated seconds from the first plan's start (60 s or more asked)
FIELD = {name: i for i, name in enumerate(STATE_FIELDS)}
# A join is where the vehicle goes from one plan to the next. The engine and motor powers of both plans
# there must agree within JOIN_TOLERANCE_W, unless one of the plans starts or stops the engine within a
# sample of it (a scheduled switch, where a jump is the plan). Why 500 W: on the pulse the engine power
# changes by at most ~0.4 kW/s (17 -> 18.3 kW over 5 s in the core drive), so the 0.1 s sample grid alone
# differs by up to ~40 W; a re-plan from the measured state moved the first power by at most 20 W in the
# core drive (the plant follows the model exactly); an actual jump - the engine switched at another time,
# or the pulse re-planned at another power - is at least the pulse's power floor, about 8.5 kW.
JOIN_TOLERANCE_W = 500.0


class Recorder(DriveRecorder):
    """Publishes the target speed; records plans, plan_info, ~/state and /diagnostics (spun by a Spinner)."""

    def __init__(self, ctx, ns):
        super().__init__(ctx, ns, TARGET, plan_depth=1000)
        self.engine, self.motor, self.speed = [], [], []
        for topic, where in (('engine_power_setpoints', self.engine), ('motor_power_setpoints', self.motor),
                             ('speed_setpoints', self.speed)):
            self.create_subscription(Float64MultiArray, f'{ns}/{topic}',
                                     lambda m, where=where: self._add(where, parse_layout(m)), self.deep)


def by_plan_id(messages) -> dict:
    return {m['plan_id']: m for m in messages}


def value_at(plan: dict, t_s: float) -> float:
    """A plan's sample in force at node time t_s (sample and hold, as vehicle_sim follows it)."""
    k = int(math.floor((t_s - plan['stamp_ns'] * 1e-9) / plan['period_s'] + 1e-9))
    return float(plan['values'][min(max(k, 0), plan['size'] - 1)])


def switches_between(plan: dict, t0_s: float, t1_s: float) -> bool:
    """Whether the plan switches its engine on or off between node times t0_s and t1_s."""
    on = plan['values'] > ENGINE_ON_THRESHOLD_W
    t = plan['stamp_ns'] * 1e-9 + plan['period_s'] * np.arange(plan['size'])
    change = t[1:][on[1:] != on[:-1]]
    return bool(np.any((change >= t0_s) & (change <= t1_s)))


@pytest.mark.parametrize('mode', ['free'])
def test_planner_and_vehicle_sim_cruise_in_closed_loop(mode):
    domain = process_domain_id()
    ns = unique_namespace()
    env = ros_env(domain)
    # /clock is a global name: remapped into the namespace, so that no other simulation on this machine
    # (another test in the same domain) can drive this planner's clock
    clock = ['-r', f'/clock:={ns}/clock']
    planner = NodeProcess([script('planner'), '--ros-args', '-r', f'__ns:={ns}', *clock, '-p', 'use_sim_time:=true',
                           '-p', f'replan_period_s:={REPLAN_PERIOD_S}', '-p', f'mode:={mode}'], env)
    sim = None
    try:
        with ros_context(domain) as ctx:
            rec = Recorder(ctx, ns)
            spinner = Spinner(ctx, rec)
            try:
                # the planner builds its closed-loop NLPs for the target before the clock starts
                assert wait_until(lambda: (rec.last(rec.diagnostics) or {}).get('closed_loop_target_mps')
                                  == f'{TARGET:.3f}', 60.0), 'the planner did not prepare for the target'
                sim = NodeProcess([script('vehicle_sim'), '--ros-args', '-r', f'__ns:={ns}', *clock,
                                   '-p', f'real_time_factor:={REAL_TIME_FACTOR}',
                                   '-p', f'initial_speed_mps:={TARGET}'], env)
                # the drive starts with the first plan stamped after the recorder has matched vehicle_sim's
                # ~/state (discovery of a new process takes a moment; until then the state is not recorded)
                assert wait_until(lambda: rec.states and any(i['stamp_s'] > rec.states[0][FIELD['t_s']] + 0.1
                                                             for i in rec.infos), 60.0), 'no plan from the planner'
                start_s = next(i['stamp_s'] for i in rec.infos if i['stamp_s'] > rec.states[0][FIELD['t_s']] + 0.1)
                assert wait_until(lambda: rec.sim_time() >= start_s + DRIVE_S + 1.0,
                                  1.5 * DRIVE_S / REAL_TIME_FACTOR + 30.0), 'the drive did not reach its end'
                diag_end = rec.last(rec.diagnostics)
            finally:
                spinner.stop()
                rec.destroy_node()
        rc, _out, err = sim.stop()
        assert rc == 0 and 'Traceback' not in err, err
        rc, _out, err = planner.stop()
        assert rc == 0 and 'Traceback' not in err, err
    finally:
        planner.kill()
        if sim is not None:
            sim.kill()

    with rec.lock:
        infos, states = list(rec.infos), np.array(rec.states)
        engine, motor, speed = by_plan_id(rec.engine), by_plan_id(rec.motor), by_plan_id(rec.speed)
    end_s = start_s + DRIVE_S
    plans = [i for i in infos if start_s <= i['stamp_s'] <= end_s]

    # the planner re-planned on its own: one plan per period, no request
    assert all(i['family'] == 'closed_loop' and i['trigger'] == 'timer' for i in infos)
    assert diag_end['requests'] == '0'
    skipped = int(diag_end['replan_ticks_skipped'])
    assert 0.8 * DRIVE_S / REPLAN_PERIOD_S <= len(plans) <= DRIVE_S / REPLAN_PERIOD_S + 1, (len(plans), skipped)

    # each plan starts at the measured state, stamped at the measurement
    for info in plans:
        sp = speed[info['plan_id']]
        assert sp['stamp_ns'] == info['stamp_ns']
        assert sp['values'][0] == pytest.approx(info['measured_speed_mps'], abs=1e-6)
    # ... which is the vehicle's: vehicle_sim's state at that time (published every 0.1 s of its time)
    t = states[:, FIELD['t_s']]
    for info in plans[::10]:
        v_state = np.interp(info['stamp_s'], t, states[:, FIELD['speed_mps']])
        assert info['measured_speed_mps'] == pytest.approx(v_state, abs=0.05)

    # no jump in the commanded powers where one plan joins the next: at the new plan's start (its stamp),
    # and where the vehicle actually changed plans (later: the solve takes time), from vehicle_sim's ~/state
    ids = states[:, FIELD['plan_id']]
    checked, jumps = 0, []
    for old, new in zip(plans, plans[1:]):
        a, b = old['plan_id'], new['plan_id']
        rows = np.flatnonzero(ids == b)
        if rows.size == 0 or ids[rows[0] - 1] != a:
            continue                          # the vehicle never followed b right after a
        t_vehicle = t[rows[0]] - 0.01         # the row's powers were applied over the step before it
        for t_join in (new['stamp_s'], t_vehicle):
            if switches_between(engine[a], new['stamp_s'] - 0.15, t_join + 0.15) or \
                    switches_between(engine[b], new['stamp_s'] - 0.15, t_join + 0.15):
                continue                      # a scheduled engine start or stop at the join
            for key, seq in (('engine', engine), ('motor', motor)):
                jumps.append(value_at(seq[b], t_join) - value_at(seq[a], t_join))
                assert abs(jumps[-1]) <= JOIN_TOLERANCE_W, (key, a, b, t_join, jumps[-1])
            checked += 1
    assert checked >= 1.5 * (len(plans) - 1)

    # the outcome over the drive, from the first plan's start to its end
    window = states[(t >= start_s - 1e-9) & (t <= end_s + 1e-9)]
    largest_jump = max(abs(j) for j in jumps)
    first, last = window[0], window[-1]
    duration = last[FIELD['t_s']] - first[FIELD['t_s']]
    gaps = np.diff(window[:, FIELD['t_s']])
    assert duration >= DRIVE_S - 0.2, (first[FIELD['t_s']], last[FIELD['t_s']], start_s, end_s, gaps.max(),
                                       window[1:][gaps > 0.15, FIELD['t_s']][:10])
    distance = last[FIELD['distance_m']] - first[FIELD['distance_m']]
    half = first[FIELD['t_s']] + 0.5 * duration
    s_half = np.interp(half, window[:, FIELD['t_s']], window[:, FIELD['distance_m']])
    mean_speed = (last[FIELD['distance_m']] - s_half) / (last[FIELD['t_s']] - half)
    assert mean_speed == pytest.approx(TARGET, rel=0.03)
    soc = window[:, FIELD['soc']]
    assert np.all((soc >= PARAMS.battery.soc_min) & (soc <= PARAMS.battery.soc_max))
    assert abs(last[FIELD['soc']] - first[FIELD['soc']]) < 0.01
    assert np.any(window[:, FIELD['engine_power_w']] == 0.0)            # it glided ...
    assert window[:, FIELD['engine_power_w']].max() > 10e3              # ... and pulsed

    # fuel per distance against the baseline cruise control from the same start, both with the SOC and
    # the kinetic energy left at the end put back as fuel (a drive that ends mid-glide, slower than it
    # started, has spent kinetic energy it did not pay for)
    v0, soc0 = first[FIELD['speed_mps']], first[FIELD['soc']]
    fuel = last[FIELD['fuel_l']] - first[FIELD['fuel_l']]
    corrected = (fuel + soc_fuel_equivalent_l(PARAMS, soc0, last[FIELD['soc']], distance / duration)
                 + kinetic_fuel_equivalent_l(PARAMS, last[FIELD['speed_mps']], v0)) / distance * 1e5
    base = drive(PARAMS, BaselineCruiseController(PARAMS, TARGET), duration_s=duration, initial_speed_mps=v0,
                 soc0=soc0)
    base_corrected = (base.fuel_l + base.soc_fuel_equivalent_l
                      + kinetic_fuel_equivalent_l(PARAMS, base.traces['speed_mps'][-1], v0)) / base.distance_m * 1e5
    saving = (base_corrected - corrected) / base_corrected * 100.0
    print(f'closed loop in ROS, {mode} mode: {len(plans)} plans, {skipped} ticks skipped, {diag_end["replans_kept"]} '
          f'kept, {checked} joins checked (largest difference {largest_jump:.0f} W); '
          f'{corrected:.4f} l/100 km against the baseline {base_corrected:.4f} ({saving:.2f} % saved); mean speed '
          f'{mean_speed * 3.6:.2f} km/h; SOC {soc0:.4f} -> {last[FIELD["soc"]]:.4f}')
    assert saving > 5.0
