"""Newton's method on the KKT system where the multipliers are large (free mode 95 km/h) and where its chord steps
contract slowly (25 km/h): IPOPT's dual scaling in the convergence test, one refactorisation where the steps stall,
and a linearisation kept while it converges (issue 28). Budgets in steps and factorisations, not wall time; real
CasADi/IPOPT solves throughout."""

import numpy as np
import pytest

from hev_cruise_planner.ocp import guesses
from hev_cruise_planner.planning.factorisations import RecentFactorisations
from hev_cruise_planner.planning.periodic import CruisePlanner
from hev_cruise_planner.solvers import kkt_newton as newton_module
from hev_cruise_planner.solvers.kkt_newton import NEWTON_STATUS
from hev_cruise_planner.solvers.options import KKT_MAX_STEPS, KKT_TOL

IPOPT_REL = 1e-8     # fuel of two points that both meet IPOPT's tolerance at 95 km/h (see below)


def _optimum(params, speed_kmh):
    planner = CruisePlanner(params, mode='free', seed_speeds_kmh=())
    planner.solve(speed_kmh / 3.6, 0.5)
    last = planner._last
    return planner._transcription(last.spec), last


@pytest.fixture(scope='module')
def at_95(params):
    return _optimum(params, 95)


def test_large_multipliers_scale_the_stationarity_tolerance(params, at_95):
    """IPOPT's s_d: above 1 where the mean |multiplier| exceeds 100 (IPOPT's own multipliers at 95 km/h); 1 on the
    linearisation's least-norm multipliers, at 95 and at 60 km/h, whatever the BLAS kernel."""
    tr, last = at_95
    sol = last.solution
    newton = tr.newton
    lin = tr.linearize(sol)
    newton._load(sol.x, sol.lam_g, sol.parameters)
    newton._residual()
    assert newton._dual_scale(lin) > 5.0
    newton._load(sol.x, lin.lam_g, sol.parameters)
    newton._residual()
    assert newton._dual_scale(lin) == 1.0
    tr60, last60 = _optimum(params, 60)
    sol60 = last60.solution
    lin60 = tr60.linearize(sol60)
    tr60.newton._load(sol60.x, lin60.lam_g, sol60.parameters)
    tr60.newton._residual()
    assert tr60.newton._dual_scale(lin60) == 1.0


def test_the_linearisations_multipliers_do_not_depend_on_the_representative_given(at_95):
    """The dependent constraints' multipliers are not unique (IPOPT's differ by BLAS kernel: at 60 km/h their largest
    is 2.1e3 under one, 4.9e3 under another). Any representative with the signs of a minimum gives one linearisation:
    the least-norm multipliers with those signs. Shifted along the null directions (by up to 390
    here), IPOPT's multipliers give the same ones to rounding."""
    tr, last = at_95
    sol = last.solution
    lin = tr.linearize(sol)
    assert lin.null_basis.shape[1] > 0
    assert np.max(np.abs(lin.lam_g)) < 100 < np.max(np.abs(sol.lam_g))
    # shifts along the null directions that change the signed multipliers least (where IPOPT's go far: at
    # 95 km/h by 3.8e5), each as large as keeps every signed multiplier's sign, up to 1e5
    given = np.concatenate([np.asarray(sol.lam_x)[lin.held][lin.sign_checked],
                            np.asarray(sol.lam_g)[lin.all_active][lin.sign_checked_g]])
    floor = np.minimum(lin.signed_sense * given, 0.0)
    directions = np.linalg.svd(lin.signed_change)[2][::-1]
    scales = []
    for c in directions[:3]:
        scale = 1e5
        while np.any(lin.signed_sense * (given + scale * lin.signed_change @ c) < floor):
            scale /= 2
        scales.append(scale)
        lam_g = np.array(sol.lam_g, float)
        lam_g[lin.all_active] += scale * (lin.null_basis @ c)
        lam_x = np.array(sol.lam_x, float)
        lam_x[lin.held] -= scale * (lin.null_held @ c)
        other = tr.newton.linearize(sol.x, lam_x, lam_g, sol.parameters, sets=lin.sets)
        assert np.max(np.abs(other.lam_g - lin.lam_g)) < 1e-9 * max(1.0, scale)
    assert max(scales) >= 100         # 390 along the first direction here


