"""Newton's method on the KKT system (hev_cruise_planner.solvers.kkt_newton): the same optima as IPOPT, refusals when
the active set changes, and its use by the planner. Real CasADi/IPOPT solves throughout."""

import numpy as np
import pytest

from hev_cruise_planner.ocp import guesses
from hev_cruise_planner.planning.periodic import CruisePlanner
from hev_cruise_planner.solvers import multipliers
from hev_cruise_planner.solvers.kkt_newton import NEWTON_STATUS
from hev_cruise_planner.vehicle import pulse_cycles


def _optimum(params, mode, speed_kmh):
    planner = CruisePlanner(params, mode=mode, seed_speeds_kmh=())
    planner.solve(speed_kmh / 3.6, 0.5)
    last = planner._last
    return planner, planner._transcription(last.spec), last


@pytest.mark.parametrize('mode, speed_kmh', [('free', 60), ('free', 30), ('fixed', 30)])
@pytest.mark.parametrize('dv_kmh, dsoc', [(2.0, 0.0), (-2.0, 0.0), (0.0, 0.02), (5.0, 0.0)])
def test_newton_finds_ipopts_optimum(params, mode, speed_kmh, dv_kmh, dsoc):
    _, tr, last = _optimum(params, mode, speed_kmh)
    sol = last.solution
    lin = tr.linearize(sol)
    assert lin is not None
    v, soc0 = last.target_speed_mps + dv_kmh / 3.6, last.soc0 + dsoc
    x0 = tr.shift_soc(sol.x, dsoc)
    newton = tr.solve_newton(lin, v, soc0, x0)
    assert newton is not None, tr.newton.last_failure
    ipopt = tr.solve(v, soc0, x0=x0, lam_x0=sol.lam_x, lam_g0=sol.lam_g)
    assert ipopt.success
    assert newton.status == NEWTON_STATUS and newton.converged
    assert newton.fuel_l_per_100km == pytest.approx(ipopt.fuel_l_per_100km, rel=1e-8)
    assert np.max(np.abs(newton.x - ipopt.x)) < 1e-6
    # the bound multipliers IPOPT found active have the same signs
    held = lin.held[lin.sign_checked]
    assert np.all(np.sign(newton.lam_x[held]) == np.sign(ipopt.lam_x[held]))


def test_degenerate_active_constraints_are_handled(params):
    """At 60 km/h the battery is unused in both phases and the SOC conditions are linearly dependent."""
    _, tr, last = _optimum(params, 'free', 60)
    lin = tr.linearize(last.solution)
    assert lin.dependent.size > 0
    assert lin.null_basis.shape[1] >= lin.dependent.size


def test_newton_refuses_when_the_active_set_changes(params):
    """Near the SOC limit the SOC bound becomes active: Newton's point leaves the bounds, it says so and
    gives nothing; IPOPT then finds the optimum."""
    _, tr, last = _optimum(params, 'fixed', 30)
    sol = last.solution
    lin = tr.linearize(sol)
    soc0 = params.battery.soc_max - 0.001
    x0 = tr.shift_soc(sol.x, soc0 - last.soc0)
    assert tr.solve_newton(lin, last.target_speed_mps, soc0, x0) is None
    assert tr.newton.last_failure


def test_planner_replans_warm_by_newton(params):
    planner = CruisePlanner(params, mode='free', seed_speeds_kmh=())
    planner.solve(60 / 3.6, 0.5)
    plan = planner.solve(62 / 3.6, 0.5)
    assert plan.start == 'warm'
    assert planner._last.solution.status == NEWTON_STATUS
    fresh = CruisePlanner(params, mode='free', seed_speeds_kmh=()).solve(62 / 3.6, 0.5, warm_start=False)
    assert plan.fuel_l_per_100km == pytest.approx(fresh.fuel_l_per_100km, rel=1e-7)
    assert plan.converged and plan.forward_sim is not None


@pytest.mark.parametrize('speed_kmh, to_kmh', [(80, 85), (20, 25), (90, 95)])
def test_newton_from_a_seed_five_kmh_away(params, speed_kmh, to_kmh):
    """A seed 5 km/h away: the nearest multipliers in the dependent directions have a wrong sign here, and
    the linear programme finds ones with the signs of a minimum; the point is IPOPT's."""
    _, tr, last = _optimum(params, 'free', speed_kmh)
    sol = last.solution
    lin = tr.linearize(sol)
    newton = tr.solve_newton(lin, to_kmh / 3.6, 0.5, sol.x)
    assert newton is not None, tr.newton.last_failure
    ipopt = tr.solve(to_kmh / 3.6, 0.5, x0=sol.x, lam_x0=sol.lam_x, lam_g0=sol.lam_g)
    assert newton.fuel_l_per_100km == pytest.approx(ipopt.fuel_l_per_100km, rel=1e-8)


