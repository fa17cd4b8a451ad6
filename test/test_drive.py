"""Closed-loop drives: the baseline cruise controller, the harness and its receding-horizon interface."""

import json

import numpy as np
import pytest

from hev_cruise_planner import jsonio
from hev_cruise_planner.errors import PlanningError
from hev_cruise_planner.sim.baseline import BaselineCruiseController
from hev_cruise_planner.sim.drive import Measurement, RecedingHorizonController, drive
from hev_cruise_planner.study.plotting import plot_drive
from hev_cruise_planner.vehicle import model
from hev_cruise_planner.vehicle.equivalence import charging_path_efficiency, soc_fuel_equivalent_l
from hev_cruise_planner.vehicle.road import GradePreview, GradeProfile, rolling_hills

KMH = 1 / 3.6
HILLS = rolling_hills(3.0, 2000.0, 20000.0)


class PeriodicPlannerAdapter(RecedingHorizonController):
    """The periodic planner (``CruisePlanner``) in the receding-horizon seat, to exercise the harness.

    Each re-plan solves the paper's periodic problem at the target speed from the measured SOC (clipped to
    its limits) and returns ``plan.resample(setpoint_period_s)``. It ignores the measured speed and the road
    ahead (the plan assumes the vehicle is at the cycle's start speed on a flat road), so it is a real but
    poor closed-loop controller: re-planned once per horizon from the cycle's start speed it repeats the
    periodic optimum; re-planned more often, or from another speed, the speed drifts.
    """

    name = 'periodic_planner'

    def __init__(self, planner, target_speed_mps: float, setpoint_period_s: float):
        self.planner = planner
        self.target_speed_mps = float(target_speed_mps)
        self.setpoint_period_s = float(setpoint_period_s)
        self.last_plan = None

    def plan(self, measurement: Measurement, road_ahead) -> dict:
        b = self.planner.params.battery
        soc = min(max(measurement.soc, b.soc_min), b.soc_max)
        self.last_plan = self.planner.solve(self.target_speed_mps, soc)
        return self.last_plan.resample(self.setpoint_period_s)



def baseline(params, speed_kmh, **kwargs):
    kwargs.setdefault('initial_speed_mps', speed_kmh * KMH)
    return drive(params, BaselineCruiseController(params, speed_kmh * KMH), **kwargs)


@pytest.mark.parametrize('speed_kmh', [30.0, 60.0, 90.0])
def test_baseline_on_a_flat_road_is_constant_speed_cruising(params, speed_kmh):
    r = baseline(params, speed_kmh, duration_s=120.0)
    v = speed_kmh * KMH
    assert r.fuel_l_per_100km == pytest.approx(model.constant_speed_fuel(params, v)[1], rel=1e-9)
    assert r.speed_min_mps == pytest.approx(v, rel=1e-9) and r.speed_max_mps == pytest.approx(v, rel=1e-9)
    assert r.soc_final == r.soc_initial == 0.5 and r.soc_fuel_equivalent_l == 0.0 and r.brake_energy_j == 0.0
    assert r.plans == 0 and r.replan_time_ms == {'median': None, 'p99': None, 'max': None}


def test_baseline_reaches_the_target_from_another_speed(params):
    r = baseline(params, 60.0, initial_speed_mps=40 * KMH, duration_s=300.0)
    v = 60 * KMH
    second_half = r.traces['t_s'] >= 150.0
    assert np.all(np.abs(r.traces['speed_mps'][second_half] - v) < 0.005 * v)
    assert abs(r.mean_speed_mps - v) < 0.005 * v
    assert r.speed_max_mps < 1.01 * v                    # overshoot below 1 % (capped P, integral separation)
    accel = np.diff(r.traces['speed_mps']) / r.step_s
    assert accel.max() <= 1.0 + 1e-3                      # the comfort cap of the acceleration demand
    assert abs(r.soc_final - r.soc_initial) < 0.01        # charge-sustaining
    assert r.brake_energy_j == 0.0


