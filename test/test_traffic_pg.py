"""Pulse-and-glide in car following (traffic.pg_follower): safety, the band, fuel against the ACC, determinism.

The figures asserted are the method's (docs/traffic.md, "Pulse-and-glide behind a lead"), with tolerances from it;
the issue's fuel targets (HWFET >= 8 %, UDDS >= 5 %) are not met and are not asserted: the doc says by how much
and why.
"""

import copy
import time

import numpy as np
import pytest

from hev_cruise_planner.planning.receding import HorizonPlanner
from hev_cruise_planner.traffic.acc import AccController
from hev_cruise_planner.traffic.cycles import SpeedTrace, standard_cycle
from hev_cruise_planner.traffic.following import follow
from hev_cruise_planner.traffic.lead import LeadState, LeadVehicle
from hev_cruise_planner.traffic.pg_follower import FOLLOW, PNG, PulseGlideFollower, SpeedLimitedAcc
from hev_cruise_planner.traffic.speed_limit import SpeedLimit, read_speed_limit_csv
from hev_cruise_planner.vehicle.equivalence import kinetic_fuel_equivalent_l

KMH = 1 / 3.6
D0 = 5.0


def _saving_percent(result, baseline):
    return (1.0 - result.corrected_fuel_l_per_100km / baseline.corrected_fuel_l_per_100km) * 100.0


def _steady(kmh, duration_s, brake_at_s=None, decel=6.0):
    if brake_at_s is None:
        return SpeedTrace(f'steady {kmh:g} km/h', np.array([0.0, duration_s]), np.array([kmh * KMH] * 2))
    return SpeedTrace.braking(kmh * KMH, decel, brake_at_s, duration_s)


@pytest.mark.parametrize('kmh, brake_at_s', [(100.0, 20.0), (80.0, 60.0)])
def test_lead_brakes_at_6_to_a_stop(params, kmh, brake_at_s):
    """From 100 km/h (the issue's case: the orbit does not pay there, the ACC law follows) and from 80 km/h, where
    the car pulses and glides until the lead brakes (any orbit allowed: min_cycle_saving_percent 0): no
    collision, the gap never below d0."""
    lead = LeadVehicle(_steady(kmh, brake_at_s + kmh * KMH / 6.0 + 15.0, brake_at_s))
    f = PulseGlideFollower(params, 130 * KMH, min_cycle_saving_percent=0.0)
    r = follow(params, f, lead, duration_s=lead.trace.duration_s)
    assert r.collisions == 0 and r.min_gap_m >= D0
    assert r.traces['speed_mps'][-1] < 0.2                 # it stopped behind the lead
    if kmh == 80.0:
        assert f.mode_steps[PNG] > 0.5 * brake_at_s / 0.1   # it was pulsing and gliding before the lead braked
    assert f.mode == FOLLOW


@pytest.fixture(scope='module')
def steady80(params):
    lead = LeadVehicle(_steady(80.0, 300.0))
    f = PulseGlideFollower(params, 130 * KMH, min_cycle_saving_percent=0.0)   # the default plans from 5 % only
    return f, follow(params, f, lead, duration_s=200.0), follow(params, AccController(params, 130 * KMH), lead,
                                                                  duration_s=200.0)


def test_steady_lead_pulses_and_glides_in_the_band(params, steady80):
    f, r, acc = steady80
    st = f.stats()
    assert st['pulse_glide_fraction'] > 0.9 and st['replans'] > 1500        # 10 Hz re-plans
    assert r.collisions == 0 and r.safety_override_fraction == 0.0
    assert r.time_gap_band_fraction == 1.0
    tg = r.time_gap_s
    assert 1.2 <= tg['p5'] <= tg['p95'] <= 3.0
    # the orbit at 80 km/h saves 1.82 % on constant speed (planning.reference); the drive ends mid-cycle, so the
    # kinetic energy is put back to 80 km/h in both before comparing: within 1 point of the orbit's saving
    def put_back(res):
        return res.fuel_l + res.soc_fuel_equivalent_l + kinetic_fuel_equivalent_l(
            params, float(res.traces['speed_mps'][-1]), 80 * KMH)
    saving = (1.0 - put_back(r) / r.distance_m / (put_back(acc) / acc.distance_m)) * 100.0
    assert 0.8 <= saving <= 2.8


def test_a_plan_that_leaves_the_band_is_refused(params, steady80):
    f = PulseGlideFollower(params, 130 * KMH)
    t = np.arange(0.0, 30.0, 0.1)
    v = np.full_like(t, 22.0)
    lead = LeadState(gap_m=D0 + 2.0 * 22.0, speed_mps=22.0)
    assert f.check_band(lead, t, v, True) is None
    assert f.check_band(lead, t, v + 1.0, True) == 'band_low'      # closes 29 m in 30 s: below 1.2 s
    assert f.check_band(lead, t, v - 1.0, True) == 'band_high'
    assert f.check_band(lead, t, v - 1.0, False) is None             # a lead above the limit may leave


