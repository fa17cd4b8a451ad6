"""Free mode's terminal value in closed loop (ocp.terminal_value): the road beyond a plan's end priced by its grade."""

import casadi as ca
import numpy as np
import pytest

from hev_cruise_planner.kinds import Mode
from hev_cruise_planner.ocp.terminal_value import (
    baseline_fuel_rate_l_per_s,
    reference_rates_l_per_s,
    road_ahead_credit_l,
)
from hev_cruise_planner.planning import receding as H
from hev_cruise_planner.planning.horizon_defaults import HORIZON_FRACTION_RANGE
from hev_cruise_planner.vehicle.road import GradePreview

KMH = 1 / 3.6
STEP_M = 40.0


def _credit_function(params, n):
    grade, speed, ref, distance = ca.SX.sym('g', n), ca.SX.sym('v'), ca.SX.sym('r'), ca.SX.sym('d')
    credit = road_ahead_credit_l(reference_rates_l_per_s(params, grade, speed, ref), STEP_M, distance, speed)
    return ca.Function('credit', [grade, speed, ref, distance], [credit, ca.gradient(credit, distance)])


def test_the_flat_road_gets_exactly_the_old_cost(params):
    """On a flat preview the credit and its slope are exactly 0: the cost is fuel - r_ref T bit for bit (the flat
    drives' figures cannot move)."""
    f = _credit_function(params, 40)
    for distance in (0.0, 333.3, 1200.0, 5000.0):
        value, slope = f(np.zeros(40), 60 * KMH, 5.0e-4, distance)
        assert float(value) == 0.0 and float(slope) == 0.0


def test_a_climb_is_credited_at_more_than_the_orbit_and_at_most_the_baseline(params):
    """Beyond the plan's end a climb costs more per second than the flat orbit and at most what holding the target
    costs there; a steep descent less than the orbit, never below 0. The credit grows with the distance covered on a
    climb, at the reference's rate less r_ref per second at the target."""
    v, ref = 60 * KMH, 5.0e-4
    for g in (1.0, 2.0, 4.0, 6.0):
        excess = float(reference_rates_l_per_s(params, ca.DM([g]), v, ref))
        base = float(baseline_fuel_rate_l_per_s(params, v, g))
        assert 0.0 < excess <= base - ref + 1e-15, (g, excess, base)
    rates = [float(reference_rates_l_per_s(params, ca.DM([g]), v, ref)) for g in (0.0, 1.0, 2.0, 4.0)]
    assert np.all(np.diff(rates) > 0.0), rates                      # steeper: dearer
    descent = float(reference_rates_l_per_s(params, ca.DM([-4.0]), v, ref))
    assert -ref <= descent < 0.0
    f = _credit_function(params, 40)
    climb = np.full(40, 2.0)
    values = [float(f(climb, v, ref, d)[0]) for d in (200.0, 400.0, 800.0)]
    assert 0.0 < values[0] < values[1] < values[2]
    slope = float(f(climb, v, ref, 600.0)[1])                      # l per metre inside the preview
    excess = float(reference_rates_l_per_s(params, ca.DM([2.0]), v, ref))
    assert slope == pytest.approx(excess / v, rel=1e-9)
    assert float(f(-climb, v, ref, 600.0)[1]) < 0.0


def test_a_plan_on_a_climb_no_longer_stops_at_its_shortest_horizon(params):
    """The fault this value mends (docs/closed_loop.md, Method): from the target on a constant 2 % climb at 60 km/h,
    the cost fuel - r_ref T took the free horizon to its lower bound (20.5 s, half the nominal 41 s), where the glide
    planned at its end is never driven. Priced by the road ahead, the horizon is well off that bound."""
    planner = H.HorizonPlanner(params, Mode.FREE, 60.0, max_plan_iterations=3000)
    target = 60 * KMH
    r = planner.plan(target, 0.5, target, GradePreview(10.0, 0.0, np.full(300, 2.0)))
    assert r.kind == 'pulse_glide', r.rejected
    lower = HORIZON_FRACTION_RANGE[Mode.FREE][0] * r.spec.horizon_s
    assert r.horizon_s > lower + 10.0, (r.horizon_s, lower)
