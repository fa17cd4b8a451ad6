"""Closed-loop drives under the receding-horizon planner, and the ``closed-loop`` command's contract."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from hev_cruise_planner.planning.controller import HorizonController
from hev_cruise_planner.planning.receding import HorizonPlanner
from hev_cruise_planner.sim.baseline import BaselineCruiseController
from hev_cruise_planner.sim.drive import drive
from hev_cruise_planner.vehicle.loader import load_params

KMH = 1 / 3.6
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(scope='module')
def flat_drives(params):
    """90 s at 60 km/h, free mode, flat road, re-planned every 2 s: planner and baseline. The re-plan budget
    is 30 s, not the default 0.8 s, so that what is asserted does not depend on the machine's load."""
    target = 60 * KMH
    planner = HorizonPlanner(params, 'free', 60.0, max_wall_time_s=30.0)
    ctrl = HorizonController(planner, target)
    r = drive(params, ctrl, duration_s=90.0, initial_speed_mps=target, replan_period_s=2.0,
              preview_m=planner.preview_length_m(target) + 40.0)
    b = drive(params, BaselineCruiseController(params, target), duration_s=90.0, initial_speed_mps=target)
    return ctrl, r, b


def test_receding_horizon_drive_saves_fuel_and_keeps_the_mean_speed(flat_drives, params):
    ctrl, r, b = flat_drives
    target = 60 * KMH
    assert r.plans == 45 and r.plan_failures == 0
    assert sum(p.kind == 'pulse_glide' for p in ctrl.plans) >= 40          # pulsing, not holding
    saving = (b.corrected_fuel_l_per_100km - r.corrected_fuel_l_per_100km) / b.corrected_fuel_l_per_100km
    assert saving > 0.08, saving                 # the first cycle of 41 s and a partial second one
    # the virtual vehicle at the target is never more than a few seconds ahead or behind
    gap = target * r.traces['t_s'] - r.traces['distance_m']
    assert np.max(np.abs(gap)) < 5.0 * target
    assert r.speed_max_mps - r.speed_min_mps > 0.1 * target                # Speed-PnG, from the optimiser
    assert abs(r.soc_final - r.soc_initial) < 0.01
    for plan in ctrl.plans:                       # every plan was verified and no worse than holding
        assert plan.corrected_l_per_100km <= plan.hold_corrected_l_per_100km + 1e-12
        if plan.kind == 'pulse_glide':
            assert abs(plan.plan.forward_sim.fuel_rel_error) < 1e-5


def test_minimum_engine_on_and_off_durations_hold_in_the_drive(flat_drives, params):
    ctrl, r, _ = flat_drives
    on = r.traces['engine_power_w'] > 10.0
    edges = np.flatnonzero(on[1:] != on[:-1]) + 1
    runs = np.diff(np.concatenate(([0], edges, [on.size]))) * r.step_s
    inner = runs[1:-1]                            # the first and last runs are cut by the drive's ends
    assert inner.size >= 2 and inner.min() >= ctrl.planner.min_on_s - 0.2 - 1e-9


def run_cli(*args, timeout=240):
    return subprocess.run([sys.executable, '-m', 'hev_cruise_planner', 'closed-loop', *args], capture_output=True,
                          text=True, timeout=timeout)