@pytest.mark.parametrize('speed_kmh', [17, 35, 45])
def test_fixed_mode_first_request_by_newton_from_the_two_level_cycle(params, speed_kmh):
    """In fixed mode the cold start, the best two-level SOC cycle, is the NLP's own optimum to ~1e-12 in
    fuel: Newton's method from it, with multipliers estimated there, replaces IPOPT's solve and finds
    IPOPT's optimum."""
    v = speed_kmh / 3.6
    planner = CruisePlanner(params, mode='fixed', seed_speeds_kmh=())
    plan = planner.solve(v, 0.5, warm_start=False)
    assert 'soc_png/newton' not in plan.rejected, plan.rejected
    assert plan.iterations <= 3                          # Newton's steps, no IPOPT iterations
    tr = planner._transcription(planner.spec)
    pulse_w = pulse_cycles.best_two_level_soc_cycle(params, v)[0]
    guess = guesses.soc_pulse_and_glide(params, planner.spec, v, 0.5, pulse_w)
    newton, ipopt = tr.solve_newton_from(guess, v, 0.5), tr.solve(v, 0.5, guess)
    assert ipopt.success and newton is not None and newton.status == NEWTON_STATUS
    assert newton.linearization is not None              # kept for the warm re-plans that follow
    assert newton.fuel_l_per_100km == pytest.approx(ipopt.fuel_l_per_100km, rel=1e-9)
    assert np.max(np.abs(newton.x - ipopt.x)) < 1e-6
    assert plan.fuel_l_per_100km == pytest.approx(ipopt.fuel_l_per_100km, rel=1e-9)


@pytest.fixture(scope='module')
def fixed_seeded(params):
    return CruisePlanner(params, mode='fixed')


@pytest.mark.parametrize('speed_kmh', [17, 36, 10.5])
def test_fixed_mode_first_request_on_a_seeds_factorisation(params, fixed_seeded, monkeypatch, speed_kmh):
    """With the fixed-mode seed library, a first request takes Newton's steps from its own two-level cycle on
    the factorisation of the nearest seed whose cycle is at the same bounds (at 10.5 km/h that is 12.5 km/h's:
    10 km/h's cycle is at 15 more constraints, and its factorisation fails there): nothing is factorised at
    the request, and the NLP's optimum is the one the planner without seeds finds by factorising there."""
    v = speed_kmh / 3.6
    seeds = fixed_seeded._factorisations[fixed_seeded.spec]
    assert len(seeds) >= 10
    tr = fixed_seeded._transcription(fixed_seeded.spec)
    factorised = []
    linearize = tr.newton.linearize
    monkeypatch.setattr(tr.newton, 'linearize', lambda *a, **k: factorised.append(1) or linearize(*a, **k))
    plan = fixed_seeded.solve(v, 0.5, warm_start=False)
    assert not factorised
    assert not plan.rejected, plan.rejected
    assert plan.iterations > 1                           # Newton's steps on a factorisation 0.5-2 km/h away
    bare = CruisePlanner(params, mode='fixed', seed_speeds_kmh=()).solve(v, 0.5, warm_start=False)
    assert bare.iterations <= 1                          # at its own cycle: 0 or 1 step
    assert plan.candidates['soc_png'] == pytest.approx(bare.candidates['soc_png'], rel=1e-9)
    assert plan.fuel_l_per_100km == pytest.approx(bare.fuel_l_per_100km, rel=1e-9)
    if speed_kmh == 10.5:
        ten, twelve = (next(s for s in seeds if abs(s.target_speed_mps * 3.6 - kmh) < 1e-9) for kmh in (10, 12.5))
        assert ten.signature != twelve.signature
        guess = guesses.soc_pulse_and_glide(params, fixed_seeded.spec, v, 0.5,
                                            pulse_cycles.best_two_level_soc_cycle(params, v)[0])
        x0 = tr.pack(guess, v)
        assert tr.newton.active_signature(x0, tr.parameter_vector(v, 0.5)) == twelve.signature
        assert tr.solve_newton(ten.solution.linearization, v, 0.5, x0, lam_g0=ten.solution.lam_g,
                               lam_x0=ten.solution.lam_x) is None


def test_fixed_mode_warm_re_plan_refused_by_newton_goes_to_the_seeds(params, fixed_seeded, monkeypatch):
    """10 -> 12 km/h in fixed mode: 10 km/h's cycle is at 15 more constraints, so Newton's method from the
    last optimum fails; with the seed library the cold start on a seed's factorisation follows (about 1 ms)
    instead of IPOPT's warm solve (5-13 ms), and nothing is factorised."""
    fixed_seeded.solve(10 / 3.6, 0.5, warm_start=False)
    tr = fixed_seeded._transcription(fixed_seeded.spec)
    calls = []
    for name in ('solve', 'solve_newton_from'):
        original = getattr(tr, name)
        monkeypatch.setattr(tr, name, lambda *a, _o=original, _n=name, **k: calls.append(_n) or _o(*a, **k))
    linearize = tr.newton.linearize
    monkeypatch.setattr(tr.newton, 'linearize', lambda *a, **k: calls.append('linearize') or linearize(*a, **k))
    plan = fixed_seeded.solve(12 / 3.6, 0.5)
    assert 'warm/newton' in plan.rejected, plan.rejected
    assert not calls
    bare = CruisePlanner(params, mode='fixed', seed_speeds_kmh=()).solve(12 / 3.6, 0.5, warm_start=False)
    assert plan.fuel_l_per_100km == pytest.approx(bare.fuel_l_per_100km, rel=1e-9)


