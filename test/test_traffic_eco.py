"""The eco-following law (traffic.eco_follow) inside the pulse-and-glide follower: what it saves behind a steady lead
(against the physics' bound), the band, safety when the lead brakes at 6 m/s^2 while it pulses, the follow law
switch. Deterministic drives of seconds each (docs/traffic.md, "Eco-following")."""

import numpy as np
import pytest

from hev_cruise_planner.sim.drive import Measurement
from hev_cruise_planner.traffic.acc import AccController
from hev_cruise_planner.traffic.cycles import SpeedTrace
from hev_cruise_planner.traffic.eco_follow import GLIDE, PULSE, EcoFollowLaw
from hev_cruise_planner.traffic.following import follow
from hev_cruise_planner.traffic.lead import LeadState, LeadVehicle
from hev_cruise_planner.traffic.pg_follower import PulseGlideFollower
from hev_cruise_planner.vehicle import model
from hev_cruise_planner.vehicle.equivalence import kinetic_fuel_equivalent_l

KMH = 1 / 3.6
D0 = 5.0


def _steady(kmh, duration_s):
    return SpeedTrace(f'steady {kmh:g} km/h', np.array([0.0, duration_s]), np.array([kmh * KMH] * 2))


def test_behind_a_steady_lead_it_saves_what_the_engine_sweet_spot_allows(params):
    """Behind a steady 50 km/h lead the car pulses (engine at its best efficiency) and glides (engine off) with
    every time gap in [1.2, 3] s and no override. Its saving on the ACC (which holds 50 km/h), the end's kinetic
    energy and SOC put back, is the engine's: at most about ``1 - eta(P_cruise) / eta_max`` (21.4 % at 50 km/h),
    the speed swing's extra drag and the ACC's closing transient at the start moving it by less than 1.5 points;
    more than 90 % of it."""
    lead = LeadVehicle(_steady(50.0, 300.0))
    f = PulseGlideFollower(params, 130 * KMH)
    r = follow(params, f, lead, duration_s=150.0)
    acc = follow(params, AccController(params, 130 * KMH), lead, duration_s=150.0)
    assert f.eco_steps == 1500 and f.eco.phase_steps[PULSE] > 0 and f.eco.phase_steps[GLIDE] > 0
    assert f.eco.switches >= 6                                  # a few pulse-and-glide cycles, not chattering
    assert f.eco.switches <= 150.0 / (f.eco.min_on_s + f.eco.min_off_s) * 2
    assert r.collisions == 0 and r.safety_override_fraction == 0.0 and r.time_gap_band_fraction == 1.0

    def put_back(res):
        return (res.fuel_l + res.soc_fuel_equivalent_l + kinetic_fuel_equivalent_l(
            params, float(res.traces['speed_mps'][-1]), 50 * KMH)) / res.distance_m
    saving = (1.0 - put_back(r) / put_back(acc)) * 100.0
    cruise_engine_w = float(model.cruise_wheel_power(params, 50 * KMH)) / params.vehicle.cvt_efficiency
    bound = (1.0 - float(model.engine_efficiency(params, cruise_engine_w))
             / model.best_efficiency_point(params)[1]) * 100.0
    assert 0.9 * bound <= saving <= bound + 1.5


def test_lead_brakes_at_6_to_a_stop_while_it_pulses(params):
    """From 60 km/h, the eco law pulsing and gliding until the lead brakes at 6 m/s^2 to a stop: the safety filter
    keeps the gap above d0, no collision, the car stops."""
    lead = LeadVehicle(SpeedTrace.braking(60 * KMH, 6.0, 60.0, 60.0 + 60 * KMH / 6.0 + 15.0))
    f = PulseGlideFollower(params, 130 * KMH)
    r = follow(params, f, lead, duration_s=lead.trace.duration_s)
    assert f.eco.switches >= 4 and f.eco_steps > 500            # it was pulsing and gliding before
    assert r.collisions == 0 and r.min_gap_m >= D0
    assert r.traces['speed_mps'][-1] < 0.2


def test_where_the_planner_is_told_to_plan_the_acc_law_follows(params):
    """Behind a steady 100 km/h lead (the orbit saves nothing there) the eco law drives by default (the planner does
    not plan there); told to plan at any speed (``min_cycle_saving_percent=0``), the follower keeps the ACC law
    where the orbit saves less than 5 %, and the eco law is never asked."""
    lead = LeadVehicle(_steady(100.0, 60.0))
    f = PulseGlideFollower(params, 130 * KMH)
    r = follow(params, f, lead, duration_s=20.0)
    assert f.eco_steps == 200 and r.collisions == 0
    f = PulseGlideFollower(params, 130 * KMH, min_cycle_saving_percent=0.0)
    follow(params, f, lead, duration_s=20.0)
    assert f.eco_steps == 0


def test_the_acc_follow_law_is_todays(params):
    """``follow_law='acc'``: no eco law (the follower of before); a bad name is refused."""
    f = PulseGlideFollower(params, 130 * KMH, follow_law='acc')
    follow(params, f, LeadVehicle(_steady(50.0, 60.0)), duration_s=20.0)
    assert f.eco is None and f.eco_steps == 0
    with pytest.raises(ValueError, match='follow_law'):
        PulseGlideFollower(params, 130 * KMH, follow_law='idm')


def test_thresholds_and_the_shortest_pulse(params):
    """The thresholds lie inside the band by the margin, the upper one also keeps gap / v inside h_max; a pulse
    does not start where its shortest version would take the gap below the lower threshold."""
    law = EcoFollowLaw(params, soc_reference=0.5)
    for v in (5.0, 10.0, 20.0, 30.0):
        lo, hi = law.thresholds_m(v)
        assert lo == pytest.approx(D0 + (1.2 + law.margin_s) * v)
        assert hi <= (3.0 - law.margin_s) * v + 1e-9 and hi <= D0 + (3.0 - law.margin_s) * v + 1e-9
    lo, _ = law.thresholds_m(15.0)
    assert law.pulse_fits(lo + 40.0, 0.0, 0.5, -0.2, lo)
    assert not law.pulse_fits(lo + 1.0, 0.0, 0.5, -0.2, lo)
    with pytest.raises(ValueError, match='margin_s'):
        EcoFollowLaw(params, margin_s=1.0)
    with pytest.raises(ValueError, match='pulse_power_w'):
        EcoFollowLaw(params, pulse_power_w=-1.0)
    # gliding behind a lead at the same speed, the gap just beyond the upper threshold: the law pulses at once,
    # the engine at its sweet spot
    law.reset()
    lo, hi = law.thresholds_m(15.0)
    pe, _ = law(Measurement(t_s=0.0, distance_m=0.0, speed_mps=15.0, soc=0.5), LeadState(hi + 1.0, 15.0), 0.0, 0.1)
    assert law.phase == PULSE and pe == pytest.approx(law.pulse_power_w)
