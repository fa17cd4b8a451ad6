"""Fixed mode's charge-sustaining rules in the closed loop's choice (issue 27, planning.sustain): the hold plan is the
baseline's own law (it sustains the drive's SOC, not the plan's terminal SOC), and a plan that leaves the SOC
further from the drive's than the hold plan does is not driven."""

import numpy as np
import pytest

from hev_cruise_planner.kinds import Mode
from hev_cruise_planner.ocp.problem import PhaseTrajectory
from hev_cruise_planner.planning.controller import HorizonController
from hev_cruise_planner.planning.hold import HoldCandidate
from hev_cruise_planner.planning.horizon_defaults import SOC_SUSTAIN_BAND
from hev_cruise_planner.planning.outcomes import HoldReason, PlanKind
from hev_cruise_planner.planning.receding import HorizonPlanner
from hev_cruise_planner.planning.sustain import (
    SOC_RETURN_CHECK_S,
    SOC_RETURN_TOL,
    hold_soc_at,
    hold_soc_reference,
    soc_at,
    strays,
)
from hev_cruise_planner.sim.baseline import BaselineCruiseController
from hev_cruise_planner.sim.drive import drive
from hev_cruise_planner.vehicle.equivalence import soc_fuel_equivalent_l
from hev_cruise_planner.vehicle.road import GradeProfile

KMH = 1 / 3.6


def _phase(t, soc):
    t, soc = np.asarray(t, dtype=float), np.asarray(soc, dtype=float)
    zeros = np.zeros(t.size)
    return PhaseTrajectory(t, 11.0 * t, np.full(t.size, 11.0), soc, zeros, zeros)


def _hold(soc_per_step, step_s=1.0):
    soc = np.asarray(soc_per_step, dtype=float)
    n = soc.size - 1
    return HoldCandidate(step_s, np.zeros(n), np.zeros(n), 0.0, 11.0 * n * step_s, 11.0, float(soc[-1]), 0,
                         np.full(n, 11.0), soc[:-1])


def test_the_hold_sustains_the_drives_soc_in_fixed_mode_only():
    assert hold_soc_reference(Mode.FIXED, 0.5, 0.492) == 0.5
    assert hold_soc_reference(Mode.FREE, 0.5, 0.492) == 0.492


def test_soc_at_interpolates_plan_and_hold():
    phases = [_phase([0, 5], [0.52, 0.51]), _phase([5, 20], [0.51, 0.49])]
    assert soc_at(2.5, phases) == pytest.approx(0.515)
    assert soc_at(12.5, phases) == pytest.approx(0.50)
    assert soc_at(100.0, phases) == pytest.approx(0.49)
    hold = _hold(np.linspace(0.52, 0.50, 21))          # 20 steps of 1 s, final SOC 0.50
    assert hold_soc_at(10.0, hold) == pytest.approx(0.51)
    assert hold_soc_at(20.0, hold) == pytest.approx(0.50)
    assert hold_soc_at(50.0, hold) == pytest.approx(0.50)


def test_a_plan_that_puts_off_the_return_is_refused_one_that_returns_is_not():
    """2 points above the drive's SOC, the hold plan returns 0.1 point in 10 s; a plan that keeps the SOC (an engine
    held at the road load, its glide at the end) is refused, one that returns faster is not; within the band,
    and in free mode, no plan is refused; below the reference the same with the signs turned."""
    ref, now = 0.5, 0.52
    hold = _hold(np.linspace(now, now - 0.006, 61))     # 60 s, 0.1 point every 10 s
    kept = [_phase([0, 30, 60], [now, now, ref - 0.008])]
    faster = [_phase([0, 30, 60], [now, now - 0.01, ref - 0.008])]
    refuse, planned, held = strays(Mode.FIXED, now, ref, kept, hold)
    assert refuse and planned == pytest.approx(now) and held == pytest.approx(now - 0.001)
    assert not strays(Mode.FIXED, now, ref, faster, hold)[0]
    assert not strays(Mode.FREE, now, ref, kept, hold)[0]
    inside = ref + 0.9 * SOC_SUSTAIN_BAND
    assert not strays(Mode.FIXED, inside, ref, [_phase([0, 60], [inside, inside])], _hold([inside - 0.001] * 61))[0]
    # just within the tolerance of the hold's SOC: not refused
    close = [_phase([0, SOC_RETURN_CHECK_S, 60], [now, now - 0.001 + 0.5 * SOC_RETURN_TOL, ref])]
    assert not strays(Mode.FIXED, now, ref, close, hold)[0]
    low = 0.47
    drained = _hold(np.linspace(low, low + 0.006, 61))
    assert strays(Mode.FIXED, low, ref, [_phase([0, 60], [low, low])], drained)[0]
    assert not strays(Mode.FIXED, low, ref, [_phase([0, 60], [low, low + 0.02])], drained)[0]


@pytest.fixture(scope='module')
def fixed_planner_40(params):
    return HorizonPlanner(params, 'fixed', 60.0, max_plan_iterations=400)


def test_the_fixed_mode_hold_plan_is_the_baseline_law_at_the_drives_soc(params, fixed_planner_40):
    """On a flat road at the target and the drive's SOC, the baseline cruise control is constant-speed cruising:
    no motor power, the SOC kept. The hold candidate of a fixed-mode plan is the same (before, it sustained the
    plan's terminal SOC, 0.8 points below the drive's at 40 km/h, and its motor assisted with 0.8 kW)."""
    target = 40 * KMH
    plan = fixed_planner_40.plan(target, 0.5, target, None, 0.0, soc_reference=0.5)
    hold = plan.hold
    assert abs(float(hold.motor_power_w[0])) < 1e-6
    assert hold.final_soc == pytest.approx(0.5, abs=1e-9)
    assert plan.kind in (PlanKind.PULSE_GLIDE, PlanKind.HOLD)


def test_a_fixed_mode_drive_that_holds_throughout_is_the_baseline(params, fixed_planner_40):
    """A 4 % climb at 40 km/h: the fixed-mode cycle does not pay, every re-plan holds. The drive is then the
    baseline's: the SOC within 1e-4 of the start and of the baseline's (before, the hold plans spent 0.4 points in
    30 s towards the plans' terminal SOC), and the fuel with the SOC's equivalent within 0.1 % of the baseline's
    (the hold plan's law is sampled every HOLD_STEP_S = 1 s, the baseline's every 0.1 s step)."""
    target = 40 * KMH
    road = GradeProfile.from_points([0.0, 50.0, 100.0, 5000.0], [0.0, 0.0, 4.0, 4.0])
    ctrl = HorizonController(fixed_planner_40, target)
    common = dict(duration_s=30.0, initial_speed_mps=target, soc0=0.5, road=road)
    r = drive(params, ctrl, replan_period_s=3.0, **common)
    b = drive(params, BaselineCruiseController(params, target), **common)
    assert all(p.kind is PlanKind.HOLD for p in ctrl.plans)
    assert all(p.hold_reason is not HoldReason.SOC_AWAY for p in ctrl.plans)
    assert abs(r.soc_final - 0.5) < 1e-4 and abs(r.soc_final - b.soc_final) < 1e-4

    def corrected(d):
        return d.fuel_l + soc_fuel_equivalent_l(params, 0.5, d.soc_final, d.distance_m / d.duration_s)
    assert corrected(r) == pytest.approx(corrected(b), rel=1e-3)
