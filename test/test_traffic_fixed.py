"""Fixed-mode following (traffic.fixed_follow): the ACC's speed law with the SOC pulse-and-glide split behind a lead.

What is asserted is the method's: the split at the road load is the planner's fixed-mode orbit (to the Brent
tolerance of both searches), the speed and gap are the ACC's (the split moves no wheel power), the lead braking at
6 m/s^2 to a stop leaves no collision and the gap at least d0, the SOC stays charge-sustaining (within the
planner's 1 point) and the saving behind a steady lead is the orbit's (docs/traffic.md, "Fixed mode behind a lead").
"""

import numpy as np
import pytest

from hev_cruise_planner.planning.reference import reference_cycle
from hev_cruise_planner.study.closed_loop import engine_starts
from hev_cruise_planner.traffic.acc import AccController
from hev_cruise_planner.traffic.cycles import SpeedTrace, standard_cycle
from hev_cruise_planner.traffic.fixed_follow import SOC_GLIDE, SOC_PULSE, FixedModeFollower, split_at
from hev_cruise_planner.traffic.following import follow
from hev_cruise_planner.traffic.lead import LeadVehicle
from hev_cruise_planner.vehicle import model

KMH = 1 / 3.6
D0 = 5.0
BRENT_XATOL_W = 1.0          # split_at's search tolerance (the reference's is 1e-3 W)


def _saving_percent(result, baseline):
    return (1.0 - result.corrected_fuel_l_per_100km / baseline.corrected_fuel_l_per_100km) * 100.0


def _steady(kmh, duration_s):
    return SpeedTrace(f'steady {kmh:g} km/h', np.array([0.0, duration_s]), np.array([kmh * KMH] * 2))


@pytest.mark.parametrize('kmh', [20.0, 30.0, 40.0, 45.0])
def test_the_split_at_the_road_load_is_the_planners_fixed_mode_orbit(params, kmh):
    v = kmh * KMH
    orbit = reference_cycle(params, 'fixed', v)
    pulse_w, rate, direct = split_at(params, v, float(model.cruise_wheel_power(params, v)))
    # both minimise the same fuel per second over the pulse power: the argmin within the searches' tolerance, the
    # minimum (flat there) to far less; the start penalty over the same SOC-swing period
    assert abs(pulse_w - orbit.pulse_power_w) <= 3 * BRENT_XATOL_W
    assert rate == pytest.approx(orbit.rate_l_per_s, rel=1e-6)
    assert direct == pytest.approx(orbit.cs_rate_l_per_s, rel=1e-9)
    assert (rate < direct) == orbit.pays                 # 20-40 km/h pays, 45 km/h does not (break-even 41 km/h)


@pytest.fixture(scope='module')
def steady30(params):
    lead = LeadVehicle(_steady(30.0, 400.0))
    f = FixedModeFollower(params, 130 * KMH)
    return (f, follow(params, f, lead, duration_s=300.0),
            follow(params, AccController(params, 130 * KMH), lead, duration_s=300.0))


def test_behind_a_steady_lead_the_saving_is_the_orbits_and_the_soc_is_sustained(params, steady30):
    f, r, acc = steady30
    assert r.collisions == 0 and r.safety_override_fraction == 0.0 and r.time_gap_band_fraction == 1.0
    soc = np.asarray(r.traces['soc'])
    # charge-sustaining: within the planner's SOC_SUSTAIN_BAND (1 point) of the start all along, not only at the end
    assert np.max(np.abs(soc - soc[0])) <= 0.01
    st = f.stats()
    assert st['pulse_glide_fraction'] > 0.9 and f.mode_steps[SOC_PULSE] > 0 and f.mode_steps[SOC_GLIDE] > 0
    # the orbit's saving on constant speed, without its start penalty (the plant charges none); the drive ends
    # part-way through a cycle, whose SOC swing (at most 1.6 points) the SOC equivalence values at the sweet spot
    # rather than at the pulse's cost: a point at most over 300 s (about 8 cycles of 38 s)
    v = 30.0 * KMH
    orbit = reference_cycle(params, 'fixed', v)
    orbit_saving = (1.0 - orbit.fuel_l_per_100km / model.constant_speed_fuel(params, v)[1]) * 100.0
    assert abs(_saving_percent(r, acc) - orbit_saving) <= 1.0
    # about one start per orbit period (the ACC starts once)
    assert abs(engine_starts(r.traces['engine_power_w']) - 300.0 / orbit.period_s) <= 2


@pytest.mark.parametrize('kmh, brake_at_s', [(100.0, 20.0), (35.0, 120.0)])
def test_lead_brakes_at_6_to_a_stop(params, kmh, brake_at_s):
    """From 100 km/h (the issue's case: above break-even, the ACC's own split) and from 35 km/h, where the car is
    in SOC pulse and glide when the lead brakes: no collision, the gap never below d0, the car at rest."""
    trace = SpeedTrace.braking(kmh * KMH, 6.0, brake_at_s, brake_at_s + kmh * KMH / 6.0 + 15.0)
    f = FixedModeFollower(params, 130 * KMH)
    r = follow(params, f, LeadVehicle(trace), duration_s=trace.duration_s)
    assert r.collisions == 0 and r.min_gap_m >= D0
    assert r.traces['speed_mps'][-1] < 0.2
    if kmh == 35.0:
        assert f.stats()['pulse_glide_fraction'] > 0.8


def test_behind_hwfet_the_speed_and_gap_are_the_accs(params):
    trace = standard_cycle('hwfet')
    f = FixedModeFollower(params, 130 * KMH)
    r = follow(params, f, LeadVehicle(trace), duration_s=trace.duration_s)
    acc = follow(params, AccController(params, 130 * KMH), LeadVehicle(trace), duration_s=trace.duration_s)
    # the split re-divides the ACC's wheel power between engine and motor and moves none of it
    assert np.max(np.abs(r.traces['speed_mps'] - acc.traces['speed_mps'])) <= 1e-9
    assert np.nanmax(np.abs(r.traces['gap_m'] - acc.traces['gap_m'])) <= 1e-6
    assert r.collisions == 0 and r.min_gap_m >= D0 and r.time_gap_band_fraction >= 0.95
    assert r.safety_override_fraction == acc.safety_override_fraction


def test_bad_arguments(params):
    with pytest.raises(ValueError, match='soc_swing'):
        FixedModeFollower(params, 30 * KMH, soc_swing=0.0)
    with pytest.raises(ValueError, match='start_penalty_l'):
        FixedModeFollower(params, 30 * KMH, start_penalty_l=float('nan'))