def test_cli_json_contract(tmp_path):
    plot = tmp_path / 'drive.png'
    trace = tmp_path / 'drive.csv'
    out = run_cli('--mode', 'free', '--speed-kmh', '60', '--duration-s', '30', '--replan-period-s', '3',
                  '--initial-speed-kmh', '55', '--json', '--plot', str(plot), '--trace-csv', str(trace))
    assert out.returncode == 0, out.stderr
    d = json.loads(out.stdout)
    for key in ('fuel_l_per_100km', 'baseline_fuel_l_per_100km', 'fuel_saving_percent',
                'periodic_optimum_fuel_l_per_100km', 'mean_speed_mps', 'speed_min_mps', 'speed_max_mps',
                'soc_initial', 'soc_final', 'plans', 'replan_time_ms'):
        assert key in d, key
    assert d['plans'] == 10 and set(d['replan_time_ms']) == {'median', 'p99', 'max'}
    assert d['speed_min_mps'] <= 55 * KMH + 1e-9
    saving = (d['baseline_fuel_l_per_100km'] - d['fuel_l_per_100km']) / d['baseline_fuel_l_per_100km'] * 100
    assert d['fuel_saving_percent'] == pytest.approx(saving, rel=1e-9)
    assert d['periodic_optimum_fuel_l_per_100km'] == pytest.approx(2.9986, abs=1e-3)     # the paper's 60 km/h
    assert plot.stat().st_size > 10000
    # the trace: both drives, every 0.1 s step, agreeing with the report
    import csv
    with open(trace, newline='') as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == ['controller', 'time_s', 'distance_m', 'speed_mps', 'soc', 'grade_percent',
                             'engine_power_w', 'motor_power_w', 'brake_power_w', 'fuel_g']
    for name, distance, soc_final in (('receding_horizon', d['distance_m'], d['soc_final']),
                                      ('baseline', d['baseline']['distance_m'], d['baseline']['soc_final'])):
        drive_rows = [r for r in rows if r['controller'] == name]
        assert len(drive_rows) == 301 and float(drive_rows[-1]['time_s']) == pytest.approx(30.0)
        assert float(drive_rows[0]['speed_mps']) == pytest.approx(55 * KMH)
        assert float(drive_rows[-1]['distance_m']) == pytest.approx(distance, rel=1e-12)
        assert float(drive_rows[-1]['soc']) == pytest.approx(soc_final, rel=1e-12)
        assert drive_rows[-1]['engine_power_w'] == ''                     # the end state holds no powers
        fuel_g = np.array([float(r['fuel_g']) for r in drive_rows])
        assert np.all(np.diff(fuel_g) >= 0) and fuel_g[-1] > 0
    # burnt fuel of the planner's drive: grams at the fuel's density, per distance, is the report's l/100 km
    density = load_params().fuel.density
    last = [r for r in rows if r['controller'] == 'receding_horizon'][-1]
    assert float(last['fuel_g']) / (density * 1e3) / d['distance_m'] * 1e5 == pytest.approx(
        d['burnt_fuel_l_per_100km'], rel=1e-9)


@pytest.mark.parametrize('args, words', [
    (['--speed-kmh', 'nan'], '--speed-kmh'),
    (['--duration-s', '-5'], '--duration-s'),
    (['--replan-period-s', '100'], 'must not exceed'),
    (['--soc', '0.95'], 'SOC'),
    (['--mass-error-percent', '80'], '--mass-error-percent'),
    (['--horizon-s', '2'], '--horizon-s'),
    (['--initial-speed-kmh', '0'], '--initial-speed-kmh'),
    (['--speed-kmh', '400'], 'target speed'),
    (['--grade-file', '/nonexistent/road.csv'], '--grade-file'),
    (['--plot', '/nonexistent/x.png'], '--plot'),
    (['--trace-csv', '/nonexistent/drive.csv'], '--trace-csv /nonexistent/drive.csv: folder /nonexistent does not'),
    (['--grade-rounding-steps', '-1'], '--grade-rounding-steps must be within [0, 10]'),
    (['--grade-rounding-steps', 'nan'], '--grade-rounding-steps'),
])
def test_cli_bad_arguments_exit_2_with_one_line(args, words):
    base = {'--mode': 'free', '--speed-kmh': '60', '--duration-s': '20', '--replan-period-s': '1'}
    argv = []
    for k, v in base.items():
        if k not in args:
            argv += [k, v]
    argv += args
    out = run_cli(*argv, timeout=60)
    assert out.returncode == 2, (out.returncode, out.stderr)
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0] and 'Traceback' not in out.stderr, out.stderr
    assert out.stdout == ''


def test_cli_bad_grade_file(tmp_path):
    bad = tmp_path / 'road.csv'
    bad.write_text('distance,grade\n0,1\n')
    out = run_cli('--mode', 'free', '--speed-kmh', '60', '--duration-s', '20', '--replan-period-s', '1',
                  '--grade-file', str(bad), timeout=60)
    assert out.returncode == 2 and 'distance_m,grade_percent' in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1


