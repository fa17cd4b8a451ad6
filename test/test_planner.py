"""Planner requests, results and failure behaviour (pure core, no ROS)."""

import dataclasses
import math

import numpy as np
import pytest

from hev_cruise_planner.errors import InvalidRequest, PlanningError
from hev_cruise_planner.ocp.lgl import lagrange_interpolate, lgl_nodes
from hev_cruise_planner.ocp.problem import PhaseTrajectory
from hev_cruise_planner.planning.periodic import CruisePlanner
from hev_cruise_planner.planning.plan import classify
from hev_cruise_planner.vehicle import model


@pytest.mark.parametrize('speed, soc, reason', [
    (math.nan, 0.5, 'finite'),
    (math.inf, 0.5, 'finite'),
    (-5.0, 0.5, 'outside'),
    (0.0, 0.5, 'outside'),
    (45.0, 0.5, 'outside'),          # beyond the motor-speed limit (39.7 m/s)
    (10.0, 0.2, 'SOC'),
    (10.0, 0.85, 'SOC'),
    (10.0, math.nan, 'SOC'),
    ('fast', 0.5, 'numbers'),
])
def test_bad_requests_are_rejected_with_a_reason(free_planner, speed, soc, reason):
    with pytest.raises(InvalidRequest, match=reason):
        free_planner.solve(speed, soc)


def test_bad_construction_arguments(params):
    with pytest.raises(InvalidRequest):
        CruisePlanner(params, mode='sideways')
    with pytest.raises(InvalidRequest):
        CruisePlanner(params, nodes_per_phase=2)
    with pytest.raises(InvalidRequest):
        CruisePlanner(params, horizon_s=-1.0)


def test_time_limit_gives_planning_error(params):
    planner = CruisePlanner(params, mode='free', max_wall_time_s=1e-4)
    with pytest.raises(PlanningError, match='max_wall_time_s'):
        planner.solve(20 / 3.6, 0.5)


def test_plan_contract_and_trajectory(solved):
    plan = solved('free', 20)
    d = plan.to_dict()
    for key in ('mode', 'strategy', 'fuel_l_per_100km', 'cs_fuel_l_per_100km', 'fuel_saving_percent',
                'pulse_engine_power_kw', 'speed_swing_percent', 'soc_swing_percent', 'knot_times_s',
                'converged', 'solve_time_s', 'forward_sim', 'trajectory'):
        assert key in d
    assert set(d['forward_sim']) == {'fuel_rel_error', 'terminal_speed_error_mps', 'terminal_soc_error'}
    traj = d['trajectory']
    assert set(traj) == {'t_s', 'distance_m', 'speed_mps', 'soc', 'engine_power_w', 'motor_power_w'}
    assert len(traj['t_s']) == 30 and traj['t_s'][0] == 0.0 and traj['t_s'][-1] == pytest.approx(20.0)
    assert traj['distance_m'][-1] == pytest.approx(20 / 3.6 * 20.0, rel=1e-9)    # mean speed = target
    assert traj['speed_mps'][0] == pytest.approx(traj['speed_mps'][-1], abs=1e-9)  # v(0) = v(t_f)
    assert traj['soc'][0] == pytest.approx(traj['soc'][-1], abs=1e-12)             # SOC(0) = SOC(t_f)
    assert d['fuel_saving_percent'] == pytest.approx(
        (d['cs_fuel_l_per_100km'] - d['fuel_l_per_100km']) / d['cs_fuel_l_per_100km'] * 100)


