"""Forward simulation (its Dormand-Prince fast path and CVODES) against the independent SciPy reference
(reference_sim.py), and the fast on/off cycle against Runge-Kutta shooting: two implementations of the same
physics must agree."""

import numpy as np
import pytest
from reference_sim import forward_simulate_scipy

from hev_cruise_planner.ocp import forward_sim, guesses
from hev_cruise_planner.ocp.forward_sim import forward_simulate
from hev_cruise_planner.planning.periodic import CruisePlanner
from hev_cruise_planner.vehicle import model, pulse_cycles


@pytest.mark.parametrize('mode, speed_kmh', [('free', 20), ('free', 80), ('fixed', 20), ('fixed', 40)])
def test_cvodes_and_scipy_agree(solved, params, mode, speed_kmh):
    phases = solved(mode, speed_kmh).phases
    fast, ref = forward_simulate(params, phases), forward_simulate_scipy(params, phases)
    assert fast.fuel_l == pytest.approx(ref.fuel_l, rel=1e-9)
    assert fast.final_speed_mps == pytest.approx(ref.final_speed_mps, abs=1e-8)
    assert fast.final_soc == pytest.approx(ref.final_soc, abs=1e-11)
    assert fast.distance_m == pytest.approx(ref.distance_m, rel=1e-9)   # CVODES: global error ~1e-10


@pytest.mark.parametrize('mode, speed_kmh', [('free', 20), ('free', 80), ('fixed', 20), ('fixed', 40)])
def test_fast_path_agrees_with_cvodes(solved, params, mode, speed_kmh):
    """The fixed-step fast path is used here (its error estimate is small) and matches CVODES."""
    phases = solved(mode, speed_kmh).phases
    fast = forward_sim._forward_simulate_fast(params, phases)
    assert fast is not None
    cvodes = forward_simulate(params, phases, rtol=1e-12)          # not the default tolerance: CVODES
    assert fast.fuel_l == pytest.approx(cvodes.fuel_l, rel=1e-9)
    assert fast.final_speed_mps == pytest.approx(cvodes.final_speed_mps, abs=1e-8)
    assert fast.final_soc == pytest.approx(cvodes.final_soc, abs=1e-11)


def test_fast_path_declines_when_its_estimate_is_large(solved, params):
    """With too few steps the estimate exceeds FAST_SIM_TOL and forward_simulate falls back to CVODES."""
    phases = solved('free', 20).phases
    y = np.array([0.0, phases[0].speed_mps[0], phases[0].soc[0], 0.0])
    err = np.zeros(4)
    for ph in phases:
        end, est = forward_sim._dopri_phase_function(params, ph.t_s.size, 2)(
            y, ph.t_s[-1] - ph.t_s[0], ph.engine_power_w, ph.motor_power_w)
        y, err = np.asarray(end).ravel(), err + np.asarray(est).ravel()
    assert err[3] > forward_sim.FAST_SIM_TOL['fuel'] * y[3]          # 2 steps per phase: too coarse
    reference = forward_simulate_scipy(params, phases)
    assert abs(y[3] - reference.fuel_l) <= err[3] + 1e-12              # and the estimate bounds its error


@pytest.fixture(scope='module')
def capped_plans(params):
    """First requests at free 10 and 17 km/h from the mechanism's starts alone (a planner of its own, so the plans
    do not depend on what the session's planners solved before)."""
    planner = CruisePlanner(params, mode='free', seed_speeds_kmh=())
    return {kmh: planner.solve(kmh / 3.6, 0.5, warm_start=False) for kmh in (10, 17)}


