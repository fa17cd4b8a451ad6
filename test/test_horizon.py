"""The closed-loop problem family (problem.horizon_spec, its transcription) and the HorizonPlanner."""

import numpy as np
import pytest
from reference_sim import forward_simulate_scipy

from hev_cruise_planner.ocp.closed_loop_starts import mechanism_start, shifted_start_sources
from hev_cruise_planner.ocp.forward_sim import (
    VERIFY_FUEL_REL_TOL,
    VERIFY_SOC_TOL,
    VERIFY_SPEED_REL_TOL,
    confirm,
    forward_simulate,
)
from hev_cruise_planner.ocp.problem import (
    CLOSED_LOOP_PARAMETERS,
    REGEN_SPEED_BAND,
    ProblemSpec,
    horizon_spec,
    pulse_glide_spec,
    two_phase_spec,
)
from hev_cruise_planner.ocp.transcription import Transcription
from hev_cruise_planner.planning import receding as H
from hev_cruise_planner.planning import reference
from hev_cruise_planner.planning.controller import HorizonController, engine_state
from hev_cruise_planner.planning.horizon_defaults import CURRENT_PHASE_MIN_S, DEFAULT_PLAN_ITERATIONS, SOC_PLAN_BAND
from hev_cruise_planner.planning.plan import ENGINE_ON_THRESHOLD_W
from hev_cruise_planner.vehicle import model
from hev_cruise_planner.vehicle.equivalence import corrected_fuel_l, kinetic_fuel_equivalent_l
from hev_cruise_planner.vehicle.road import GradePreview, rolling_hills

KMH = 1 / 3.6


@pytest.fixture(scope='module')
def free_planner(params):
    planner = H.HorizonPlanner(params, 'free', 60.0, max_wall_time_s=30.0)   # no outcome depends on the load
    planner.prepare(60 * KMH)
    return planner


@pytest.fixture(scope='module')
def budgeted_planner(params):
    planner = H.HorizonPlanner(params, 'free', 60.0, max_plan_iterations=DEFAULT_PLAN_ITERATIONS)
    planner.prepare(60 * KMH)
    return planner


@pytest.fixture(scope='module')
def fixed_planner(params):
    return H.HorizonPlanner(params, 'fixed', 60.0, grade=False, max_wall_time_s=30.0)


# --- the family --------------------------------------------------------------------------------------------

def test_horizon_spec_structure_and_the_paper_specs_untouched():
    on = horizon_spec('free', 80.0, 2, engine_on=True, min_on_s=2.0, min_off_s=3.0)
    off = horizon_spec('free', 80.0, 2, engine_on=False, min_on_s=2.0, min_off_s=3.0)
    assert [ph.engine_off for ph in on.phases] == [False, True, False, True]
    assert [ph.engine_off for ph in off.phases] == [True, False, True, False, True]
    assert [ph.min_duration_s for ph in off.phases] == [0.0, 2.0, 3.0, 2.0, 3.0]   # the current phase: 0 + parameter
    assert on.closed_loop.engine_starts(on) == 1 and off.closed_loop.engine_starts(off) == 2
    fixed = horizon_spec('fixed', 100.0, 1, engine_on=False, transient=True)
    assert fixed.phases[0].free_speed and fixed.closed_loop.current_phase == 1
    for spec in (two_phase_spec('free', 20.0), pulse_glide_spec('fixed', 100.0)):
        assert spec.closed_loop is None and all(ph.min_duration_s is None and not ph.free_speed for ph in spec.phases)
    with pytest.raises(ValueError):
        horizon_spec('free', 10.0, 3, engine_on=False, min_on_s=10.0, min_off_s=10.0)     # cannot fit 2 x horizon
    with pytest.raises(ValueError):
        horizon_spec('free', 60.0, 1, engine_on=False, transient=True)
    with pytest.raises(ValueError):
        ProblemSpec('free', 20.0, on.phases, closed_loop=on.closed_loop.__class__(current_phase=9))


