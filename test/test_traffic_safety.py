"""The gap band and the safety filter, proven on the project's plant: no collision, gap >= d0, whatever the
controller asks, with the lead braking at 6 m/s^2 (and at the assumed limit, 8 m/s^2) to a stop."""

import math

import numpy as np
import pytest

from hev_cruise_planner.traffic.acc import AccController
from hev_cruise_planner.traffic.actuation import command_acceleration_mps2
from hev_cruise_planner.traffic.cycles import SpeedTrace
from hev_cruise_planner.traffic.following import follow
from hev_cruise_planner.traffic.lead import LeadState, LeadVehicle
from hev_cruise_planner.traffic.safety import (
    BrakingLimits,
    GapBand,
    SafetyFilter,
    band_acceleration_limit,
    stopping_acceleration_limit,
    worst_case_min_gap_m,
)

KMH = 1 / 3.6
LIMITS = BrakingLimits()


class FullPower:
    """Asks for the engine's and the motor's full power on every step: only the filter keeps it off the lead."""

    name = 'full_power'
    target_speed_mps = 130 * KMH

    def __call__(self, measurement, lead, grade_percent, dt_s):
        return 60e3, 30e3


def brute_min_gap(gap, v, vl, a, dt, limits, h=1e-4):
    """The same worst case by explicit time stepping (exact speeds at each instant, fine grid)."""
    t = np.arange(0.0, 40.0, h)
    be, bl = limits.ego_max_decel_mps2, limits.lead_max_decel_mps2
    ve = np.where(t < dt, v + a * t, max(v + a * dt, 0.0) - be * (t - dt))
    ve = np.maximum(ve, 0.0)
    if a < 0:                                          # stopped within the first phase stays stopped
        ve[t >= (v / -a if v + a * dt < 0 else np.inf)] = 0.0
    vlt = np.maximum(vl - bl * t, 0.0)
    xe = np.concatenate(([0.0], np.cumsum(0.5 * (ve[1:] + ve[:-1]) * h)))
    xl = gap + np.concatenate(([0.0], np.cumsum(0.5 * (vlt[1:] + vlt[:-1]) * h)))
    return float(np.min(xl - xe))


@pytest.mark.parametrize('seed', range(6))
def test_worst_case_min_gap_against_time_stepping(seed):
    rng = np.random.default_rng(seed)
    limits = BrakingLimits(ego_max_decel_mps2=rng.uniform(4, 9), lead_max_decel_mps2=rng.uniform(4, 9))
    for _ in range(5):
        gap, v, vl, a = rng.uniform(0, 60), rng.uniform(0, 35), rng.uniform(0, 35), rng.uniform(-8, 3)
        exact = worst_case_min_gap_m(gap, v, vl, a, 0.1, limits)
        assert exact == pytest.approx(brute_min_gap(gap, v, vl, a, 0.1, limits), abs=2e-3)


def test_stopping_bound_is_tight():
    for gap, v, vl in [(20.0, 25.0, 20.0), (7.5, 5.0, 0.0), (15.0, 30.0, 28.0), (9.0, 8.0, 2.0)]:
        a = stopping_acceleration_limit(gap, v, vl, 0.1, 5.0, LIMITS)
        assert -LIMITS.ego_max_decel_mps2 < a < 10.0
        assert worst_case_min_gap_m(gap, v, vl, a, 0.1, LIMITS) >= 5.0
        assert worst_case_min_gap_m(gap, v, vl, a + 1e-6, 0.1, LIMITS) < 5.0
    # far enough: no bound within what the powertrain can do
    assert stopping_acceleration_limit(40.0, 30.0, 30.0, 0.1, 5.0, LIMITS) == 10.0
    # already inside: full braking is all that is left
    assert stopping_acceleration_limit(5.0, 20.0, 0.0, 0.1, 5.0, LIMITS) == -LIMITS.ego_max_decel_mps2


def test_band_bound_is_the_barrier_condition():
    band = GapBand()
    g, v, vl = 40.0, 25.0, 24.0
    a = band_acceleration_limit(g, v, vl, band, 0.4)
    e = g - band.min_gap_m(v)
    assert (vl - v) - band.min_time_gap_s * a == pytest.approx(-0.4 * e, abs=1e-12)     # de/dt = -lambda e