@pytest.fixture(scope='module')
def cycles(params):
    out = {}
    for name, duration in (('hwfet', None), ('udds', 505.0)):      # UDDS: its first 505 s (the FTP's bag 1)
        trace = standard_cycle(name)
        duration = trace.duration_s if duration is None else duration
        f = PulseGlideFollower(params, 130 * KMH)
        out[name] = (f, follow(params, f, LeadVehicle(trace), duration_s=duration),
                     follow(params, AccController(params, 130 * KMH), LeadVehicle(trace), duration_s=duration))
    return out


@pytest.mark.parametrize('name', ['hwfet', 'udds'])
def test_behind_standard_cycles(cycles, name):
    f, r, acc = cycles[name]
    assert r.collisions == 0 and r.min_gap_m >= D0
    assert r.safety_override_fraction <= 0.02
    assert r.time_gap_band_fraction >= (0.95 if name == 'hwfet' else 0.8)
    # never worse than the ACC: the follow law at the band's middle (2.1 s) follows the lead's swings more softly
    # than the ACC at 1.2 s; both end at rest, so no kinetic energy is left over
    assert _saving_percent(r, acc) >= 0.0
    # behind a lead that is the target the eco law drives and the planner is not asked (no probe: its plans fitted
    # the band on 0.4 % of HWFET's steps and cost up to a second a step, docs/traffic.md)
    assert f.stats()['plans'] == 0 and f.stats()['eco_follow_fraction'] > 0.95
    assert set(f.follow_reasons) <= {'eco', 'slow'}


def test_speed_limit_caps_the_set_speed(params, tmp_path):
    path = tmp_path / 'limits.csv'
    path.write_text('distance_m,speed_limit_kmh\n0,100\n500,50\n')
    limit = read_speed_limit_csv(str(path))
    assert limit.at(499.0) == pytest.approx(100 * KMH) and limit.ahead(400.0, 200.0) == pytest.approx(50 * KMH)
    lead = LeadVehicle(_steady(90.0, 120.0))
    for controller in (PulseGlideFollower(params, 130 * KMH, speed_limit=limit),
                       SpeedLimitedAcc(params, 130 * KMH, speed_limit=limit)):
        r = follow(params, controller, lead, duration_s=120.0, initial_speed_mps=90 * KMH)
        s, v = r.traces['distance_m'], r.traces['speed_mps']
        late = s > 500.0 + 200.0                       # past the sign and time to slow down
        assert np.any(late) and np.all(v[late] <= 50 * KMH + 0.3)
        assert r.collisions == 0


def test_free_road_speed_limit_bounds_the_pulses(params, tmp_path):
    """No lead (closed-loop --speed-limit-file alone): the follower pulses and glides around a 40 km/h set speed,
    up to 55 km/h under the 80 km/h limit and never above the 50 km/h limit after its sign (plus the plans' speed
    tolerance, SPEED_LIMIT_TOLERANCE_MPS); its saving on the cruise control, with the kinetic energy put back to
    40 km/h in both, is positive and at most the unconstrained orbit's (26.2 % at 40 km/h) plus a point."""
    from hev_cruise_planner.study.traffic import following_pair
    from hev_cruise_planner.traffic.pg_follower import SPEED_LIMIT_TOLERANCE_MPS
    path = tmp_path / 'limits.csv'
    path.write_text('distance_m,speed_limit_kmh\n0,80\n1000,50\n')
    d, r, acc = following_pair(params, None, 40 * KMH, speed_limit=read_speed_limit_csv(str(path)),
                               duration_s=150.0, initial_speed_mps=40 * KMH)
    assert d['baseline'] == 'cruise_control' and d['pulse_glide_fraction'] > 0.5
    s, v = r.traces['distance_m'], r.traces['speed_mps']
    assert v[s < 1000.0].max() > 50 * KMH + 1.0                    # the limit, not the orbit, bounds it after the sign
    assert v[s >= 1000.0].max() <= 50 * KMH + SPEED_LIMIT_TOLERANCE_MPS
    assert acc.traces['speed_mps'].max() == pytest.approx(40 * KMH, abs=1e-6)

    def put_back(res):
        return (res.fuel_l + res.soc_fuel_equivalent_l + kinetic_fuel_equivalent_l(
            params, float(res.traces['speed_mps'][-1]), 40 * KMH)) / res.distance_m
    saving = (1.0 - put_back(r) / put_back(acc)) * 100.0
    orbit = PulseGlideFollower(params, 40 * KMH).cycle_saving_percent(40 * KMH)
    assert 0.0 < saving <= orbit + 1.0