def test_closed_loop_nlp_meets_its_start_terminal_set_and_mean_speed(params):
    """One cycle after a glide, from a measured speed off the orbit, with a gap to close."""
    target = 60 * KMH
    cycle = reference.reference_cycle(params, 'free', target)
    spec = horizon_spec('free', cycle.period_s, 1, engine_on=False, n_points=8, min_on_s=2.0, min_off_s=2.0,
                        max_accel_mps2=1.0)
    tr = Transcription(params, spec, tol=1e-8)
    assert tr.solver.numel_in('p') == 2 + len(CLOSED_LOOP_PARAMETERS)
    v0, gap = 58 * KMH, 25.0
    values = dict(v0_mps=v0, soc_end=0.5, gap_m=gap, first_min_s=1.0, ref_rate_l_per_s=cycle.rate_l_per_s,
                  v_min_mps=1.0, v_max_mps=40.0, v_end_mps=cycle.v_low_mps, v_end_max_mps=cycle.v_low_mps,
                  soc_low=0.4, soc_high=0.8, transient_direction=0.0, terminal_weight=1.0, end_s=0.0)
    guess = mechanism_start(params, spec, cycle, v0, 0.5, 0.5)
    sol = tr.solve(target, 0.5, guess, parameters=[values[k] for k in CLOSED_LOOP_PARAMETERS])
    assert sol.success, sol.status
    first, last = sol.phases[0], sol.phases[-1]
    horizon = last.t_s[-1]
    assert first.speed_mps[0] == pytest.approx(v0, abs=1e-7)
    assert last.speed_mps[-1] == pytest.approx(cycle.v_low_mps, abs=1e-7)             # ends on the orbit
    assert last.distance_m[-1] == pytest.approx(target * horizon + gap, abs=1e-5)     # mean speed + gap
    assert last.soc[-1] == pytest.approx(0.5, abs=1e-9)
    durations = [ph.t_s[-1] - ph.t_s[0] for ph in sol.phases]
    assert durations[0] >= 1.0 - 1e-7 and durations[1] >= 2.0 - 1e-7 and durations[2] >= 2.0 - 1e-7
    assert np.all(np.diff(np.concatenate([ph.speed_mps for ph in sol.phases[1:2]])) >= -1e-6)   # pulse accelerates
    # The plan is a real trajectory. Two limits, each for the error it bounds (a plan that exploits the
    # discretisation misses by 1e-3 or more):
    # - the collocation's own error: simulated with each phase's battery relation as the NLP states it (eq. 7
    #   in a charging phase, eq. 8 otherwise), the plan is reproduced within the periodic plans' limits
    #   (confirm's defaults): ~1e-8 at any optimum, as the dynamics are then as smooth as the paper's;
    # - the closed-loop planner's own acceptance of the plan (HorizonPlanner._solve_nlp on a flat road), where
    #   the battery takes the sign of the interpolated P_m, as the plant does. Where the motor is nearly idle
    #   the interpolant between LGL points crosses the sign its phase holds at the points, and there the plant
    #   discharges instead of charging: PLAN_SOC_TOL allows for it, the periodic plans' 1e-5 does not. (IPOPT
    #   does not find the same local optimum with every BLAS kernel: with OpenBLAS's SkylakeX kernels it is one
    #   0.5 % dearer whose pulse charges at 0.6-270 W, its interpolant positive over 38 % of the pulse, and the
    #   simulated SOC ends 1.6e-5 below the plan's, fuel and speed agreeing to 3e-9.)
    own = forward_simulate_scipy(params, sol.phases, charging_modes=sol.charging_modes)
    assert abs(own.fuel_rel_error) <= VERIFY_FUEL_REL_TOL, own
    assert abs(own.terminal_speed_error_mps) <= VERIFY_SPEED_REL_TOL * target, own
    assert abs(own.terminal_soc_error) <= VERIFY_SOC_TOL, own
    check, problem = confirm(params, sol.phases, target, soc_tol=H.PLAN_SOC_TOL, rtol=H.PLAN_SIM_RTOL)
    assert problem is None, problem


def test_paper_problem_keeps_two_parameters(params):
    tr = Transcription(params, pulse_glide_spec('free', 20.0))
    assert tr.solver.numel_in('p') == 2


# --- the reference cycle, the start penalty and the minimum durations ----------------------------------------

def test_reference_cycle_start_penalty_and_minimum_durations(params):
    v = 20 * KMH
    bare = reference.reference_cycle(params, 'free', v, 0.0, 0.0, 0.0)
    default = reference.reference_cycle(params, 'free', v)
    # without a start cost the shortest cycle is the cheapest (the impossible-pulse artefact) ...
    assert bare.period_s == reference.PERIOD_RANGE_S[0] and bare.pulse_s < 1.0
    # ... with it, the period is longer, the pulse lasts at least the minimum, and it still beats CS
    assert default.period_s > 20.0 and default.pulse_s >= reference.DEFAULT_MIN_ON_S
    assert default.period_s - default.pulse_s >= reference.DEFAULT_MIN_OFF_S
    assert default.pays and default.rate_l_per_s > bare.rate_l_per_s
    high = reference.reference_cycle(params, 'free', 120 * KMH)       # above Speed-PnG's break-even: CS
    assert not high.pays
    fixed = reference.reference_cycle(params, 'fixed', 30 * KMH)
    assert fixed.pays and fixed.v_low_mps == fixed.v_high_mps
    # fixed mode's period: the one whose SOC swing is FIXED_MAX_SOC_SWING (charge-sustaining), shorter than 100 s
    assert 20.0 < fixed.period_s < 100.0 and fixed.soc_swing == pytest.approx(reference.FIXED_MAX_SOC_SWING)


# --- the planner ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize('v0_kmh', [60.0, 52.0, 45.0])
def test_plans_are_verified_and_never_worse_than_holding_the_target(free_planner, v0_kmh):
    r = free_planner.plan(v0_kmh * KMH, 0.5, 60 * KMH)
    assert r.kind == 'pulse_glide', r.rejected
    fs = r.plan.forward_sim
    assert abs(fs.fuel_rel_error) < 1e-5 and abs(fs.terminal_speed_error_mps) < 1e-3
    assert r.corrected_l_per_100km <= r.hold_corrected_l_per_100km
    assert r.plan.phases[0].speed_mps[0] == pytest.approx(v0_kmh * KMH, abs=1e-7)
    sp = r.resample(0.1)
    assert sp['t_s'][0] == 0.0 and sp['engine_power_w'].size == sp['t_s'].size


