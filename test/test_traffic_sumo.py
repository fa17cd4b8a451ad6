"""The SUMO co-simulation: real SUMO (libsumo, headless), the project's plant as the ego, SUMO followers."""

from importlib.metadata import version

import numpy as np
import pytest

from hev_cruise_planner.traffic.acc import AccController
from hev_cruise_planner.traffic.cycles import SpeedTrace, standard_cycle
from hev_cruise_planner.traffic.following import follow
from hev_cruise_planner.traffic.lead import LeadVehicle
from hev_cruise_planner.traffic.pg_follower import PulseGlideFollower
from hev_cruise_planner.traffic.sumo import TrafficScenario, compare, run_traffic, sumo_version

KMH = 1 / 3.6


@pytest.fixture(scope='module')
def hwfet():
    return standard_cycle('hwfet')


@pytest.fixture(scope='module')
def one_lane(params, hwfet):
    return run_traffic(params, AccController(params, 100 * KMH), hwfet, scenario=TrafficScenario(lanes=1, followers=5),
                       duration_s=300.0)


def test_version_is_the_pinned_one():
    assert sumo_version() == f'SUMO {version("eclipse-sumo")}' == 'SUMO 1.28.0'


def test_acc_behind_hwfet_with_five_followers(params, hwfet, one_lane):
    r = one_lane
    d = r.to_dict()
    assert d['sumo_version'] == 'SUMO 1.28.0'
    assert d['collisions'] == 0 and d['collision_pairs'] == [] and d['ego_collisions'] == 0
    assert d['emergency_braking'] == {'lead': 0, 'ego': 0, 'followers': 0}
    assert d['min_gap_m'] >= 5.0 and d['ego_leader_changes'] == 0
    assert d['followers_finished'] == 5 and d['followers_travel_time_s'] > 0
    assert 3.0 < d['followers_fuel_l_per_100km'] < 12.0          # HBEFA4 petrol Euro 6 on a highway cycle
    assert abs(d['ego_position_drift_m']) <= 1e-3
    # the lead in SUMO is where the trace puts it: the ego's drive is the plain harness's, to rounding
    plain = follow(params, AccController(params, 100 * KMH), LeadVehicle(hwfet), duration_s=300.0)
    assert d['fuel_l'] == pytest.approx(plain.fuel_l, rel=1e-6)
    assert d['min_gap_m'] == pytest.approx(plain.min_gap_m, abs=1e-6)
    assert d['time_gap_s']['p50'] == pytest.approx(plain.time_gap_s['p50'], rel=1e-6)


def test_same_traffic_twice_is_the_same(params, hwfet, one_lane):
    again = run_traffic(params, AccController(params, 100 * KMH), hwfet,
                        scenario=TrafficScenario(lanes=1, followers=5), duration_s=300.0)
    d = compare(again, one_lane)
    assert d['baseline'] == 'acc'
    assert d['fuel_saving_percent'] == 0.0
    assert d['followers_fuel_change_percent'] == 0.0 and d['followers_travel_time_change_percent'] == 0.0


@pytest.mark.parametrize('lanes', [1, 2])
def test_lead_brakes_to_a_stop_in_traffic(params, lanes):
    """6 m/s^2 from 100 km/h with five SUMO followers behind the ego: nobody collides, the ego stops >= d0 behind."""
    trace = SpeedTrace.braking(100 * KMH, 6.0, 30.0, 50.0)
    r = run_traffic(params, AccController(params, 110 * KMH), trace, scenario=TrafficScenario(lanes=lanes, followers=5))
    d = r.to_dict()
    assert d['collisions'] == 0 and d['ego_collisions'] == 0
    assert d['min_gap_m'] >= 5.0 and d['safety_override_fraction'] > 0
    assert r.traces['speed_mps'][-1] < 0.1


def test_two_lane_highway(params, hwfet):
    r = run_traffic(params, AccController(params, 100 * KMH), hwfet, scenario=TrafficScenario(lanes=2, followers=10),
                    duration_s=300.0)
    d = r.to_dict()
    assert d['collisions'] == 0 and d['min_gap_m'] >= 5.0
    assert d['followers_finished'] == 10


def test_bad_scenarios():
    for bad in [dict(lanes=3), dict(followers=-1), dict(follower_model='IDM"/>')]:
        with pytest.raises(ValueError):
            TrafficScenario(**bad)


@pytest.mark.parametrize('which', ['acc', 'pulse_glide'])
def test_forced_cut_in_on_the_two_lane_road(params, which):
    """A SUMO car beside the gap changes into it at 30 s (forced, laneChangeMode 0) behind a steady 80 km/h lead:
    it lands inside the band's lower edge (time gap < h_min); no collision, the gap never below d0, and the filter
    opens the gap back to h_min x v within 20 s. The pulse-and-glide follower is asked to plan at 80 km/h
    (min_cycle_saving_percent 0), so the cut-in finds it pulsing and gliding."""
    trace = SpeedTrace('steady 80 km/h', np.array([0.0, 200.0]), np.array([80 * KMH] * 2))
    controller = (AccController(params, 130 * KMH) if which == 'acc'
                  else PulseGlideFollower(params, 130 * KMH, min_cycle_saving_percent=0.0))
    r = run_traffic(params, controller, trace, duration_s=75.0,
                    scenario=TrafficScenario(lanes=2, followers=2, cut_in_at_s=30.0))
    d = r.to_dict()
    cut = d['cut_in']
    assert cut is not None and 30.0 <= cut['time_s'] <= 30.5 and d['ego_leader_changes'] == 1
    assert cut['gap_m'] < cut['gap_before_m'] and cut['time_gap_s'] < 1.2        # a real cut-in, inside the band
    assert d['collisions'] == 0 and d['ego_collisions'] == 0 and d['min_gap_m'] >= 5.0
    assert d['emergency_braking'] == {'lead': 0, 'ego': 0, 'followers': 0, 'cut_in': 0}
    t, gap, v = r.traces['t_s'], r.traces['gap_m'], r.traces['speed_mps']
    after = t >= cut['time_s'] + 20.0
    assert np.all(gap[after] >= 5.0 + 1.2 * v[after] - 0.05)       # back at the band's lower edge (its 5 cm)
    if which == 'pulse_glide':
        assert controller.mode_steps['png'] > 0


def test_a_cut_in_needs_two_lanes():
    with pytest.raises(ValueError, match='two-lane'):
        TrafficScenario(lanes=1, cut_in_at_s=10.0)
    with pytest.raises(ValueError, match='cut_in_at_s'):
        TrafficScenario(lanes=2, cut_in_at_s=-1.0)
