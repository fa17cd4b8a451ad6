"""The closed loop keeps to the virtual vehicle (issue 27): the hold plan closes the gap, a plan that runs away from
the virtual vehicle is refused, and the orbit's own swing that sets the band."""

import numpy as np
import pytest

from hev_cruise_planner.planning.choice import (
    RUN_AWAY_MARGIN_M,
    RUN_AWAY_SWINGS,
    hold_speed_mps,
    runs_away,
    virtual_vehicle_offsets,
)
from hev_cruise_planner.planning.hold import HOLD_STEP_S
from hev_cruise_planner.planning.outcomes import HoldReason, RejectionKind
from hev_cruise_planner.planning.receding import HorizonPlanner
from hev_cruise_planner.vehicle import pulse_cycles
from hev_cruise_planner.vehicle.road import GradeProfile

KMH = 1 / 3.6
# a long descent like the generated road piecewise_4's: 3.3 % down for 2.7 km after 200 m of flat, then 0.6 %
DESCENT = GradeProfile.from_points([0, 200, 300, 3000, 3100, 6000], [0, 0, -3.3, -3.3, -0.6, -0.6])


@pytest.fixture(scope='module')
def planner(params):
    return HorizonPlanner(params, 'free', 60.0, max_plan_iterations=400)


def test_the_orbits_swing_about_the_virtual_vehicle(params, planner):
    """ReferenceCycle.excursion_m against a fixed-step RK4 of the same cycle (the pulse at the sweet spot from v_low
    for pulse_s, then the glide): the orbit returns to the virtual vehicle after a period (its definition, to
    the cycle solver's 1e-7 relative tolerance, here in metres), and its swing agrees to 0.01 m (RK4's error at
    5 ms steps is far below; the tolerance is the sampling of the reference's period / 2000)."""
    for kmh, lo, hi in ((40, 35.0, 50.0), (60, 25.0, 40.0), (80, 22.0, 35.0)):
        c = planner.cycle(kmh * KMH)
        y, offsets = np.array([0.0, c.v_low_mps]), [0.0]
        for a, b, power in ((0.0, c.pulse_s, c.pulse_power_w), (c.pulse_s, c.period_s, 0.0)):   # split at the switch
            rhs = pulse_cycles.on_off_rhs(params, power, np.inf)
            n = int(np.ceil((b - a) / 0.005))
            dt, t = (b - a) / n, a
            for _ in range(n):
                k1 = np.array(rhs(t, y))
                k2 = np.array(rhs(t + dt / 2, y + dt / 2 * k1))
                k3 = np.array(rhs(t + dt / 2, y + dt / 2 * k2))
                k4 = np.array(rhs(t + dt, y + dt * k3))
                y, t = y + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4), t + dt
                offsets.append(y[0] - c.target_speed_mps * t)
        assert abs(offsets[-1]) < 0.05, offsets[-1]           # back on the virtual vehicle after a period
        assert abs(y[1] - c.v_low_mps) < 1e-3
        assert c.excursion_m == pytest.approx(max(offsets) - min(offsets), abs=0.01)
        assert lo < c.excursion_m < hi


def test_runs_away_is_a_band_that_cannot_ratchet():
    """Within the band (RUN_AWAY_SWINGS swings) a plan may go anywhere; beyond it, never further than the vehicle
    is now, ahead or behind."""
    swing = 30.0
    band = RUN_AWAY_SWINGS * swing
    inside = np.linspace(-band, band, 50)
    assert not runs_away(inside, 0.0, swing)
    assert runs_away(np.array([0.0, band + RUN_AWAY_MARGIN_M + 0.5]), 0.0, swing)
    assert runs_away(np.array([0.0, -band - RUN_AWAY_MARGIN_M - 0.5]), 0.0, swing)
    # 100 m ahead now (gap -100): a plan that only closes in is fine, one that gets further ahead is not
    assert not runs_away(np.linspace(100.0, 0.0, 20), -100.0, swing)
    assert runs_away(np.array([100.0, 100.0 + RUN_AWAY_MARGIN_M + 0.5, 0.0]), -100.0, swing)
    # 100 m behind (gap +100), the same the other way
    assert not runs_away(np.linspace(-100.0, 0.0, 20), 100.0, swing)
    assert runs_away(np.array([-100.0, -100.0 - RUN_AWAY_MARGIN_M - 0.5, 0.0]), 100.0, swing)