def test_above_the_break_even_speed_the_plan_holds_the_target(free_planner):
    r = free_planner.plan(118 * KMH, 0.5, 120 * KMH)
    assert r.kind == 'hold' and r.start == 'hold'
    sp = r.resample(0.1)
    assert np.all(np.isfinite(sp['engine_power_w'])) and sp['engine_power_w'].max() > 0


def test_warm_re_plan_from_the_shifted_plan(free_planner, monkeypatch):
    import casadi
    builds = []                 # every solver built from here on (the real nlpsol, counted)
    build = casadi.nlpsol
    monkeypatch.setattr(casadi, 'nlpsol', lambda *args: builds.append(args[0]) or build(*args))
    target = 60 * KMH
    first = free_planner.plan(target, 0.5, target)
    phases = first.plan.phases
    engine_on = False
    t = 1.0
    s = float(np.interp(t, np.concatenate([ph.t_s for ph in phases]), np.concatenate([ph.distance_m for ph in phases])))
    v = float(np.interp(t, np.concatenate([ph.t_s for ph in phases]), np.concatenate([ph.speed_mps for ph in phases])))
    second = free_planner.plan(v, 0.5, target, gap_m=target * t - s, engine_on=engine_on, elapsed_s=t)
    assert second.kind == 'pulse_glide' and second.start in ('warm', 'shifted'), second.rejected
    assert second.iterations < first.iterations
    assert builds == []         # prepare() built the NLPs and their warm-start solvers: no re-plan pays for one
    # the same plan, one second on: the knots move by about a second
    assert second.plan.knot_times_s[0] == pytest.approx(first.plan.knot_times_s[0] - t, abs=0.3)


def test_shifted_start_from_a_plan_with_more_phases_than_the_new_structure(params):
    # The old plan glides first (engine off: glide + cycles, one phase more than engine on); if the engine
    # runs at the next re-plan while the old plan is still in its glide, the warm start does not fit and is
    # refused (None), not an IndexError (seen in a 600 s drive of the closed-loop study).
    target = 60 * KMH
    planner = H.HorizonPlanner(params, 'free', 60.0)
    cycle = planner.cycle(target)
    off, on = planner.spec(target, engine_on=False), planner.spec(target, engine_on=True)
    assert len(off.phases) == len(on.phases) + 1
    old = mechanism_start(params, off, cycle, target, 0.5, 0.5)
    assert old[0].t_s[-1] > 0.5
    assert shifted_start_sources(old, off, on, 0.5) is None
    same, sources = shifted_start_sources(old, off, off, 0.5)              # the structure it was made for fits
    assert len(same) == len(off.phases) and sources == list(range(len(off.phases)))
    assert same[0].t_s[0] == pytest.approx(0.0) and same[-1].t_s[-1] == pytest.approx(old[-1].t_s[-1] - 0.5)


def test_engine_state_is_the_sample_in_force_and_a_switch_due_now_counts_as_made():
    # setpoints every 0.1 s from t0 = 10 s: off for samples 0-9, on from sample 10 (t = 11 s)
    power = np.r_[np.zeros(10), np.full(10, 20e3)]
    assert engine_state(power, 10.0, 0.1, 10.95, 3.0) == (False, pytest.approx(7.95))   # off since 3 s
    on, age = engine_state(power, 10.0, 0.1, 11.0, 3.0)        # the switch due now: made, just now
    assert on and age == pytest.approx(0.0, abs=1e-9)
    on, age = engine_state(power, 10.0, 0.1, 11.34, 3.0)
    assert on and age == pytest.approx(0.34)
    assert engine_state(power, 10.0, 0.1, 20.0, 3.0)[0]        # past the last sample: the last one holds