def test_stalled_chord_steps_at_95_kmh(at_95, monkeypatch):
    """From the 95 km/h optimum at 97 km/h. On IPOPT's own multipliers (up to 1.2e5 along the dependent rows' null
    directions) the chord steps on the 95 km/h matrix stall above KKT_TOL (the unscaled test, no refactorisation: no
    convergence); with a refactorisation where they stall they converge. On the linearisation's least-norm
    multipliers they converge with neither the dual scaling nor a refactorisation, to IPOPT's optimum."""
    tr, last = at_95
    sol = last.solution
    v = 97 / 3.6
    ipopt = tr.solve(v, 0.5, x0=sol.x, lam_x0=sol.lam_x, lam_g0=sol.lam_g)
    assert ipopt.success
    with monkeypatch.context() as patch:
        patch.setattr(newton_module, 'least_norm_shift', lambda values, change, *_: np.zeros(change.shape[1]))
        patch.setattr(newton_module, 'DUAL_SCALE_MAX', np.inf)
        with monkeypatch.context() as no_refactor:
            no_refactor.setattr(newton_module, 'KKT_REFACTOR_RESIDUAL', -1.0)
            assert tr.solve_newton(tr.linearize(sol), v, 0.5, sol.x) is None
            assert tr.newton.last_failure.startswith('no convergence')
        # with the refactorisation alone: it is the fresh matrix that takes the steps below KKT_TOL, and that
        # matrix is the solution's linearisation from then on
        alone = tr.solve_newton(tr.linearize(sol), v, 0.5, sol.x)
        assert alone is not None, tr.newton.last_failure
        assert alone.linearization.at_iterate and alone.iterations <= KKT_MAX_STEPS
        assert alone.fuel_l_per_100km == pytest.approx(ipopt.fuel_l_per_100km, rel=IPOPT_REL)
    with monkeypatch.context() as patch:
        patch.setattr(newton_module, 'KKT_REFACTOR_RESIDUAL', -1.0)
        patch.setattr(newton_module, 'DUAL_SCALE_MAX', np.inf)
        lin = tr.linearize(sol)
        newton = tr.solve_newton(lin, v, 0.5, sol.x)
        assert newton is not None, tr.newton.last_failure
        assert newton.linearization is lin
    assert newton.status == NEWTON_STATUS and newton.iterations <= KKT_MAX_STEPS
    # IPOPT's own points differ by this much here: at 95 km/h its cold solve from the mechanism's start and the
    # seeded planner's plan are 1.4e-9 apart (relative), its tolerance being on the scaled dual infeasibility
    assert newton.fuel_l_per_100km == pytest.approx(ipopt.fuel_l_per_100km, rel=IPOPT_REL)
    assert np.max(np.abs(newton.x - ipopt.x)) < 1e-6
    # a later solve on it starts from its own multipliers and reaches IPOPT's optimum at 95 km/h again
    back = tr.solve_newton(newton.linearization, last.target_speed_mps, 0.5, newton.x, lam_g0=newton.lam_g,
                           lam_x0=newton.lam_x)
    assert back is not None, tr.newton.last_failure
    assert back.fuel_l_per_100km == pytest.approx(sol.fuel_l_per_100km, rel=IPOPT_REL)
    assert KKT_TOL == 1e-9


class _Counting:
    """Counts the factorisations of one KKTNewton (a wrapper around the real method, not a mock)."""

    def __init__(self, newton, monkeypatch):
        self.calls = 0
        real = newton.linearize

        def linearize(*args, **kwargs):
            self.calls += 1
            return real(*args, **kwargs)
        monkeypatch.setattr(newton, 'linearize', linearize)


@pytest.mark.parametrize('speed_kmh', [25, 90, 95])
def test_warm_re_plans_need_few_factorisations(params, monkeypatch, speed_kmh):
    """The benchmark's warm re-plans (+-2 km/h, then +-2 SOC points, then +-2 km/h again, alternating): every one
    by Newton's method (no IPOPT), with at most two factorisations over the 32 requests and none over the last 8
    (at 25 km/h the chord steps take 11-16 steps, which used to make every next request factorise; at 95 km/h they
    stalled and IPOPT took over, every other request; at 90 km/h each target's factorisation is then found among the
    recent ones). Measured: 1 at 25 km/h (the first request, from the seed's linearisation), 2 at 90 and 95 km/h
    (refactorisations where the steps stall)."""
    planner = CruisePlanner(params, mode='free')
    v = speed_kmh / 3.6
    planner.solve(v, 0.5, warm_start=False)
    counting = _Counting(planner._transcription(planner._last.spec).newton, monkeypatch)
    requests = [(v + 2 / 3.6, 0.5), (v, 0.5)] * 6 + [(v, 0.52), (v, 0.5)] * 6 + [(v + 2 / 3.6, 0.5), (v, 0.5)] * 4
    for k, (target, soc0) in enumerate(requests):
        before = counting.calls
        plan = planner.solve(target, soc0)
        assert plan.start == 'warm' and not plan.rejected, (k, plan.rejected)
        assert plan.iterations <= KKT_MAX_STEPS
        if k >= len(requests) - 8:
            assert counting.calls == before, k
    assert counting.calls <= 2