def test_hold_speed_closes_the_gap_within_the_band():
    assert hold_speed_mps(16.0, 0.0, 60.0, (5.0, 30.0)) == 16.0
    assert hold_speed_mps(16.0, 30.0, 60.0, (5.0, 30.0)) == pytest.approx(16.5)
    assert hold_speed_mps(16.0, -30.0, 60.0, (5.0, 30.0)) == pytest.approx(15.5)
    assert hold_speed_mps(16.0, 1e4, 60.0, (5.0, 30.0)) == 30.0
    assert hold_speed_mps(16.0, -1e4, 60.0, (5.0, 30.0)) == 5.0


def test_on_a_long_descent_a_plan_that_runs_ahead_is_refused_and_the_hold_closes_the_gap(planner):
    """2.3 km down the 3.3 % descent, at 19.5 m/s on the virtual vehicle with the engine off: the NLP's optimum
    coasts down the rest of the descent and would be 109 m ahead of the virtual vehicle before its end (the band,
    three of the orbit's swings, is 95 m). Such plans are how a drive on piecewise_4 ran 1.8 % fast: each put the
    return at its own end, which the next moved on. It is refused for the hold plan. 40 m ahead of the virtual
    vehicle at the target, the hold holds 40 m / 60 s below the target, so that it is back on the virtual vehicle
    over the nominal horizon (the baseline's PI on the model: its integrated speed error after the step decays as
    t e^{-t/4 s}, well below a metre after the 20 s or more of a hold)."""
    target = 60 * KMH
    preview = DESCENT.preview(2500.0, planner.preview_length_m(target) + 80.0)
    fast = planner.plan(19.5, 0.51, target, preview, 0.0, engine_on=False)
    assert fast.kind == 'hold' and fast.hold_reason is HoldReason.OFF_TARGET
    assert [r.kind for r in fast.rejected.values()] == [RejectionKind.OFF_TARGET]

    ahead = planner.plan(target, 0.51, target, preview, -40.0, engine_on=False)
    duration = ahead.hold.engine_power_w.size * HOLD_STEP_S
    assert ahead.hold.distance_m == pytest.approx((target - 40.0 / planner.horizon_s) * duration, abs=1.0)
    on = planner.plan(target, 0.51, target, preview, 0.0, engine_on=False)
    assert on.hold.distance_m == pytest.approx(target * on.hold.engine_power_w.size * HOLD_STEP_S, abs=1.0)


def test_offsets_are_measured_from_the_virtual_vehicle(planner):
    """On the flat, from the target speed on the virtual vehicle, a plan enters the orbit and ends on the virtual
    vehicle (its terminal condition, to the NLP's tolerance). Entering the orbit it swings more than the orbit does
    (it glides from the target speed first: 44.6 m against the orbit's 31.6 m), within the band of two swings."""
    target = 60 * KMH
    plan = planner.plan(target, 0.5, target, None, 0.0, engine_on=False)
    assert plan.kind == 'pulse_glide'
    offsets = virtual_vehicle_offsets(plan.plan.phases, target, 0.0)
    assert offsets[0] == pytest.approx(0.0, abs=1e-9)
    assert offsets[-1] == pytest.approx(0.0, abs=0.05)
    swing = planner.cycle(target).excursion_m
    assert swing < np.ptp(offsets) <= RUN_AWAY_SWINGS * swing
    assert not runs_away(offsets, 0.0, swing)