def test_multipliers_carried_onto_another_structure_phase_by_phase(free_planner):
    # engine off now: glide, pulse, glide; engine on: pulse, glide. After an engine start the new structure's
    # phases 0 and 1 are the old one's 1 and 2
    target = 60 * KMH
    off, on = free_planner.spec(target, engine_on=False), free_planner.spec(target, engine_on=True)
    tr_off, tr_on = free_planner.transcription(off), free_planner.transcription(on)
    lam_x, lam_g = np.arange(1.0, tr_off._lbw.size + 1), -np.arange(1.0, tr_off._lbg.size + 1)
    cx, cg = tr_on.carry_multipliers(tr_off, lam_x, lam_g, [1, 2])
    assert cx.shape == tr_on._lbw.shape and cg.shape == tr_on._lbg.shape
    for (part, name), sl in tr_on._w_blocks.items():
        assert part[0] == 'phase'
        np.testing.assert_array_equal(cx[sl], lam_x[tr_off._w_blocks[(('phase', part[1] + 1), name)]])
    for (part, name), sl in tr_on._g_blocks.items():
        source = {'phase': ('phase', part[1] + 1) if part[0] == 'phase' else None,
                  'knot': ('knot', part[1] + 1) if part[0] == 'knot' else None}.get(part[0], part)
        theirs = tr_off._g_blocks.get((source, name))
        if theirs is not None and theirs.stop - theirs.start == sl.stop - sl.start:
            np.testing.assert_array_equal(cg[sl], lam_g[theirs])
        else:
            assert not cg[sl].any(), (part, name)
    assert (('boundary',), 'mean_speed') in tr_on._g_blocks and (('knot', 0), 'v') in tr_on._g_blocks
    # a phase from nowhere (a moment) starts at zero, and so do the knots next to it
    cx, cg = tr_on.carry_multipliers(tr_off, lam_x, lam_g, [None, 2])
    assert not cx[tr_on._w_blocks[(('phase', 0), 'pe')]].any() and not cg[tr_on._g_blocks[(('knot', 0), 's')]].any()
    assert cg[tr_on._g_blocks[(('boundary',), 'mean_speed')]] == lam_g[tr_off._g_blocks[(('boundary',), 'mean_speed')]]


def test_a_re_plan_after_an_engine_start_takes_newtons_method_from_the_carried_multipliers(params):
    # a flat drive whose controller starts the engine: the re-plan right after it has another structure
    # (pulse, glide instead of glide, pulse, glide); it starts from the shifted plan with the last optimum's
    # multipliers carried onto the new structure, and Newton's method on the barrier problem solves it
    from hev_cruise_planner.sim.drive import drive
    planner = H.HorizonPlanner(params, 'free', 60.0, max_wall_time_s=30.0)
    ctrl = HorizonController(planner, 60 * KMH)
    drive(params, ctrl, duration_s=90.0, initial_speed_mps=60 * KMH, soc0=0.5, replan_period_s=1.0)
    structures = [len(p.spec.phases) if p.spec is not None else None for p in ctrl.plans]
    after_start = [p for p, before, now in zip(ctrl.plans[1:], structures, structures[1:])
                   if before == 3 and now == 2]
    assert after_start, structures
    for p in after_start:
        assert p.kind == 'pulse_glide' and p.start == 'shifted', (p.start, p.rejected)
        assert 'shifted/barrier' not in p.rejected and p.iterations <= 8, p.rejected     # Newton's steps
    assert not any(p.out_of_time for p in ctrl.plans)


def test_grade_makes_the_optimiser_pulse_uphill_and_glide_downhill(params):
    """Rolling hills ahead, 750 m of rise then the descent: nothing in the planner knows about hills but the
    dynamics. A cold plan on a grade can need more than a re-plan's budget (the drive plans warm): 30 s here.
    On free mode's rounded grade (the default). Before the road ahead's terminal value the rounded grade's plan
    stopped at its shortest horizon (20.5 s) on the rise, so this test planned on the linear grade; but there
    the NLP's slope jumps at every sample and the cold path is decided by the rounding: a 1e-14 change of the
    start gave horizons of 21 to 59 s with the terminal value (CHANGELOG: the terminal value re-landed). On the rounded
    grade the plan is 53.8 s from every start and BLAS kernel tried."""
    target = 60 * KMH
    planner = H.HorizonPlanner(params, 'free', 60.0, max_wall_time_s=30.0)
    hills = rolling_hills(3.0, 2000.0, 20000.0)
    s0 = 250.0
    r = planner.plan(target, 0.5, target, hills.preview(s0, 3000.0, 10.0))
    assert r.kind == 'pulse_glide', r.rejected
    sp = r.plan.resample(0.05)
    dist = np.interp(sp['t_s'], np.concatenate([ph.t_s for ph in r.plan.phases]),
                     np.concatenate([ph.distance_m for ph in r.plan.phases]))
    grade = hills.grade_percent(s0 + dist)
    work = sp['engine_power_w'] * 0.05
    uphill, downhill = work[grade > 0.5].sum(), work[grade < -0.5].sum()
    assert uphill > 1e5 and downhill < 0.02 * uphill, (uphill, downhill)
    assert np.any(grade < -0.5)                                   # the plan does reach the descent
    # on a flat road from the same state the engine-on time is another: the hill moved the pulse
    flat = planner.plan(target, 0.5, target, GradePreview(10.0, 0.0, np.zeros(301)))
    assert flat.kind == 'pulse_glide'
    on_hill = np.diff(r.plan.knot_times_s[:2])[0] if len(r.plan.knot_times_s) > 1 else r.horizon_s
    on_flat = np.diff(flat.plan.knot_times_s[:2])[0] if len(flat.plan.knot_times_s) > 1 else flat.horizon_s
    assert on_hill > on_flat + 5.0, (on_hill, on_flat)           # a longer pulse up the rise