def test_fixed_mode_holds_the_speed_with_a_heavier_plant(params):
    """Fixed mode, 40 km/h, a plant 5 % heavier than the model: the glides fall behind, and each re-plan's
    speed transient must bring the speed back (before TRANSIENT_MIN_ACCEL_MPS2 it coasted first, and the car
    fell to 30 km/h within two minutes)."""
    target = 40 * KMH
    planner = HorizonPlanner(params, 'fixed', 60.0, max_wall_time_s=30.0)
    r = drive(params, HorizonController(planner, target), duration_s=120.0, initial_speed_mps=target,
              replan_period_s=1.0, mass_error_percent=5.0)
    assert r.plan_failures == 0
    assert r.speed_min_mps > target - 0.5 * KMH, r.speed_min_mps * 3.6
    assert abs(r.mean_speed_mps - target) < 0.005 * target


def test_a_simulated_drive_is_budgeted_in_iterations_not_in_the_machines_time(params, monkeypatch):
    """The closed-loop drives of the study and the command line budget each re-plan in solver iterations: the
    same drive on the 3 % hills on a clock that jumps a second at every reading (a machine slower than any
    budget, as a loaded one is to some) gives the same plans and fuel to the last bit. With the node's
    wall-time budget instead, that clock leaves no time for any NLP start: every re-plan holds the target."""
    import itertools
    import time

    from hev_cruise_planner.study.closed_loop import ClosedLoopCase, drive_case
    hills = os.path.join(ROOT, 'docs', 'roads', 'rolling_hills_3pct.csv')
    case = ClosedLoopCase('free', 60.0, 40.0, replan_period_s=1.0, grade_file=hills, params=params)
    normal = drive_case(case)
    assert normal.report['plan_kinds'].get('pulse_glide', 0) >= 30
    ticks = itertools.count()
    with monkeypatch.context() as m:
        m.setattr(time, 'perf_counter', lambda: float(next(ticks)))
        slow = drive_case(case)
    assert slow.report['fuel_l_per_100km'] == normal.report['fuel_l_per_100km']
    assert [(p.kind, p.start, p.iterations, p.corrected_fuel_l) for p in slow.controller.plans] == [
        (p.kind, p.start, p.iterations, p.corrected_fuel_l) for p in normal.controller.plans]
    assert slow.report['replan_time_ms']['median'] >= 1000.0          # the clock did jump: it is only reported
    # the node's budget on the same clock: no time for any NLP start
    planner = HorizonPlanner(params, 'free', 60.0, max_wall_time_s=0.8)
    with monkeypatch.context() as m:
        m.setattr(time, 'perf_counter', lambda: float(next(ticks)))
        held = planner.plan(60 * KMH, 0.5, 60 * KMH)
    assert held.kind == 'hold' and held.fallback and held.out_of_time, held.rejected


def test_the_saving_at_equal_distance_and_time_does_not_depend_on_the_drives_length(params):
    """A 60 s and a 300 s flat drive at 60 km/h, free mode: the saving counted with the SOC only was 25.4 % and
    12.3 % (the first plan glides off the start's kinetic energy, and the short drive ends 5 m behind the
    virtual vehicle, the long one 23 m ahead). Brought to the virtual vehicle's end state (its distance at equal
    time, the target speed, the start's SOC) the two agree: what is left is the second order of the corrections
    and where in its cycle each drive ends."""
    from hev_cruise_planner.study.closed_loop import ClosedLoopCase, drive_case
    short, long = (drive_case(ClosedLoopCase('free', 60.0, d, params=params)).report for d in (60.0, 300.0))
    assert short['fuel_saving_percent'] - long['fuel_saving_percent'] > 10.0         # the old figure
    a, b = (r['saving_at_equal_distance_and_time_percent'] for r in (short, long))
    assert abs(a - b) < 0.3, (a, b)
    assert 10.0 < b < 15.0
    for r in (short, long):           # its parts: the planner's and the baseline's fuel at the same end state
        base = r['baseline_fuel_at_equal_distance_and_time_l_per_100km']
        assert r['saving_at_equal_distance_and_time_percent'] == pytest.approx(
            (base - r['fuel_at_equal_distance_and_time_l_per_100km']) / base * 100, rel=1e-12)