def test_fixed_mode_seed_out_of_reach_falls_back(params):
    """No seed within reach: the request factorises at its own cycle, as without seeds, and says why."""
    planner = CruisePlanner(params, mode='fixed', seed_speeds_kmh=(45.0,))
    plan = planner.solve(17 / 3.6, 0.5, warm_start=False)
    assert plan.rejected.get('soc_png/seed') == 'no seed whose start is at the same bounds nearby'
    bare = CruisePlanner(params, mode='fixed', seed_speeds_kmh=()).solve(17 / 3.6, 0.5, warm_start=False)
    assert plan.fuel_l_per_100km == bare.fuel_l_per_100km


def test_multipliers_are_not_estimated_at_an_infeasible_point(params):
    _, tr, last = _optimum(params, 'free', 60)
    p = tr.parameter_vector(last.target_speed_mps, last.soc0)
    assert tr.newton.estimate_multipliers(last.solution.x, p) is not None
    assert tr.newton.estimate_multipliers(last.solution.x * 1.01, p) is None      # the defects no longer hold


def test_sign_feasible_linear_programme():
    # two signed multipliers that must be <= 0, one null direction moving them oppositely
    signed, change, sense = np.array([0.5, -2.0]), np.array([[-1.0], [1.0]]), np.array([-1.0, -1.0])
    c = multipliers.sign_feasible_shift(signed, change, sense)
    assert c is not None and np.all(sense * (signed + change @ c) >= 0)
    # no direction can make both non-positive
    assert multipliers.sign_feasible_shift(np.array([0.5, 0.5]), np.array([[1.0], [1.0]]) * 0, sense) is None


def test_a_start_that_is_already_a_kkt_point(params):
    """IPOPT's optimum at free 14 km/h, its SOC trajectory moved by +2 points (an exact symmetry of the free-mode
    problem), with its own multipliers: a KKT point of the +2 SOC request as it is (stationarity 1.8e-12), which
    ``kkt_point`` accepts without a step at the source's fuel; the chord steps on the active set, whose
    multipliers drop IPOPT's small ones, move it and leave a nearly dependent row 1.8e-8 off (declined). The same
    point is refused at +2 km/h (not stationary) and scaled by 1.001 (not stationary or not feasible)."""
    planner, tr, last = _optimum(params, 'free', 14)
    sol = last.solution
    assert sol.status != NEWTON_STATUS
    x = tr.shift_soc(sol.x, 0.02)
    p = tr.parameter_vector(14 / 3.6, 0.52)
    point = tr.newton.kkt_point(x, sol.lam_x, sol.lam_g, p)
    assert point is not None, tr.newton.last_failure
    assert point.steps == 0 and point.f == pytest.approx(sol.fuel_l_per_100km, rel=1e-12)
    assert tr.solve_newton(tr.linearize(sol), 14 / 3.6, 0.52, x) is None
    assert tr.newton.kkt_point(x, sol.lam_x, sol.lam_g, tr.parameter_vector(16 / 3.6, 0.52)) is None
    assert tr.newton.last_failure == 'the start is not stationary'
    assert tr.newton.kkt_point(x * 1.001, sol.lam_x, sol.lam_g, p) is None
    # through the planner: where Newton's method declines, the +2 SOC re-plan is that point, not IPOPT's warm solve
    plan = planner.solve(14 / 3.6, 0.52)
    assert plan.start == 'warm' and plan.iterations == 0 and set(plan.rejected) == {'warm/newton'}
    assert plan.fuel_l_per_100km == pytest.approx(sol.fuel_l_per_100km, rel=1e-12)


def test_the_least_norm_programme_does_not_stop_the_planner(params):
    """The requests of test_node_process's flood test (free 10 and 11.5 km/h alternating, each with its neighbour
    0.2 m/s above): at the 21st the least-distance programme of the linearisation's multipliers took SciPy's NNLS
    past its default iteration limit (3 x its columns), whose RuntimeError ended that plan and every later one.
    With a limit of 50 x its columns it converges on all of them, and where it would not the margin is skipped."""
    planner = CruisePlanner(params, mode='free')
    kmh = 1 / 3.6                     # as that test writes its targets: the low-speed path turns on their last bit
    for i in range(6):
        target = (10 if i % 2 == 0 else 11.5) * kmh
        for v in (target + 0.2, target, target + 0.2, target):
            plan = planner.solve(v, 0.5)
            assert plan.fuel_l_per_100km > 0