def test_free_mode_rounds_the_grade_so_its_slope_has_no_jump(params):
    """The default: free mode rounds the grade's corners (fixed mode keeps the linear grade). What it is for:
    the linear grade's slope jumps at every sample, and so do the NLP's gradients when a collocation point
    crosses one between iterations (IPOPT then cycles); the rounded grade's slope is continuous. Cold plans on
    the 3 % hills at 60 km/h from four points of a hill, one 500 m past a crest, are all confirmed on it.

    (Which of the two grades takes fewer IPOPT iterations on these four plans depends on the BLAS kernel:
    430 against 610 with OpenBLAS's SkylakeX kernels, 532 against 421 with Haswell's or Zen's; so that is
    no test. The drives' figures are in docs/closed_loop.md.)"""
    assert H.HorizonPlanner(params, 'free').grade_rounding_steps == H.DEFAULT_GRADE_ROUNDING_STEPS['free'] > 0
    assert H.HorizonPlanner(params, 'fixed').grade_rounding_steps == H.DEFAULT_GRADE_ROUNDING_STEPS['fixed'] == 0
    target = 60 * KMH
    hills = rolling_hills(3.0, 2000.0, 20000.0)
    r = H.DEFAULT_GRADE_ROUNDING_STEPS['free']
    planner = H.HorizonPlanner(params, 'free', 60.0, max_wall_time_s=30.0, grade_rounding_steps=r)
    results = [planner.plan(target, 0.5, target, hills.preview(s0, 3000.0, 10.0)) for s0 in (0.0, 250.0, 500.0, 1500.0)]
    assert [res.kind for res in results] == ['pulse_glide'] * 4, [res.rejected for res in results]
    # the slope (points per metre) either side of every interior sample of the NLP's grade
    nlp_grade = planner.nlp_grade(results[2].spec, hills.preview(500.0, 3000.0, 10.0))
    step, h = nlp_grade.step_m, 1e-3 * nlp_grade.step_m
    corners = np.arange(1, nlp_grade.values.size - 1) * step
    linear = GradePreview(step, 0.0, nlp_grade.values)

    def jumps(g):
        left = (g.grade_percent(corners) - g.grade_percent(corners - h)) / h
        right = (g.grade_percent(corners + h) - g.grade_percent(corners)) / h
        return np.abs(right - left)
    curvature = np.abs(np.diff(nlp_grade.values, 2)) / step      # the linear grade's jump in slope at a corner
    assert np.allclose(jumps(linear), curvature, rtol=1e-6, atol=1e-12)
    assert np.max(jumps(nlp_grade)) < 0.01 * np.max(curvature)


def test_rounded_grade_is_the_road_of_both_the_nlp_and_its_check(params):
    """grade_rounding_steps = 1: the NLP's grade has its corners rounded, and so has the road its forward
    simulation drives (on the linear road the same plan ends 0.07 m/s off)."""
    target = 60 * KMH
    planner = H.HorizonPlanner(params, 'free', 60.0, max_wall_time_s=30.0, grade_rounding_steps=1.0)
    preview = rolling_hills(3.0, 2000.0, 20000.0).preview(250.0, 3000.0, 10.0)
    r = planner.plan(target, 0.5, target, preview)
    assert r.kind == 'pulse_glide', r.rejected
    assert r.spec.closed_loop.preview_rounding_steps == 1.0
    nlp_grade = planner.nlp_grade(r.spec, preview)
    assert nlp_grade.rounding_steps == 1.0
    rounded = forward_simulate(params, r.plan.phases, grade=nlp_grade)
    linear = forward_simulate(params, r.plan.phases, grade=GradePreview(nlp_grade.step_m, 0.0, nlp_grade.values))
    assert abs(rounded.terminal_speed_error_mps) < 1e-3 < abs(linear.terminal_speed_error_mps)
    with pytest.raises(H.InvalidRequest):
        H.HorizonPlanner(params, 'free', grade_rounding_steps=float('nan'))


def test_fixed_mode_holds_the_speed_and_pulses_the_soc(fixed_planner, params):
    target = 30 * KMH
    r = fixed_planner.plan(target, 0.5, target)
    assert r.kind == 'pulse_glide', r.rejected
    speeds = np.concatenate([ph.speed_mps for ph in r.plan.phases])
    assert np.allclose(speeds, target, rtol=1e-9)
    soc = np.concatenate([ph.soc for ph in r.plan.phases])
    # the cycle centred on the SOC sustained: the plan ends, after its glide, half the swing below it
    centre = 0.5 - 0.5 * fixed_planner.cycle(target).soc_swing
    assert soc.max() - soc.min() > 0.005 and r.plan.phases[-1].soc[-1] == pytest.approx(centre, abs=1e-8)
    assert np.all(np.abs(soc - 0.5) <= SOC_PLAN_BAND + 1e-9)
    slow = fixed_planner.plan(27 * KMH, 0.5, target)                 # the transient drives it to the target
    assert slow.kind == 'pulse_glide', slow.rejected
    assert slow.spec.phases[0].free_speed
    assert slow.plan.phases[0].speed_mps[0] == pytest.approx(27 * KMH, abs=1e-7)
    assert slow.plan.phases[1].speed_mps[0] == pytest.approx(target, rel=1e-9)