@pytest.mark.parametrize('speed_kmh', [10, 17])
def test_fast_path_refines_the_capped_pulse(capped_plans, params, speed_kmh):
    """At free 10 and 17 km/h (the CVT-ratio cap kinks the pulse's engine power) 12 steps a phase estimate an
    error above FAST_SIM_TOL; the fast path integrates the phases over their share again in more steps, and
    that result is used: it matches CVODES within the tolerances the fast path is held to at 20-80 km/h, and
    its estimate bounds its error against the independent SciPy reference."""
    phases = capped_plans[speed_kmh].phases
    coarse = forward_sim._integrate_fast(params, phases, [forward_sim.FAST_SIM_STEPS] * len(phases))
    assert coarse is not None
    y, err, each = coarse
    assert forward_sim._excess(err, y[3], phases[0].speed_mps[0], 1.0) > 1.0       # 12 steps: too coarse here
    fast = forward_sim._forward_simulate_fast(params, phases)
    assert fast is not None                                                       # refined, not CVODES
    cvodes = forward_simulate(params, phases, rtol=1e-12)
    assert fast.fuel_l == pytest.approx(cvodes.fuel_l, rel=1e-9)
    assert fast.final_speed_mps == pytest.approx(cvodes.final_speed_mps, abs=1e-8)
    assert fast.final_soc == pytest.approx(cvodes.final_soc, abs=1e-11)
    steps = [forward_sim._refined_steps(forward_sim._excess(e, y[3], phases[0].speed_mps[0], 1.0 / len(phases)))
             for e in each]
    assert max(steps) > forward_sim.FAST_SIM_STEPS
    y_fine, err_fine, _ = forward_sim._integrate_fast(params, phases, steps)
    reference = forward_simulate_scipy(params, phases)
    assert abs(y_fine[3] - reference.fuel_l) <= err_fine[3] + 1e-12
    assert abs(y_fine[1] - reference.final_speed_mps) <= err_fine[1] + 1e-9


def test_refined_steps():
    """Within its share a phase keeps FAST_SIM_STEPS; above it, the fewest doublings whose estimate (4th power
    of the step) is predicted at a quarter of the share; never more than FAST_SIM_MAX_STEPS."""
    base = forward_sim.FAST_SIM_STEPS
    assert forward_sim._refined_steps(1.0) == base
    assert forward_sim._refined_steps(4.0) == 2 * base            # 4 / 16 = 0.25
    assert forward_sim._refined_steps(4.1) == 4 * base
    assert forward_sim._refined_steps(1e12) == forward_sim.FAST_SIM_MAX_STEPS
    assert forward_sim._excess(np.zeros(4), 0.0, 1.0, 1.0) == 0.0
    assert forward_sim._excess(np.array([0.0, 0.0, 0.0, 1e-15]), 0.0, 1.0, 1.0) == np.inf   # no fuel to be relative to


def test_simulation_detects_a_wrong_plan(solved, params):
    phases = solved('free', 20).phases
    import copy
    bad = copy.deepcopy(phases)
    bad[0].engine_power_w = bad[0].engine_power_w * 1.01      # 1 % more pulse power than planned
    fs = forward_simulate(params, bad)
    # the fuel follows the (perturbed) engine power, but the vehicle no longer ends where the plan says
    assert fs.terminal_speed_error_mps > 1e-2
    assert fs.distance_m - bad[-1].distance_m[-1] > 0.1


@pytest.mark.parametrize('speed_kmh', [14, 20, 60, 100])
def test_semi_analytic_cycle_matches_shooting(params, speed_kmh):
    v = speed_kmh / 3.6
    power = model.best_efficiency_point(params)[0]
    fast = pulse_cycles.OnOffCycle(params, power).solve(v, 20.0)
    shot = pulse_cycles.shoot_on_off_cycle(params, v, 20.0, power)
    assert fast is not None and shot is not None
    assert fast[0] == pytest.approx(shot[0], abs=1e-7)        # v_low = v(0)
    assert fast[2] == pytest.approx(shot[1], abs=1e-7)        # pulse length
    assert 0 < fast[3] < model.constant_speed_fuel(params, v)[1]


def test_guess_states_are_consistent(params):
    from hev_cruise_planner.ocp.problem import pulse_glide_spec
    spec = pulse_glide_spec('free', 20.0)
    guess = guesses.speed_pulse_and_glide(params, spec, 30 / 3.6, 0.5)
    assert guess[0].speed_mps[0] == pytest.approx(guess[-1].speed_mps[-1], abs=1e-6)   # periodic
    assert guess[-1].distance_m[-1] == pytest.approx(30 / 3.6 * 20.0, rel=1e-6)        # mean speed
    assert np.all(guess[-1].engine_power_w == 0.0)                                      # glide
