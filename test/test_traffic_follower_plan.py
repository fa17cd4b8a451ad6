"""The follower's step as a published plan (traffic.follower_plan): pure core, real IPOPT."""

import math

import numpy as np
import pytest

from hev_cruise_planner.sim.drive import Measurement
from hev_cruise_planner.traffic.actuation import command_acceleration_mps2
from hev_cruise_planner.traffic.follower_plan import PLAN_KEYS, PlanningFollower
from hev_cruise_planner.traffic.lead import LeadState
from hev_cruise_planner.traffic.pg_follower import FOLLOW, PNG, predicted_gap_m
from hev_cruise_planner.vehicle.loader import load_params

KMH = 1 / 3.6
PARAMS = load_params()


def test_pulse_and_glide_plan_carries_its_predicted_gap():
    # a steady 80 km/h lead in the middle of the band, every orbit allowed (as test_traffic_pg's steady lead)
    f = PlanningFollower(PARAMS, 130 * KMH, min_cycle_saving_percent=0.0)
    v = 80 * KMH
    lead = LeadState(gap_m=5.0 + 2.1 * v, speed_mps=v)
    out = None
    for k in range(30):                      # the first probe may refuse (band margin); it probes every 1 s
        t = 0.1 * k
        out = f.plan_step(Measurement(t, v * t, v, 0.5), LeadState(lead.gap_m, v), 0.0, 0.1)
        if f.mode == PNG:
            break
    assert f.mode == PNG and f.last_reason is None
    assert set(out) == set(PLAN_KEYS) and out['t_s'].size > 100          # the rest of a plan of tens of seconds
    assert np.allclose(np.diff(out['t_s']), 0.1)
    assert out['speed_mps'][0] == pytest.approx(v, abs=1e-6)
    # the gap is the lead at constant speed against the plan's own distance
    gap, _ = predicted_gap_m(lead, out['t_s'], out['speed_mps'])
    assert np.allclose(out['gap_m'], gap, atol=1e-9)
    assert np.all(out['gap_m'] >= 5.0 + 1.2 * out['speed_mps'])         # in the band, as the check demands
    # the command the follower gives now is the plan's first sample
    cmd = f(Measurement(t, v * t, v, 0.5), lead, 0.0, 0.1)
    assert f.mode == PNG and cmd[0] == pytest.approx(out['engine_power_w'][0], abs=1e-3)


def test_following_plan_is_the_acc_command_held_for_a_period():
    f = PlanningFollower(PARAMS, 130 * KMH)                # behind a lead that is the target the eco law follows
    v, soc = 20.0, 0.5
    lead = LeadState(gap_m=30.0, speed_mps=18.0)          # closer than the plan's 2.1 s and slower: it brakes
    out = f.plan_step(Measurement(0.0, 0.0, v, soc), lead, 0.0, 0.1)
    assert f.mode == FOLLOW and f.last_reason == 'eco' and f.plans == 0     # no plan asked
    assert out['t_s'].tolist() == [0.0, 0.1]
    assert out['engine_power_w'][0] == out['engine_power_w'][1] and out['motor_power_w'][0] == out['motor_power_w'][1]
    a = command_acceleration_mps2(PARAMS, v, soc, out['engine_power_w'][0], out['motor_power_w'][0], 0.0, 0.1)
    assert a < 0 and out['speed_mps'][1] == pytest.approx(v + 0.1 * a)
    assert out['gap_m'][0] == 30.0
    assert out['gap_m'][1] == pytest.approx(30.0 + (18.0 - v) * 0.1 - 0.5 * a * 0.01)
    assert all(np.all(np.isfinite(out[k])) for k in PLAN_KEYS)
    # no lead: the gap is not a number, the rest is a plan
    out = f.plan_step(Measurement(0.1, 2.0, v, soc), None, 0.0, 0.1)
    assert np.all(np.isnan(out['gap_m'])) and all(np.all(np.isfinite(out[k])) for k in PLAN_KEYS if k != 'gap_m')
    assert not math.isnan(out['speed_mps'][1])