def test_bad_requests_are_refused(free_planner):
    for args in ((float('nan'), 0.5, 16.0), (16.0, 0.95, 16.0), (16.0, 0.5, 200.0), ('x', 0.5, 16.0)):
        with pytest.raises(H.InvalidRequest):
            free_planner.plan(*args)
    with pytest.raises(H.InvalidRequest):
        H.HorizonPlanner(mode='cruise')
    with pytest.raises(H.InvalidRequest):
        H.HorizonPlanner(horizon_s=1.0)


def test_corrected_fuel_counts_soc_and_speed_left(params):
    v = 60 * KMH
    base = corrected_fuel_l(params, 0.01, 0, 1e-3, 0.5, 0.5, v, v)
    assert base == 0.01
    assert corrected_fuel_l(params, 0.01, 2, 1e-3, 0.5, 0.5, v, v) == pytest.approx(0.012)
    assert corrected_fuel_l(params, 0.01, 0, 1e-3, 0.5, 0.49, v, v) > base      # ended emptier: owes fuel
    assert corrected_fuel_l(params, 0.01, 0, 1e-3, 0.5, 0.5, 0.9 * v, v) > base  # ended slower: owes fuel
    assert kinetic_fuel_equivalent_l(params, v, v) == 0.0
    eta = model.best_efficiency_point(params)[1] * params.vehicle.cvt_efficiency
    assert kinetic_fuel_equivalent_l(params, 0.0, v) == pytest.approx(
        0.5 * params.vehicle.mass * v ** 2 / eta / params.fuel.energy_per_litre)


# --- fixed mode on a grade: regenerating phases -------------------------------------------------------------

def test_regenerating_phases_in_the_fixed_mode_structure():
    plain = horizon_spec('fixed', 100.0, 1, engine_on=False, min_on_s=2.0, min_off_s=2.0)
    assert horizon_spec('fixed', 100.0, 1, engine_on=False, min_on_s=2.0, min_off_s=2.0, regenerate=False) == plain
    assert not any(ph.regenerating or ph.speed_band for ph in plain.phases)
    assert plain.closed_loop.current_group == () and plain.closed_loop.min_groups == ()
    spec = horizon_spec('fixed', 100.0, 1, engine_on=False, min_on_s=2.0, min_off_s=2.0, regenerate=('RG', 'GRG'))
    kinds = ''.join('R' if ph.regenerating else 'G' if ph.engine_off else 'P' for ph in spec.phases)
    assert kinds == 'RGPGRG'
    for ph in spec.phases:
        if ph.regenerating:        # engine off, charge mode (P_m <= 0): the branch that takes a descent's power
            assert ph.engine_off and ph.charging and ph.min_duration_s == 0.0
        if ph.engine_off:
            assert ph.speed_band == REGEN_SPEED_BAND
    cl = spec.closed_loop
    assert cl.current_phase == 0 and cl.current_group == (0, 1)        # the current engine-off block
    assert cl.min_groups == (((3, 4, 5), 2.0),)                         # the minimum engine-off time per block
    assert cl.engine_starts(spec) == 1
    on = horizon_spec('fixed', 100.0, 1, engine_on=True, min_on_s=2.0, min_off_s=2.0, regenerate=('GR',))
    assert [ph.regenerating for ph in on.phases] == [False, False, True] and on.closed_loop.engine_starts(on) == 0
    with pytest.raises(ValueError):
        horizon_spec('free', 100.0, 1, engine_on=True, regenerate=True)
    with pytest.raises(ValueError):
        horizon_spec('fixed', 100.0, 1, engine_on=True, regenerate=('GR', 'G'))     # one pattern per block


def _descent(start_m, end_m, grade_percent=-3.0):
    d = np.arange(0.0, 3500.0, 10.0)
    return GradePreview(10.0, 0.0, np.where((d >= start_m) & (d <= end_m), grade_percent, 0.0))


