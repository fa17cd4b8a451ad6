"""Free mode: a warm re-plan keeps the end of a plan that sat at its shortest horizon while the vehicle is in the
phase that plan began in (``planning.held_end``; docs/closed_loop.md, "The end kept")."""

import numpy as np
import pytest

from hev_cruise_planner.planning.held_end import AT_BOUND, held_end_s, with_held_end
from hev_cruise_planner.planning.outcomes import PlanKind
from hev_cruise_planner.planning.receding import HorizonPlanner

KMH = 1 / 3.6


def state_at(plan, t_s):
    """(speed m/s, SOC, distance m) of an NLP plan at ``t_s``, linear between its collocation points."""
    phases = plan.plan.phases
    t = np.concatenate([ph.t_s for ph in phases])
    return tuple(float(np.interp(t_s, t, np.concatenate([getattr(ph, k) for ph in phases])))
                 for k in ('speed_mps', 'soc', 'distance_m'))


def replan(planner, plan, gap_m, age_s, target, engine_on=True, elapsed_s=1.0):
    """The re-plan ``elapsed_s`` after ``plan`` (made ``gap_m`` behind the virtual vehicle, the engine on for
    ``age_s``), from where that plan puts the vehicle; (the plan, its gap)."""
    v, soc, s = state_at(plan, elapsed_s)
    gap = gap_m + plan.target_speed_mps * elapsed_s - s
    minimum = planner.min_on_s if engine_on else planner.min_off_s
    return planner.plan(v, soc, target, gap_m=gap, engine_on=engine_on,
                        first_min_s=max(0.0, minimum - age_s - elapsed_s), elapsed_s=elapsed_s), gap


def at_bound(plan):
    return plan.horizon_s <= (plan.spec.closed_loop.min_horizon_fraction + AT_BOUND) * plan.spec.horizon_s


@pytest.fixture(scope='module')
def pinned(params):
    """At 80 km/h from the target with the engine on: a cold plan (inside its horizon range), then re-plans a
    second apart from where each plan puts the vehicle, until one sits at its shortest horizon; the planner, the
    plans, that plan's gap and age, and the planner's checkpoint after it."""
    planner = HorizonPlanner(params, 'free', max_plan_iterations=400)
    target = 80 * KMH
    plans, gap, age = [planner.plan(target, 0.5, target, engine_on=True)], 0.0, 0.0
    while not at_bound(plans[-1]):
        assert len(plans) < 15 and plans[-1].kind is PlanKind.PULSE_GLIDE
        assert not plans[-1].spec.closed_loop.held_end          # an end the optimum chose is chosen again
        plan, gap = replan(planner, plans[-1], gap, age, target)
        plans.append(plan)
        age += 1.0
    return planner, plans, gap, age, planner.checkpoint()


def test_a_plan_at_its_shortest_horizon_keeps_its_end_in_the_same_phase(pinned):
    planner, plans, gap, age, checkpoint = pinned
    plan = plans[-1]
    assert len(plans) > 1 and plans[0].horizon_s > plan.horizon_s          # the cold plan was inside its range
    for elapsed in (1.0, 3.0):
        planner.restore(checkpoint)
        again, _ = replan(planner, plan, gap, age, plan.target_speed_mps, elapsed_s=elapsed)
        assert again.kind is PlanKind.PULSE_GLIDE and again.spec.closed_loop.held_end
        # the NLP's equality T = end_s, to IPOPT's constraint tolerance (1e-7 of the scaled horizon)
        assert again.horizon_s == pytest.approx(plan.horizon_s - elapsed, abs=1e-5)


def test_a_new_phase_or_target_chooses_its_horizon_again(pinned):
    planner, plans, gap, age, checkpoint = pinned
    plan = plans[-1]
    for engine_on, target in ((False, plan.target_speed_mps), (True, plan.target_speed_mps + 1.0)):
        planner.restore(checkpoint)
        other, _ = replan(planner, plan, gap, age, target, engine_on=engine_on)
        assert other.spec is None or not other.spec.closed_loop.held_end


def test_no_end_is_kept_after_a_hold_plan_nor_closer_than_the_phases_minimum(pinned):
    planner, plans, _, _, checkpoint = pinned
    last, target = checkpoint[0], plans[-1].target_speed_mps
    spec, horizon = last.spec, plans[-1].horizon_s
    assert held_end_s(spec, last, target, target, 0.0, 1.0) == pytest.approx(horizon - 1.0)
    assert held_end_s(spec, last, None, target, 0.0, 1.0) is None        # the last plan published was a hold
    assert held_end_s(spec, last, target, target, 0.0, None) is None     # a cold plan
    assert held_end_s(with_held_end(spec, True), last, target, target, 0.0, 1.0) is None   # another spec
    # the glide after the pulse needs its minimum engine-off time: an end closer than that is free again
    need = planner.min_off_s + 0.5
    assert held_end_s(spec, last, target, target, 0.5, horizon - need - 1e-6) is not None
    assert held_end_s(spec, last, target, target, 0.5, horizon - need + 1e-3) is None