@pytest.mark.parametrize('text, where', [
    ('distance,limit\n0,50\n', 'line 1'), ('distance_m,speed_limit_kmh\n0,50\n0,60\n', 'line 3'),
    ('distance_m,speed_limit_kmh\n10,50\n', 'line 2'), ('distance_m,speed_limit_kmh\n0,-5\n', 'line 2'),
    ('distance_m,speed_limit_kmh\n0,abc\n', 'line 2'), ('distance_m,speed_limit_kmh\n', 'no speed limit')])
def test_bad_speed_limit_files(tmp_path, text, where):
    path = tmp_path / 'bad.csv'
    path.write_text(text)
    with pytest.raises(ValueError, match=where):
        read_speed_limit_csv(str(path))


def test_new_target_speed_while_driving(params):
    f = PulseGlideFollower(params, 100 * KMH)
    f.set_target_speed(60 * KMH)
    assert f.target_speed_mps == pytest.approx(60 * KMH) and f.acc.set_speed_mps == pytest.approx(60 * KMH)
    with pytest.raises(ValueError):
        f.set_target_speed(float('nan'))
    with pytest.raises(ValueError):
        PulseGlideFollower(params, 100 * KMH, plan_time_gap_s=3.5)
    assert SpeedLimit.constant(20.0).ahead(0.0, 1e4) == 20.0


def test_pg_following_is_deterministic(params):
    lead = LeadVehicle(standard_cycle('hwfet'))
    a, b = (follow(params, PulseGlideFollower(params, 130 * KMH), lead, duration_s=60.0) for _ in range(2))
    np.testing.assert_array_equal(a.traces['speed_mps'], b.traces['speed_mps'])
    assert a.fuel_l == b.fuel_l


def test_the_follow_law_lets_the_gap_float(params):
    f = PulseGlideFollower(params, 130 * KMH)
    v = 20.0
    assert f.follow_time_gap_s(v, LeadState(D0 + 2.3 * v, v)) == pytest.approx(2.3)     # inside: where it is
    assert f.follow_time_gap_s(v, LeadState(D0 + 1.3 * v, v)) == pytest.approx(1.6)     # below: the range's end
    assert f.follow_time_gap_s(v, LeadState(D0 + 2.9 * v, v)) == pytest.approx(2.55)    # 3.0 - 0.2 - d0 / v
    assert f.follow_time_gap_s(5.0, LeadState(30.0, 5.0)) == pytest.approx(1.8)         # a crawl: 3.0 - 0.2 - 1
    assert f.follow_time_gap_s(v, None) == pytest.approx(2.1)


def test_in_sumo_behind_hwfet_with_five_followers(params):
    """The follower and the ACC in the same SUMO traffic (300 s of HWFET, one lane, 5 IDM followers): nobody
    collides or brakes in an emergency, and the ego's saving is the plain harness's to within the issue's 2 points
    (the lead in SUMO is where the trace puts it, so the two drives differ by SUMO's rounding only)."""
    from hev_cruise_planner.traffic.sumo import TrafficScenario, compare, run_traffic
    trace, scenario = standard_cycle('hwfet'), TrafficScenario(lanes=1, followers=5)
    runs = [run_traffic(params, c, trace, scenario=scenario, duration_s=300.0)
            for c in (PulseGlideFollower(params, 130 * KMH), AccController(params, 130 * KMH))]
    d = compare(*runs)
    assert d['collisions'] == 0 and runs[1].collisions == 0
    assert d['emergency_braking'] == {'lead': 0, 'ego': 0, 'followers': 0}
    assert d['min_gap_m'] >= D0 and d['time_gap_band_fraction'] >= 0.95
    plain = [follow(params, c, LeadVehicle(trace), duration_s=300.0)
             for c in (PulseGlideFollower(params, 130 * KMH), AccController(params, 130 * KMH))]
    assert d['fuel_saving_percent'] == pytest.approx(_saving_percent(*plain), abs=2.0)
    assert isinstance(d['followers_fuel_change_percent'], float)


def test_a_late_plan_hands_over_to_the_acc_law(params):
    """A real-time host's deadline (max_replan_wall_s): a plan slower than it is not followed."""
    lead = LeadVehicle(_steady(80.0, 60.0))
    f = PulseGlideFollower(params, 130 * KMH, min_cycle_saving_percent=0.0, max_replan_wall_s=0.0)
    r = follow(params, f, lead, duration_s=5.0)
    assert f.mode_steps[PNG] == 0 and f.follow_reasons == {'late': 5} and r.collisions == 0


class _SlowPlanner(HorizonPlanner):
    """The real planner (real IPOPT), made late on chosen calls: a loaded host (it sleeps after planning)."""

    def __init__(self, *args, late_calls=(), delay_s=0.0, **kwargs):
        super().__init__(*args, **kwargs)
        self.calls, self.late_calls, self.delay_s = 0, set(late_calls), delay_s

    def plan(self, *args, **kwargs):
        result = super().plan(*args, **kwargs)
        self.calls += 1
        if self.calls in self.late_calls:
            time.sleep(self.delay_s)
        return result