@pytest.mark.parametrize('engine_on', [False, True])
def test_fixed_mode_regenerates_down_a_descent(params, engine_on):
    """600 m of -3 % ahead at 40 km/h: holding the speed needs -1.8 kW at the wheels for 54 s. A glide
    cannot regenerate and a pulse would charge 0.1 SOC with its engine on, beyond the plan's SOC band: the
    structure without regenerating phases finds no plan and holds the target. With them the plan regenerates
    down the descent, holds the speed, is forward-simulated and is cheaper than holding the target."""
    target = 40 * KMH
    planner = H.HorizonPlanner(params, 'fixed', 60.0, max_wall_time_s=30.0)     # no outcome depends on the load
    road = _descent(300.0, 900.0)
    r = planner.plan(target, 0.5, target, road, engine_on=engine_on)
    assert r.kind == 'pulse_glide', r.rejected
    assert any(ph.regenerating for ph in r.spec.phases)
    fs = r.plan.forward_sim
    assert abs(fs.fuel_rel_error) < 1e-5 and abs(fs.terminal_soc_error) < H.PLAN_SOC_TOL
    assert abs(fs.terminal_speed_error_mps) < H.PLAN_GRADE_SPEED_REL_TOL * target
    assert r.corrected_l_per_100km < r.hold_corrected_l_per_100km
    regen = [ph for ph, sp in zip(r.plan.phases, r.spec.phases) if sp.regenerating]
    longest = max(regen, key=lambda ph: ph.t_s[-1] - ph.t_s[0])
    assert longest.t_s[-1] - longest.t_s[0] > 40.0                       # the knots found the descent
    assert np.all(longest.engine_power_w == 0.0) and np.all(longest.motor_power_w <= 1e-6)
    assert longest.motor_power_w.min() < -1500.0                          # it regenerates
    assert 250.0 < longest.distance_m[0] < 350.0 and 850.0 < longest.distance_m[-1] < 950.0
    for ph, sp in zip(r.plan.phases, r.spec.phases):                      # the speed is held
        band = sp.speed_band * target + 1e-9
        assert np.all(np.abs(ph.speed_mps - target) <= band)
        assert ph.speed_mps[0] == pytest.approx(target, abs=1e-9) and ph.speed_mps[-1] == pytest.approx(target,
                                                                                                        abs=1e-9)
    last = r.plan.phases[-1]
    assert last.soc[-1] == pytest.approx(0.5 - 0.5 * planner.cycle(target).soc_swing, abs=1e-8)
    assert np.all(np.abs(np.concatenate([ph.soc for ph in r.plan.phases]) - 0.5) <= SOC_PLAN_BAND + 1e-9)
    assert last.distance_m[-1] == pytest.approx(target * r.horizon_s, rel=1e-6)    # at the target on average
    # the same request in the structure without regenerating phases: no NLP plan
    planner.regeneration = lambda *args: (False, None)
    planner.restore(None)
    old = planner.plan(target, 0.5, target, road, engine_on=engine_on)
    assert old.kind == 'hold', old.rejected


def test_flat_fixed_mode_plans_keep_their_structure(params):
    planner = H.HorizonPlanner(params, 'fixed', 60.0, max_wall_time_s=30.0)
    target = 40 * KMH
    r = planner.plan(target, 0.5, target, GradePreview(10.0, 0.0, np.zeros(351)))
    assert r.kind == 'pulse_glide', r.rejected
    assert r.spec == planner.spec(target, False) and not any(ph.regenerating for ph in r.spec.phases)
    free = H.HorizonPlanner(params, 'free', 60.0)
    req = free.request(60 * KMH, 0.5, 60 * KMH)
    assert free.regeneration(req, _descent(300.0, 900.0), False) == (False, None)


def test_out_of_time_is_decided_by_the_rejections_kind_not_its_text(free_planner):
    import pickle

    from hev_cruise_planner.planning.outcomes import PlanKind, Rejection, RejectionKind, Start, solver_rejection
    r = free_planner.plan(60 * KMH, 0.5, 60 * KMH)
    assert r.kind is PlanKind.PULSE_GLIDE and r.start in (Start.WARM, Start.SHIFTED, Start.MECHANISM)
    r.rejected = {'warm': Rejection(RejectionKind.CHECK, 'no time left')}       # the old text, another kind
    assert not r.out_of_time
    r.rejected = {'warm': solver_rejection('User_Requested_Stop')}
    assert r.out_of_time and r.rejected['warm'] == 'IPOPT: User_Requested_Stop'
    assert solver_rejection('Infeasible_Problem_Detected').kind is RejectionKind.SOLVER
    copy = pickle.loads(pickle.dumps(r.rejected['warm']))
    assert copy.kind is RejectionKind.STOPPED and copy == 'IPOPT: User_Requested_Stop'


@pytest.mark.parametrize('grade_percent', [2.0, 3.0])
@pytest.mark.parametrize('engine_on', [False, True])
def test_a_constant_grade_ahead_gets_a_plan_where_the_optimum_switches_the_engine_now(budgeted_planner,
                                                                                       grade_percent, engine_on):
    """A constant 2 % or 3 % grade over the whole preview (10,000 samples of 1 m, as a node's road_grade may
    send): from a glide whose minimum is over, the optimum starts the engine at once. A current phase of no
    length is degenerate and stalled IPOPT at its iteration limit, so every re-plan held the target for want of
    a plan; the current phase now lasts at least CURRENT_PHASE_MIN_S. A budget in iterations: the same result on
    any machine."""
    target, planner = 60 * KMH, budgeted_planner
    planner.restore(None)                                              # cold
    preview = GradePreview(1.0, 0.0, np.full(10_000, grade_percent))
    r = planner.plan(target, 0.5, target, preview, engine_on=engine_on, first_min_s=0.0)
    assert r.kind == 'pulse_glide' and not r.fallback, r.rejected
    assert not r.rejected, r.rejected                                  # the first start is confirmed
    first = r.plan.phases[0]
    assert first.t_s[-1] - first.t_s[0] >= CURRENT_PHASE_MIN_S - 1e-6
    assert r.corrected_fuel_l <= r.hold_corrected_fuel_l * r.distance_m / r.hold_distance_m + 1e-12
    # and the re-plan 1 s later, in the state the plan put the vehicle in, warm from it
    sp = r.plan.resample(0.1)
    k = 10
    on = bool(sp['engine_power_w'][k] > ENGINE_ON_THRESHOLD_W)
    again = planner.plan(float(sp['speed_mps'][k]), float(sp['soc'][k]), target, preview, engine_on=on,
                         first_min_s=1.0 if on else 0.0, elapsed_s=1.0)
    assert again.kind == 'pulse_glide' and not again.fallback, again.rejected