def test_fixed_mode_is_charge_sustaining_wherever_the_drive_ends(params):
    """Fixed mode, 30 km/h, flat: the SOC within +-1 point of its start at every instant of the drive (so at its
    end, wherever that falls in a cycle). Over the paper's 100 s period the cycle swung 4.2 points above the
    start and a 600 s drive ended 4.1 points up; the cycle is now centred on the start and its swing at most
    FIXED_MAX_SOC_SWING (1.6 points), and the plans keep their SOC within SOC_PLAN_BAND (0.98 points) of it."""
    from hev_cruise_planner.planning.reference import FIXED_MAX_SOC_SWING
    target = 30 * KMH
    planner = HorizonPlanner(params, 'fixed', 60.0, max_plan_iterations=400)
    assert planner.cycle(target).soc_swing == pytest.approx(FIXED_MAX_SOC_SWING, rel=1e-9)
    ctrl = HorizonController(planner, target)
    r = drive(params, ctrl, duration_s=100.0, initial_speed_mps=target, replan_period_s=2.0,
              preview_m=planner.preview_length_m(target) + 80.0)
    b = drive(params, BaselineCruiseController(params, target), duration_s=100.0, initial_speed_mps=target)
    assert all(p.kind == 'pulse_glide' for p in ctrl.plans)
    soc = r.traces['soc']
    assert np.max(np.abs(soc - 0.5)) < 0.01, (soc.min(), soc.max())
    assert soc.max() - soc.min() > 0.8 * FIXED_MAX_SOC_SWING               # it does pulse
    assert r.speed_max_mps - r.speed_min_mps < 1e-6 * target                # the speed held
    assert r.corrected_fuel_l_per_100km < 0.9 * b.corrected_fuel_l_per_100km


def test_a_replan_out_of_its_budget_keeps_following_the_previous_plan(params):
    """A re-plan that finds no pulse-and-glide point in its budget (here one iteration) gives the plan being
    followed, shifted to now, not the hold plan (the cruise control's powers for a second, and a jump back);
    it is counted (``kept``, and the report's ``replans_following_previous_plan``) and the next re-plan starts
    warm from the plan followed."""
    from hev_cruise_planner.sim.drive import Measurement
    from hev_cruise_planner.vehicle.road import rolling_hills
    target = 60 * KMH
    planner = HorizonPlanner(params, 'free', 60.0, max_plan_iterations=400)
    ctrl = HorizonController(planner, target)
    road = rolling_hills(3.0, 2000.0, 20000.0)      # on a grade: IPOPT only (no Newton step on the flat)

    def ahead(s):
        return road.preview(s, planner.preview_length_m(target) + 80.0)
    first = ctrl.plan(Measurement(0.0, 0.0, target, 0.5), ahead(0.0))
    assert ctrl.plans[-1].kind == 'pulse_glide'
    v1 = float(np.interp(1.0, first['t_s'], first['speed_mps']))
    s1 = float(np.trapezoid(first['speed_mps'][:11], dx=0.1))
    planner.max_plan_iterations = 1                  # no start can converge in this
    kept = ctrl.plan(Measurement(1.0, s1, v1, 0.5), ahead(s1))
    late = ctrl.plans[-1]
    assert late.fallback and late.out_of_time and ctrl.kept == 1
    for key in ('engine_power_w', 'motor_power_w', 'speed_mps', 'soc'):
        np.testing.assert_array_equal(kept[key], first[key][10:])
    np.testing.assert_allclose(kept['t_s'], np.arange(kept['t_s'].size) * 0.1)
    planner.max_plan_iterations = 400
    ctrl.plan(Measurement(2.0, s1 + v1, v1, 0.5), ahead(s1 + v1))
    assert ctrl.plans[-1].kind == 'pulse_glide' and ctrl.plans[-1].start in ('warm', 'shifted')
    # without keep_previous (the ROS host, which decides itself): the hold plan
    other = HorizonController(planner, target, keep_previous=False)
    other.plan(Measurement(0.0, 0.0, target, 0.5), ahead(0.0))
    planner.max_plan_iterations = 1
    other.plan(Measurement(1.0, s1, v1, 0.5), ahead(s1))
    assert other.plans[-1].fallback and other.kept == 0


