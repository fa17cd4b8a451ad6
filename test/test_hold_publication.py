"""What a hold plan publishes (hev_cruise_planner.planning.hold.HoldCandidate.first_step, HorizonPlan.resample):
its first HOLD_STEP_S is the baseline cruise control asked every setpoint period, the baseline's own drive from
the same state, and the rest the candidate's steps."""

import numpy as np
import pytest

from hev_cruise_planner.planning import hold
from hev_cruise_planner.planning.controller import HorizonController
from hev_cruise_planner.planning.outcomes import HoldReason, PlanKind
from hev_cruise_planner.planning.receding import HorizonPlanner
from hev_cruise_planner.sim.baseline import BaselineCruiseController
from hev_cruise_planner.sim.drive import drive
from hev_cruise_planner.vehicle.road import GradePreview

KMH = 1 / 3.6


def _baseline_second(params, start, period_s):
    """The baseline's drive of one HOLD_STEP_S from the hold's start (its integral too), its plant stepped every
    period_s: (traces, the integral at the end)."""
    ctrl = BaselineCruiseController(params, start.target_speed_mps, soc_reference=start.soc_reference)
    ctrl.integral_m = start.integral_m
    traces = drive(params, ctrl, duration_s=hold.HOLD_STEP_S, initial_speed_mps=start.speed_mps, soc0=start.soc,
                   road=start.road, step_s=period_s).traces
    return traces, ctrl.integral_m


@pytest.mark.parametrize('period_s', [0.1, 0.25])
@pytest.mark.parametrize('hilly, integral_m', [(False, 0.0), (True, 0.0), (True, -1.5)])
def test_the_first_step_is_the_baselines_drive_to_the_last_bit(params, period_s, hilly, integral_m):
    """From 54 km/h towards 58, the SOC off its reference, on the flat and on +-3 % hills, the cruise control's
    integral 0 or carried: the powers, speeds, SOC and integral of the first step equal the drive harness's
    baseline over the same second, to the last bit."""
    grade = GradePreview(10.0, 0.0, 3.0 * np.sin(np.arange(200) * 0.1)) if hilly else None
    candidate = hold.hold_candidate(params, 54 * KMH, 0.53, 58 * KMH, 0.5, 60.0, grade, True, integral_m)
    assert (candidate.start.road is not None) == hilly and candidate.start.integral_m == integral_m
    first = candidate.first_step(period_s)
    tr, integral_end = _baseline_second(params, candidate.start, period_s)
    assert first.shape == (5, tr['engine_power_w'].size)
    assert first[4, -1] == integral_end
    np.testing.assert_array_equal(first[0], tr['engine_power_w'])
    np.testing.assert_array_equal(first[1], tr['motor_power_w'] + tr['brake_power_w'])
    np.testing.assert_array_equal(first[2], tr['speed_mps'][:-1])
    np.testing.assert_array_equal(first[3], tr['soc'][:-1])
    assert first[0, 0] == candidate.engine_power_w[0]        # the same first command, then the law at the period
    assert not np.all(first[0] == first[0, 0])


def test_a_hold_plan_publishes_its_first_step_then_its_candidates_steps(params):
    """Fixed mode above its break-even speed holds (the cycle does not pay). Resampled every 0.1 s, the plan's
    first second is first_step's and the rest the candidate's 1 s steps; resampled every HOLD_STEP_S or more,
    the candidate's steps alone."""
    planner = HorizonPlanner(params, 'fixed', 60.0)
    result = planner.plan(61 * KMH, 0.55, 60 * KMH, None, 0.0, soc_reference=0.5)
    assert result.kind is PlanKind.HOLD and result.hold_reason is HoldReason.CYCLE_DOES_NOT_PAY
    h = result.hold
    fine = result.resample(0.1)
    first = h.first_step(0.1)
    m = first.shape[1]
    assert m == 10 and fine['t_s'].size == 10 * h.engine_power_w.size + 1
    for row, key in enumerate(('engine_power_w', 'motor_power_w', 'speed_mps', 'soc')):
        np.testing.assert_array_equal(fine[key][:m], first[row])
        coarse = getattr(h, key if row < 2 else ('speed_mps', 'soc')[row - 2])
        np.testing.assert_array_equal(fine[key][m:], coarse[np.minimum(np.arange(m, fine['t_s'].size) // 10,
                                                                       coarse.size - 1)])
    assert not np.array_equal(fine['motor_power_w'][:m], np.full(m, h.motor_power_w[0]))
    whole = result.resample(hold.HOLD_STEP_S)
    np.testing.assert_array_equal(whole['engine_power_w'][:-1], h.engine_power_w)
    assert h.first_step(hold.HOLD_STEP_S) is None


def test_a_drive_that_holds_runs_one_cruise_control(params):
    """Fixed mode at 60 km/h on the flat, re-planned every second (the 0.1 s setpoints): every plan holds, and
    each starts its cruise control at the integral the previous plan's first step reached (the first at 0), so
    that the vehicle runs one controller across re-plans, not a new one each second."""
    ctrl = HorizonController(HorizonPlanner(params, 'fixed', 60.0), 60 * KMH)
    drive(params, ctrl, duration_s=8.0, initial_speed_mps=58 * KMH, soc0=0.5, replan_period_s=1.0)
    assert len(ctrl.plans) == 8 and all(p.kind is PlanKind.HOLD for p in ctrl.plans)
    starts = [p.hold.start.integral_m for p in ctrl.plans]
    assert starts[0] == 0.0 and starts[1] != 0.0
    assert starts[1:] == [p.hold.first_step(0.1)[4, -1] for p in ctrl.plans[:-1]]