def test_down_a_long_descent_a_cold_start_without_a_point_is_skipped_in_the_next_re_plans(params):
    """Down 1.8 km of -3.26 % (the generated road piecewise_4 at 60 km/h, 70 s in) the closed-loop problem has no
    point: the plan cannot end on the orbit's speeds with the SOC back at its reference. IPOPT says so after a
    hundred iterations or more; the next re-plans skip the cold start (1, then 2, then 4, ... at most
    COLD_SKIP_MAX in a row) and hold the target at no cost. A flat road ahead ends the back-off. Iteration budget:
    the same on any machine."""
    from hev_cruise_planner.planning.horizon_defaults import COLD_SKIP_MAX
    from hev_cruise_planner.planning.outcomes import PlanKind, RejectionKind, Start
    planner = H.HorizonPlanner(params, 'free', 60.0, max_plan_iterations=DEFAULT_PLAN_ITERATIONS)
    descent = GradePreview(40.0, 0.0, np.array([-3.26] * 45 + [-2.65, -1.77, -0.88] + [-0.64] * 12))
    state = dict(v0_mps=16.97, soc0=0.516, target_speed_mps=60 * KMH, gap_m=17.5, soc_reference=0.5)

    def kinds(r):
        return r.rejected[Start.MECHANISM].kind
    first = planner.plan(grade_preview=descent, **state)
    assert first.kind is PlanKind.HOLD and kinds(first) is RejectionKind.SOLVER and first.iterations > 50
    seen = []
    for _ in range(1 + 2 + 4):          # skip 1, try, skip 2, try, skip 4 ... (each try fails again)
        r = planner.plan(grade_preview=descent, elapsed_s=1.0, **state)
        assert r.kind is PlanKind.HOLD and not r.out_of_time
        seen.append(kinds(r))
        if kinds(r) is RejectionKind.SKIPPED:
            assert r.iterations == 0
    S, F = RejectionKind.SKIPPED, RejectionKind.SOLVER
    assert seen == [S, F, S, S, F, S, S]
    assert COLD_SKIP_MAX >= 4
    flat = planner.plan(**state)                         # a flat road ahead: tried, and the back-off ends
    assert Start.MECHANISM not in flat.rejected or kinds(flat) is not RejectionKind.SKIPPED
    planner.restore(None)
    again = planner.plan(grade_preview=descent, elapsed_s=1.0, **state)
    assert kinds(again) is RejectionKind.SOLVER


def test_on_a_grade_a_point_the_forward_simulation_refused_starts_the_next_re_plan_warm(params):
    """The generated road irregular_2 at 60 km/h, 4.39 km in, a -2 to -6 % descent ahead: the cold point's terminal
    speed is 0.12 m/s off the forward simulation's (more than PLAN_GRADE_SPEED_REL_TOL of the target; the fuel
    agrees to 1e-8) and the plan holds. The next re-plan starts warm from that point, shifted, and skips the cold
    start: fewer iterations than the cold start from the same state (restore(None): no point kept). A flat road
    ahead drops the point. Iteration budget: the same on any machine."""
    from hev_cruise_planner.planning.outcomes import PlanKind, RejectionKind, Start
    from hev_cruise_planner.vehicle.road_families import generated_road
    road = generated_road('irregular', 2)
    planner = H.HorizonPlanner(params, 'free', 60.0, max_plan_iterations=DEFAULT_PLAN_ITERATIONS)
    common = dict(target_speed_mps=60 * KMH, soc_reference=0.5, engine_on=False)
    first = planner.plan(16.274, 0.50617, grade_preview=road.preview(4389.0, 2200.0, 10.0), gap_m=-22.43,
                         first_min_s=2.0, **common)
    assert first.kind is PlanKind.HOLD and first.rejected[Start.MECHANISM].kind is RejectionKind.CHECK
    assert 'speed' in first.rejected[Start.MECHANISM]
    kept = planner.checkpoint()
    assert kept[0] is None and kept[1] is not None          # no confirmed plan; the refused point

    def next_plan():
        return planner.plan(16.297, 0.50612, grade_preview=road.preview(4405.0, 2200.0, 10.0), gap_m=-22.05,
                            first_min_s=1.0, elapsed_s=1.0, **common)
    warm = next_plan()
    assert warm.rejected[Start.MECHANISM].kind is RejectionKind.SKIPPED
    assert Start.WARM in warm.rejected or warm.kind is PlanKind.PULSE_GLIDE
    planner.restore(None)
    cold = next_plan()
    assert cold.rejected[Start.MECHANISM].kind is not RejectionKind.SKIPPED
    assert 0 < warm.iterations < cold.iterations, (warm.iterations, cold.iterations)
    planner.restore(kept)
    planner.plan(16.297, 0.50612, **common)                 # a flat road ahead
    assert planner.checkpoint()[1] is None
