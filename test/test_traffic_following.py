"""The car-following harness and the ACC baseline on the project's plant, behind EPA cycles."""

import json

import numpy as np
import pytest

from hev_cruise_planner.errors import PlanningError
from hev_cruise_planner.sim.baseline import BaselineCruiseController
from hev_cruise_planner.sim.drive import drive
from hev_cruise_planner.traffic.acc import AccController
from hev_cruise_planner.traffic.cycles import SpeedTrace, standard_cycle
from hev_cruise_planner.traffic.following import count_collisions, follow
from hev_cruise_planner.traffic.lead import LeadVehicle
from hev_cruise_planner.traffic.stop_and_go import STOP_AND_GO_SPEED_MPS
from hev_cruise_planner.vehicle.road import rolling_hills

KMH = 1 / 3.6


@pytest.mark.parametrize('road', [None, rolling_hills(3.0, 2000.0, 20000.0)])
def test_acc_without_a_lead_is_the_cruise_baseline_bit_for_bit(params, road):
    base = drive(params, BaselineCruiseController(params, 80 * KMH), duration_s=120.0, initial_speed_mps=70 * KMH,
                 road=road)
    acc = follow(params, AccController(params, 80 * KMH), None, duration_s=120.0, initial_speed_mps=70 * KMH,
                 road=road)
    assert acc.fuel_l == base.fuel_l and acc.distance_m == base.distance_m and acc.soc_final == base.soc_final
    np.testing.assert_array_equal(acc.traces['speed_mps'], base.traces['speed_mps'])
    assert acc.safety_override_fraction == 0.0 and acc.collisions == 0


@pytest.fixture(scope='module')
def hwfet():
    return standard_cycle('hwfet')


@pytest.fixture(scope='module')
def acc_hwfet(params, hwfet):
    return follow(params, AccController(params, 100 * KMH), LeadVehicle(hwfet), duration_s=hwfet.duration_s)


def test_acc_behind_hwfet(acc_hwfet, hwfet):
    r = acc_hwfet
    assert r.collisions == 0 and r.min_gap_m >= 5.0
    assert r.distance_m == pytest.approx(hwfet.distance_m, abs=1.0)         # it kept up with the lead
    assert r.time_gap_band_fraction >= 0.95
    assert 1.2 <= r.time_gap_s['p5'] <= r.time_gap_s['p50'] <= r.time_gap_s['p95'] <= 3.0
    assert r.safety_override_fraction == 0.0          # the ACC's own law keeps it inside the filter's bound
    assert 0 < r.low_speed_fraction < 0.05            # the start and the stop at the end
    assert 3.0 < r.corrected_fuel_l_per_100km < 6.0
    d = json.loads(json.dumps(r.to_dict()))
    for key in ('collisions', 'min_gap_m', 'time_gap_s', 'safety_override_fraction', 'fuel_l_per_100km'):
        assert key in d


def test_following_is_deterministic(params, hwfet, acc_hwfet):
    again = follow(params, AccController(params, 100 * KMH), LeadVehicle(hwfet), duration_s=hwfet.duration_s)
    a, b = acc_hwfet.to_dict(), again.to_dict()
    for d in (a, b):
        d.pop('wall_time_s')
        d.pop('replan_time_ms')
    assert a == b


def test_acc_behind_udds_stops_and_goes(params):
    udds = standard_cycle('udds')
    r = follow(params, AccController(params, 100 * KMH), LeadVehicle(udds), duration_s=udds.duration_s)
    assert r.collisions == 0 and r.min_gap_m >= 5.0
    assert r.distance_m == pytest.approx(udds.distance_m, abs=1.0)
    v, lead_v = r.traces['speed_mps'], r.traces['lead_speed_mps']
    standing = lead_v == 0.0
    starts = np.flatnonzero(standing[1:] & ~standing[:-1]) + 1
    long_stops = 0
    for k in starts:
        rest = standing[k:]
        end = k + (rest.size if rest.all() else int(np.argmin(rest)))
        if (end - k) * r.step_s >= 5.0:                # the ego comes to rest at every stop of 5 s or more
            long_stops += 1
            assert np.any(v[k:end] == 0.0)
    assert long_stops == 13                            # of UDDS's 17 stops, 4 last 2 s or less
    assert r.low_speed_fraction > 0.1
    assert r.time_gap_band_fraction >= 0.9


class Flaky:
    """A controller that fails on every third step, has no plan on every fifth, a NaN on every seventh."""

    name = 'flaky'
    target_speed_mps = 100 * KMH

    def __init__(self, params):
        self.acc = AccController(params, self.target_speed_mps)
        self.calls = 0

    def __call__(self, measurement, lead, grade, dt):
        self.calls += 1
        if self.calls % 3 == 0:
            raise PlanningError('no plan')
        if self.calls % 5 == 0:
            return None
        if self.calls % 7 == 0:
            return float('nan'), 0.0
        return 60e3, 30e3


def test_failing_controller_falls_back_to_the_acc(params, hwfet):
    ctl = Flaky(params)
    r = follow(params, ctl, LeadVehicle(hwfet), duration_s=300.0)
    asked = ctl.calls
    k = np.arange(1, asked + 1)
    assert r.controller_failures == int(np.sum((k % 3 == 0) | (k % 5 == 0) | (k % 7 == 0)))
    assert r.collisions == 0 and r.min_gap_m >= 5.0
    assert r.safety_override_fraction >= r.controller_failures / len(r.traces['failed'])


def test_start_from_rest_without_a_lead(params):
    r = follow(params, AccController(params, 50 * KMH), None, duration_s=30.0, initial_speed_mps=0.0)
    t, v = r.traces['t_s'], r.traces['speed_mps']
    k = int(np.argmax(v >= STOP_AND_GO_SPEED_MPS))
    assert t[k] == pytest.approx(2.0, abs=0.11)        # the low-speed law at 1 m/s^2
    assert r.traces['fuel_l'][k] == 0.0 and r.traces['soc'][k] < r.soc_initial     # electric, engine off
    assert v[-1] > 10.0


def test_bad_arguments(params, hwfet):
    acc = AccController(params, 100 * KMH)
    with pytest.raises(ValueError, match='initial gap'):
        follow(params, acc, LeadVehicle(hwfet), duration_s=10.0, initial_gap_m=4.0)
    with pytest.raises(ValueError, match='duration_s'):
        follow(params, acc, LeadVehicle(hwfet), duration_s=-1.0)
    with pytest.raises(ValueError, match='initial_speed_mps'):
        follow(params, acc, None, duration_s=10.0)
    with pytest.raises(ValueError, match='callable'):
        follow(params, object(), LeadVehicle(hwfet), duration_s=10.0)
    with pytest.raises(ValueError):
        SpeedTrace('x', np.array([0.0, 1.0]), np.array([0.0, -1.0]))


def test_count_collisions():
    assert count_collisions([3.0, 1.0, -0.1, -0.2, 2.0, 0.0, 1.0]) == 2
    assert count_collisions([0.0, 1.0]) == 1
    assert count_collisions([]) == 0