def test_resample_uniform_grid(solved):
    plan = solved('fixed', 20)
    grid = plan.resample(0.5)
    assert grid['t_s'].size == 201 and grid['t_s'][-1] == pytest.approx(100.0)
    assert np.all(grid['engine_power_w'] >= 0) and np.all(grid['engine_power_w'] <= 60e3)
    assert np.allclose(grid['speed_mps'], 20 / 3.6)
    # resampled values pass through the plan at its collocation points
    traj = plan.trajectory()
    knot = plan.knot_times_s[0]
    inside = [(t, soc) for t, soc in zip(traj['t_s'], traj['soc']) if t < knot - 1e-9]
    t_probe, soc_probe = inside[len(inside) // 2]
    fine = plan.resample(1e-3)
    i = int(round(t_probe / 1e-3))
    assert fine['soc'][i] == pytest.approx(soc_probe, abs=1e-5)
    with pytest.raises(ValueError):
        plan.resample(0.0)


def test_resample_takes_each_sample_from_its_phase_and_the_later_phase_at_a_knot(solved):
    """Each sample is its own phase's Lagrange interpolant (the later phase's at a knot), with phases of one
    number of points or of several (a slower path), and the same values either way."""
    plan = solved('free', 60)
    pieces = [PhaseTrajectory(*(np.asarray(a, float) for a in (ph.t_s, ph.distance_m, ph.speed_mps, ph.soc,
                                                               ph.engine_power_w, ph.motor_power_w)))
              for ph in plan.phases]
    # the same first phase on 9 points, sampled from its own interpolant (the same polynomial up to rounding)
    first = pieces[0]
    tau9 = lgl_nodes(9)
    t9 = first.t_s[0] + (tau9 + 1.0) * (first.t_s[-1] - first.t_s[0]) / 2.0
    values9 = lagrange_interpolate(lgl_nodes(first.t_s.size), np.column_stack(
        [first.distance_m, first.speed_mps, first.soc, first.engine_power_w, first.motor_power_w]), tau9)
    mixed = dataclasses.replace(plan, phases=[PhaseTrajectory(t9, *values9.T)] + pieces[1:])
    period = plan.phases[0].t_s[-1] / 8.0           # a sample exactly on the first knot (a power of 2)
    p_max = plan.params.engine.power_max
    for p in (plan, mixed):
        grid = p.resample(period)
        assert grid['t_s'][8] == p.phases[1].t_s[0]
        assert grid['engine_power_w'][8] == 0.0 < grid['engine_power_w'][7]       # the glide's, then the pulse's
        for i in range(grid['t_s'].size):
            t = grid['t_s'][i]
            q = max(k for k, ph in enumerate(p.phases) if k == 0 or ph.t_s[0] <= t)
            ph = p.phases[q]
            tau = np.clip(2.0 * (t - ph.t_s[0]) / (ph.t_s[-1] - ph.t_s[0]) - 1.0, -1.0, 1.0)
            speed, engine = lagrange_interpolate(lgl_nodes(ph.t_s.size), np.column_stack(
                [ph.speed_mps, ph.engine_power_w]), tau)[0]
            assert grid['speed_mps'][i] == pytest.approx(speed, abs=1e-9)
            assert grid['engine_power_w'][i] == pytest.approx(min(max(engine, 0.0), p_max), abs=1e-6)
    assert np.allclose(plan.resample(period)['speed_mps'], mixed.resample(period)['speed_mps'], atol=1e-6)


def test_classification_thresholds():
    assert classify(26.0, 0.0) == 'speed_png'
    assert classify(0.0, 3.0) == 'soc_png'
    assert classify(0.01, 0.001) == 'cs'


def test_other_soc_levels_and_horizons(params, fixed_planner):
    plan = fixed_planner.solve(20 / 3.6, 0.35)
    assert plan.strategy == 'soc_png'
    assert min(plan.trajectory()['soc']) >= params.battery.soc_min - 1e-9
    # at the upper SOC limit the pulse (charge) phase cannot charge: only CS is left
    top = fixed_planner.solve(20 / 3.6, params.battery.soc_max)
    assert top.strategy == 'cs'
    assert max(top.trajectory()['soc']) <= params.battery.soc_max + 1e-9
    longer = CruisePlanner(params, mode='free', horizon_s=40.0).solve(30 / 3.6, 0.5)
    assert longer.strategy == 'speed_png' and longer.horizon_s == 40.0


def test_planner_never_worse_than_cs(solved):
    for mode, v in (('free', 10), ('free', 100), ('free', 140), ('fixed', 10), ('fixed', 80), ('fixed', 140)):
        plan = solved(mode, v)
        assert plan.fuel_l_per_100km <= plan.cs_fuel_l_per_100km * (1 + 1e-12)
        assert plan.converged


def test_speed_png_battery_unused_across_speeds(solved):
    for v in (30, 60, 90):
        plan = solved('free', v)
        assert plan.strategy == 'speed_png'
        assert plan.soc_swing_percent < 1e-4


def test_engine_power_within_limits(solved, params):
    for mode, v in (('free', 20), ('free', 80), ('fixed', 30)):
        traj = solved(mode, v).trajectory()
        assert np.all(np.asarray(traj['engine_power_w']) >= -1e-6)
        assert np.all(np.asarray(traj['engine_power_w']) <= params.engine.power_max + 1e-6)
        cap = model.engine_power_cap_w(params, np.asarray(traj['speed_mps']))
        on = np.asarray(traj['engine_power_w']) > 1.0
        assert np.all(np.asarray(traj['engine_power_w'])[on] <= cap[on] + 1e-3)    # i_C <= 4.2


def test_pure_core_imports_without_ros():
    import subprocess
    import sys
    code = ('import sys; import hev_cruise_planner.planning.periodic, hev_cruise_planner.cli, '
            'hev_cruise_planner.analysis, hev_cruise_planner.study, hev_cruise_planner.ocp.forward_sim; '
            'assert "rclpy" not in sys.modules, "the core imported rclpy"')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr


def test_warm_and_seeded_plans_equal_cold_plans(params, free_planner):
    bare = CruisePlanner(params, mode='free', seed_speeds_kmh=())
    for v_kmh in (25.0, 47.0, 83.0):
        seeded = free_planner.solve(v_kmh / 3.6, 0.5, warm_start=False)
        cold = bare.solve(v_kmh / 3.6, 0.5, warm_start=False)
        warm = free_planner.solve((v_kmh + 2.0) / 3.6, 0.52)           # re-plan from the previous optimum
        reference = bare.solve((v_kmh + 2.0) / 3.6, 0.52, warm_start=False)
        assert seeded.start.startswith('seed@') and warm.start == 'warm'
        assert seeded.fuel_l_per_100km == pytest.approx(cold.fuel_l_per_100km, rel=1e-7)
        assert warm.fuel_l_per_100km == pytest.approx(reference.fuel_l_per_100km, rel=1e-7)