def test_recent_factorisations_nearest_of_the_same_active_set(at_95):
    """The nearest kept linearisation of the same active set is chosen, another active set's never."""
    tr, last = at_95
    sol = last.solution
    here = tr.linearize(sol)
    p97 = np.asarray(tr.parameter_vector(97 / 3.6, 0.5))
    near = tr.newton.linearize(sol.x, sol.lam_x, sol.lam_g, p97, sets=here.sets)
    other = tr.newton.linearize(sol.x, sol.lam_x, sol.lam_g, p97)
    other.sets = tuple(mask.copy() for mask in other.sets)
    other.sets[0][np.flatnonzero(~other.sets[0])[0]] = True        # one more variable held: another active set
    recent = RecentFactorisations()
    for lin in (other, near, near):
        recent.add(lin)
    assert recent.nearest(here, p97) is near
    assert recent.nearest(here, last.solution.parameters) is here
    recent = RecentFactorisations()
    recent.add(other)
    assert recent.nearest(here, p97) is here


def test_start_multipliers_are_taken_in_the_linearisations_representation(params):
    """Free 90 km/h, its optimum's factorisation: to 92 km/h and back, the second solve starting from the first's
    multipliers (which _accept moved along the dependent rows' null directions). In the linearisation's
    representation (the dependent rows at the values its Hessian was formed with) the steps back converge without
    a refactorisation, to the optimum. (Where the planner's chain of points met it, from the seed@90 optimum, the
    multipliers as given made the steps stall at 92 -> 90 km/h and factorise again.)"""
    tr, last = _optimum(params, 90)
    sol = last.solution
    lin = tr.linearize(sol)
    assert lin.null_dependent_inverse is not None
    there = tr.solve_newton(lin, 92 / 3.6, 0.5, sol.x, lam_g0=sol.lam_g, lam_x0=sol.lam_x)
    assert there is not None and there.linearization is lin, tr.newton.last_failure
    assert np.max(np.abs(there.lam_g[lin.dependent] - lin.lam_g[lin.dependent])) > 1.0   # moved by _accept
    back = tr.solve_newton(lin, last.target_speed_mps, 0.5, there.x, lam_g0=there.lam_g, lam_x0=there.lam_x)
    assert back is not None and back.linearization is lin, tr.newton.last_failure
    assert back.iterations <= 10
    assert back.fuel_l_per_100km == pytest.approx(sol.fuel_l_per_100km, rel=IPOPT_REL)


def test_from_a_plain_ipopt_optimum_at_97_kmh(at_95):
    """The benchmark's backend row: IPOPT's plain optimum at 97 km/h (multipliers up to 1.4e5), its linearisation,
    Newton's method at 95 km/h. The least-norm multipliers are taken (their margins checked to the sign tolerance,
    where rounding at 1.4e5 leaves 3e-12) and the steps converge on that matrix to IPOPT's plain optimum at 95 km/h,
    with no refactorisation."""
    tr, last = at_95
    plain = {}
    for kmh in (95, 97):
        guess = guesses.all_guesses(tr.params, tr.spec, kmh / 3.6, 0.5)[0][1]
        plain[kmh] = tr.solve(kmh / 3.6, 0.5, guess)
        assert plain[kmh].success
    lin = tr.linearize(plain[97])
    assert np.max(np.abs(lin.lam_g)) < 100 < np.max(np.abs(plain[97].lam_g))
    newton = tr.solve_newton(lin, 95 / 3.6, 0.5, plain[97].x)
    assert newton is not None, tr.newton.last_failure
    assert newton.linearization is lin and newton.iterations <= KKT_MAX_STEPS
    assert newton.fuel_l_per_100km == pytest.approx(plain[95].fuel_l_per_100km, rel=IPOPT_REL)