def test_gap_band_checks_its_numbers():
    band = GapBand()
    assert (band.min_gap_m(10.0), band.max_gap_m(10.0)) == (17.0, 35.0)
    for bad in [dict(standstill_gap_m=0.0), dict(min_time_gap_s=3.0), dict(max_time_gap_s=math.nan)]:
        with pytest.raises(ValueError):
            GapBand(**bad)
    with pytest.raises(ValueError):
        BrakingLimits(ego_max_decel_mps2=-1.0)


def test_filter_passes_or_overrides(params):
    f = SafetyFilter(params, soc_reference=0.5)
    v = 25.0
    free = f.check((60e3, 30e3), v, 0.5, None, 0.0, 0.1)
    assert not free.overridden and (free.engine_power_w, free.motor_power_w) == (60e3, 30e3)
    far = f.check((10e3, 0.0), v, 0.5, LeadState(200.0, 25.0), 0.0, 0.1)
    assert not far.overridden and far.reason == 'pass'
    close = f.check((60e3, 30e3), v, 0.5, LeadState(30.0, 20.0), 0.0, 0.1)
    assert close.overridden and close.reason in ('band', 'stopping')
    assert close.requested_accel_mps2 > close.allowed_accel_mps2
    got = command_acceleration_mps2(params, v, 0.5, close.engine_power_w, close.motor_power_w, 0.0, 0.1)
    assert got <= close.allowed_accel_mps2 + 1e-9
    assert got == pytest.approx(close.allowed_accel_mps2, abs=1e-6)        # braking: realised exactly
    none = f.check(None, v, 0.5, LeadState(30.0, 20.0), 0.0, 0.1)
    assert none.overridden and none.reason == 'no_command'


def emergency(params, controller, decel, **kw):
    trace = SpeedTrace.braking(100 * KMH, decel, 20.0, 45.0)
    v0 = 100 * KMH
    return follow(params, controller, LeadVehicle(trace), duration_s=45.0, initial_speed_mps=v0,
                  initial_gap_m=GapBand().min_gap_m(v0), **kw)


@pytest.mark.parametrize('decel', [6.0, 8.0])
@pytest.mark.parametrize('kind', ['full_power', 'acc'])
def test_lead_brakes_to_a_stop_from_100_kmh(params, kind, decel):
    """The issue's test (6 m/s^2) and the filter's assumed limit (8 m/s^2), from the band's lower edge at
    100 km/h, on the project's plant: no collision, the gap never below d0, the ego at rest behind the lead."""
    controller = FullPower() if kind == 'full_power' else AccController(params, 110 * KMH)
    r = emergency(params, controller, decel)
    gap = r.traces['gap_m']
    assert r.collisions == 0
    assert r.min_gap_m >= 5.0 and np.all(gap >= 5.0)
    assert r.traces['speed_mps'][-1] < 0.01 and r.traces['lead_speed_mps'][-1] == 0.0
    assert r.min_gap_m < 5.5                       # it did close up: the test is not won by staying away
    assert r.safety_override_fraction > 0          # the filter did brake
    brake = r.traces['brake_power_w']
    assert np.min(brake) < 0                       # with the friction brake
    if kind == 'full_power':
        assert r.override_reasons.get('pass', 0) == 0     # it never got its way near the lead


def test_lead_with_random_braking_never_closer_than_d0(params):
    """Leads that brake and accelerate at random within the assumed 8 m/s^2, behind full power."""
    rng = np.random.default_rng(7)
    for _ in range(3):
        t = np.arange(0.0, 61.0, 1.0)
        accel = rng.uniform(-8.0, 3.0, t.size - 1)
        v = [25.0]
        for a in accel:
            v.append(min(max(v[-1] + a, 0.0), 35.0))
        trace = SpeedTrace('random', t, np.array(v))
        assert trace.max_deceleration_mps2 <= 8.0
        r = follow(params, FullPower(), LeadVehicle(trace), duration_s=60.0, initial_speed_mps=25.0,
                   initial_gap_m=GapBand().min_gap_m(25.0))
        assert r.collisions == 0 and r.min_gap_m >= 5.0