@pytest.mark.parametrize('mass_error', [0.0, 5.0])
def test_baseline_on_rolling_hills_holds_speed_sustains_charge_and_hardly_brakes(params, mass_error):
    r = baseline(params, 60.0, duration_s=600.0, road=HILLS, mass_error_percent=mass_error)
    v = 60 * KMH
    assert np.all(np.abs(r.traces['speed_mps'] - v) < 0.005 * v)
    assert abs(r.mean_speed_mps - v) < 0.005 * v
    assert abs(r.soc_final - r.soc_initial) < 0.01
    regenerated = -np.sum(np.minimum(r.traces['motor_power_w'], 0.0)) * r.step_s
    assert regenerated > 1e5                              # the downhills are regenerated ...
    assert r.brake_energy_j <= 0.01 * regenerated         # ... not braked
    assert r.distance_m == pytest.approx(v * 600.0, rel=0.005)


def test_friction_brake_takes_what_the_full_battery_cannot(params):
    steep = GradeProfile.from_points([0.0, 100.0, 1500.0, 1600.0], [0.0, -8.0, -8.0, 0.0], source='descent')
    r = baseline(params, 60.0, duration_s=120.0, road=steep, soc0=0.795)
    assert max(r.traces['soc']) == pytest.approx(params.battery.soc_max, abs=1e-6)
    assert r.brake_energy_j > 0 and 0 < r.brake_time_fraction < 1
    assert np.all(np.abs(r.traces['speed_mps'] - 60 * KMH) < 0.005 * 60 * KMH)


def test_soc_difference_in_fuel(params):
    v = 60 * KMH
    assert soc_fuel_equivalent_l(params, 0.5, 0.5, v) == 0.0
    eta_path = charging_path_efficiency(params, v)
    assert 0.5 < eta_path < params.vehicle.cvt_efficiency
    one_point = soc_fuel_equivalent_l(params, 0.5, 0.49, v)
    energy = 0.01 * params.battery.energy_capacity * 3.6e6          # chemical energy of one SOC point, J
    assert one_point == pytest.approx(energy / (model.best_efficiency_point(params)[1] * eta_path)
                                      / params.fuel.energy_per_litre)
    assert soc_fuel_equivalent_l(params, 0.49, 0.5, v) == pytest.approx(-one_point)   # a credit
    assert 0.003 < one_point < 0.01                                   # a few millilitres per point


def test_harness_follows_plans_of_the_periodic_planner(params, free_planner):
    v = 60 * KMH
    plan = free_planner.solve(v, 0.5)
    v0 = float(plan.phases[0].speed_mps[0])
    controller = PeriodicPlannerAdapter(free_planner, v, setpoint_period_s=0.01)
    r = drive(params, controller, duration_s=40.0, initial_speed_mps=v0, soc0=0.5, step_s=0.01,
              replan_period_s=plan.horizon_s)
    assert r.plans == 2 and r.plan_failures == 0 and len(r.replan_times_s) == 2
    # two periods of the periodic optimum, sample-and-hold at 10 ms: the plan's fuel and mean speed
    assert r.fuel_l_per_100km == pytest.approx(plan.fuel_l_per_100km, rel=2e-3)
    assert r.distance_m == pytest.approx(v * 40.0, rel=1e-3)
    assert r.soc_final == pytest.approx(0.5, abs=1e-6)
    assert r.speed_min_mps == pytest.approx(v0, rel=1e-3)
    stats = r.replan_time_ms
    assert 0 < stats['median'] <= stats['p99'] <= stats['max']
    d = json.loads(jsonio.dumps(r.to_dict(include_traces=True)))
    for key in ('fuel_l_per_100km', 'mean_speed_mps', 'speed_min_mps', 'speed_max_mps', 'soc_initial',
                'soc_final', 'plans', 'replan_time_ms', 'corrected_fuel_l_per_100km'):
        assert key in d
    assert len(d['traces']['speed_mps']) == 4001 and len(d['traces']['engine_power_w']) == 4000