@pytest.mark.parametrize('mode, kmh', [('free', 130.0), ('fixed', 100.0)])
def test_above_the_break_even_speed_a_drive_builds_no_nlp_and_holds(params, mode, kmh):
    """Above the break-even speed the orbit does not pay, and every plan holds the target without an NLP. Making
    the controller built the NLPs all the same: in fixed mode at 100 km/h with a grade preview of 8,732 samples
    (the orbit's period, 4,400 s, sets the plans' reach), about 300 s; in free mode at 130 km/h, where the orbit
    has no period, it raised ValueError ('closed-loop --mode free --speed-kmh 130' ended with 'cannot convert
    float NaN to integer'). The preview still covers what the hold plan drives: its horizon at the band's top."""
    from hev_cruise_planner.planning.outcomes import PlanKind
    from hev_cruise_planner.vehicle.road import rolling_hills
    target = kmh * KMH
    planner = HorizonPlanner(params, mode, 60.0, max_plan_iterations=400)
    assert not planner.cycle(target).pays
    ctrl = HorizonController(planner, target)
    assert planner.structures_built == 0
    preview = planner.preview_length_m(target)
    assert planner.band(target)[1] * planner.horizon_s <= preview < 2 * planner.band(target)[1] * planner.horizon_s
    r = drive(params, ctrl, duration_s=20.0, initial_speed_mps=target, replan_period_s=1.0,
              road=rolling_hills(3.0), preview_m=preview + 20.0)
    assert r.plan_failures == 0 and len(ctrl.plans) == 20
    assert {p.kind for p in ctrl.plans} == {PlanKind.HOLD} and planner.structures_built == 0
    assert abs(r.mean_speed_mps - target) < 0.01 * target


def test_fixed_mode_ends_within_a_point_of_its_start_on_a_generated_climb(tmp_path):
    """Charge-sustaining on a road it was not built on: the generated road climb_2, fixed mode at 40 km/h, 300 s
    (296 of its re-plans pulse and glide). Its last pulse was planned to end at the band's edge, +1 point, and the
    setpoints' 0.1 s hold carried it on: the drive ended at +1.0049 points. The plans now keep SOC_PLAN_BAND."""
    from hev_cruise_planner.study.closed_loop import ClosedLoopCase, run_case
    from hev_cruise_planner.study.roads import write_roads
    path, = write_roads([('climb', 2)], str(tmp_path))
    r = run_case(ClosedLoopCase('fixed', 40.0, 300.0, grade_file=path))
    assert r['success'], r['status']
    assert r['plan_kinds'].get('pulse_glide', 0) > 250
    assert abs(r['soc_final'] - r['soc_initial']) <= 0.01, r['soc_final']
    assert r['saving_at_equal_distance_and_time_percent'] > 0.0


def test_at_80_kmh_the_glides_are_driven_and_the_drive_saves(params):
    """Flat road, free mode, 80 km/h, where the orbit saves 1.8 % against constant speed (its start penalties
    counted; the plant charges none). With the horizon chosen afresh at every re-plan the plans sat at its lower
    bound and each moved its glide a second on: the drive held 22.22 m/s at the road load and lost 0.10 % at equal
    distance and time. A plan at that bound keeps its end in the re-plans of its phase (planning.held_end), so the
    glides are driven: the speed falls to the orbit's lowest (19.44 m/s) and the drive saves (2.9 % at 200 s)."""
    from hev_cruise_planner.study.closed_loop import ClosedLoopCase, drive_case
    run = drive_case(ClosedLoopCase('free', 80.0, 150.0, params=params))
    target, v_low = 80 * KMH, run.controller.planner.cycle(80 * KMH).v_low_mps
    speed = np.asarray(run.result.traces['speed_mps'])
    assert speed.min() < v_low + 0.1 * (target - v_low) and speed.max() > target + 0.5
    assert sum(p.spec is not None and p.spec.closed_loop.held_end for p in run.controller.plans) > 0
    assert run.report['saving_at_equal_distance_and_time_percent'] > 0.5