@pytest.mark.wall_clock         # the host's deadline of 1.5 s of wall time
def test_a_late_replan_while_pulsing_hands_over_to_the_acc_law_at_that_step(params):
    """The staleness rule (docs/traffic.md): never a setpoint older than one period without the safe law having
    taken over. Behind a steady 80 km/h lead the car pulses and glides on 10 Hz re-plans; the 60th plan (made while
    pulsing: a 10 Hz re-plan) is made 2 s late for a host whose deadline is 1.5 s. At that step, one period after
    the last plan on time, the follower hands out the ACC law's command (the plan of a period before is not used),
    and it pulses and glides again once a probe is on time. On every step a plan's setpoint is handed out, that plan
    was made at most one period before."""
    planner = _SlowPlanner(params, 'free', max_plan_iterations=150, grade=False, late_calls={60}, delay_s=2.0)
    f = PulseGlideFollower(params, 130 * KMH, min_cycle_saving_percent=0.0, planner=planner, max_replan_wall_s=1.5)
    steps = []

    def controller(measurement, lead, grade, dt):
        shadow = copy.copy(f.acc)                   # the ACC law as it would command now, on its own state
        shadow.cruise = copy.copy(f.acc.cruise)
        shadow.time_gap_s = f.follow_time_gap_s(measurement.speed_mps, lead)
        expected = shadow(measurement, lead, grade, dt)
        calls, late = planner.calls, f.follow_reasons.get('late', 0)
        mode = f.mode
        command = f(measurement, lead, grade, dt)
        steps.append((measurement.t_s, mode, planner.calls > calls, f.follow_reasons.get('late', 0) > late,
                      f.mode, f._plan_t, command, expected))
        return command

    controller.name, controller.target_speed_mps = f.name, f.target_speed_mps
    r = follow(params, controller, LeadVehicle(_steady(80.0, 60.0)), duration_s=20.0)
    assert r.collisions == 0 and planner.calls > 60
    late_steps = [s for s in steps if s[3]]
    injected = [s for s in late_steps if s[1] == PNG]
    assert injected, 'the delayed re-plan was made while pulsing and gliding'
    for t, before, planned, _, after, _, command, expected in late_steps:
        assert planned and after == FOLLOW and command == expected     # the ACC law at the late step itself
    t_late = injected[0][0]
    assert any(s[4] == PNG for s in steps if s[0] > t_late)             # pulse and glide again afterwards
    for t, _, _, _, after, plan_t, _, _ in steps:
        if after == PNG:
            assert t - plan_t <= f.replan_period_s + 1e-9


def test_prepare_builds_the_first_targets_nlps_before_the_drive(params, monkeypatch):
    """The harness calls the follower's ``prepare`` before its first, timed step: behind a steady 80 km/h lead with
    every orbit allowed (the planner plans from the first step) the target's NLPs are built then, and none while
    the car drives; without it the first plan builds them. Either way the same drive, to the last bit."""
    from hev_cruise_planner.planning import receding

    events = []

    class Counted(receding.Transcription):
        def __init__(self, *args, **kwargs):
            events.append('build')
            super().__init__(*args, **kwargs)

    monkeypatch.setattr(receding, 'Transcription', Counted)

    class Host:
        """Marks when the drive's steps begin."""

        def __init__(self, follower, prepare):
            self.f, self.name, self.target_speed_mps = follower, follower.name, follower.target_speed_mps
            if prepare:
                self.prepare = follower.prepare

        def __call__(self, *args):
            if not events or events[-1] != 'step':
                events.append('step')
            return self.f(*args)

    lead = LeadVehicle(_steady(80.0, 60.0))
    runs = {}
    for prepare in (True, False):
        events.clear()
        f = PulseGlideFollower(params, 130 * KMH, min_cycle_saving_percent=0.0, follow_law='acc')
        r = follow(params, Host(f, prepare), lead, duration_s=30.0)
        first_step = events.index('step')
        runs[prepare] = (r, f, events[:first_step].count('build'), events[first_step:].count('build'))
    r, f, before, during = runs[True]
    assert before >= 2 and during == 0 and f.stats()['prepare_time_ms'] > 0.0
    assert f.stats()['pulse_glide_fraction'] > 0.5            # it did plan: pulse and glide from the first probe
    r0, f0, before0, during0 = runs[False]
    assert before0 == 0 and during0 >= 2 and f0.stats()['prepare_time_ms'] == 0.0
    for key in ('speed_mps', 'soc', 'fuel_l', 'gap_m', 'engine_power_w'):
        assert np.array_equal(r.traces[key], r0.traces[key], equal_nan=True), key