class Scripted(RecedingHorizonController):
    """A receding-horizon controller that returns given plans and records what it was told."""

    name = 'scripted'

    def __init__(self, plans, target_speed_mps=60 * KMH):
        self.plans = list(plans)
        self.target_speed_mps = target_speed_mps
        self.calls = []

    def plan(self, measurement, road_ahead):
        self.calls.append((measurement, road_ahead))
        item = self.plans.pop(0)
        if isinstance(item, Exception):
            raise item
        return item


def constant_plan(pe, pm, n=11, period=0.1):
    return {'t_s': np.arange(n) * period, 'engine_power_w': np.full(n, pe), 'motor_power_w': np.full(n, pm)}


def test_receding_horizon_interface_measurement_preview_hold_and_failures(params):
    v = 60 * KMH
    cs = model.constant_speed_fuel(params, v)[0]
    plans = [constant_plan(cs, 0.0, n=5), PlanningError('no plan'), constant_plan(cs + 2e3, 0.0)]
    controller = Scripted(plans)
    r = drive(params, controller, duration_s=3.0, initial_speed_mps=v, road=HILLS, replan_period_s=1.0,
              preview_m=500.0, preview_step_m=25.0)
    assert r.plans == 2 and r.plan_failures == 1 and len(controller.calls) == 3
    (m0, p0), (m1, p1), (m2, _) = controller.calls
    assert isinstance(m0, Measurement) and m0.t_s == 0.0 and m0.speed_mps == v and m0.soc == 0.5
    assert m1.t_s == pytest.approx(1.0) and m1.distance_m == pytest.approx(r.traces['distance_m'][10])
    assert isinstance(p1, GradePreview) and p1.step_m == 25.0 and p1.values.size == 21
    assert np.allclose(p1.values, HILLS.grade_percent(m1.distance_m + 25.0 * np.arange(21)))
    # plan 1 (5 samples = 0.4 s) is held at its last sample past its end and through the failed re-plan
    assert np.allclose(r.traces['engine_power_w'][:20], cs) and np.allclose(r.traces['engine_power_w'][20:], cs + 2e3)


def test_harness_rejects_bad_plans_and_arguments(params):
    v = 60 * KMH
    bad_plans = [
        {'t_s': [0.0, 0.1], 'engine_power_w': [1e3]},
        {'t_s': [0.0, 0.1], 'engine_power_w': [1e3, 1e3], 'motor_power_w': [0.0, float('nan')]},
        {'t_s': [0.1, 0.2], 'engine_power_w': [1e3, 1e3], 'motor_power_w': [0.0, 0.0]},
        {'t_s': [0.0, 0.1, 0.3], 'engine_power_w': [1e3] * 3, 'motor_power_w': [0.0] * 3},
    ]
    for plan in bad_plans:
        with pytest.raises(ValueError, match='scripted'):
            drive(params, Scripted([plan]), duration_s=1.0, initial_speed_mps=v)
    with pytest.raises(PlanningError):       # no first plan: nothing to follow
        drive(params, Scripted([PlanningError('x')]), duration_s=1.0, initial_speed_mps=v)
    controller = BaselineCruiseController(params, v)
    for kwargs in (dict(duration_s=0.0), dict(duration_s=float('nan')), dict(duration_s=1.0, step_s=2.0),
                   dict(duration_s=1.0, soc0=0.95), dict(duration_s=1.0, mass_error_percent=99.0)):
        with pytest.raises(ValueError):
            drive(params, controller, initial_speed_mps=v, **kwargs)
    with pytest.raises(ValueError):
        drive(params, Scripted([]), duration_s=1.0, initial_speed_mps=v, replan_period_s=0.0)
    with pytest.raises(ValueError):
        drive(params, object(), duration_s=1.0, initial_speed_mps=v)
    with pytest.raises(ValueError):
        BaselineCruiseController(params, float('nan'))


def test_plot_drive_draws_two_drives(params, tmp_path):
    a = baseline(params, 60.0, duration_s=60.0, road=HILLS)
    b = baseline(params, 60.0, duration_s=60.0, road=HILLS, mass_error_percent=5.0)
    b.controller = 'baseline, +5 % mass'
    path = tmp_path / 'drive.png'
    plot_drive([a, b], str(path))
    assert path.stat().st_size > 10_000
