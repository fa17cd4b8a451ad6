"""Newton's method on the KKT system where the multipliers are large (free mode 95 km/h) and where its chord steps
contract slowly (25 km/h): IPOPT's dual scaling in the convergence test, one refactorisation where the steps stall,
and a linearisation kept while it converges (issue 28). Budgets in steps and factorisations, not wall time; real
CasADi/IPOPT solves throughout."""

import numpy as np
import pytest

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
    """IPOPT's s_d: above 1 where the mean |multiplier| exceeds 100 (95 km/h), 1 at 60 km/h (unchanged there)."""
    tr, last = at_95
    sol = last.solution
    newton = tr.newton
    lin = tr.linearize(sol)
    newton._load(sol.x, sol.lam_g, sol.parameters)
    newton._residual()
    assert newton._dual_scale(lin) > 5.0
    tr60, last60 = _optimum(params, 60)
    sol60 = last60.solution
    lin60 = tr60.linearize(sol60)
    tr60.newton._load(sol60.x, sol60.lam_g, sol60.parameters)
    tr60.newton._residual()
    assert tr60.newton._dual_scale(lin60) == 1.0


def test_stalled_chord_steps_at_95_kmh(at_95, monkeypatch):
    """From the 95 km/h optimum at 97 km/h the chord steps on the 95 km/h matrix stall above KKT_TOL (the unscaled
    test, no refactorisation: no convergence); with the method as it is they converge, within the step budget, to
    IPOPT's optimum."""
    tr, last = at_95
    sol = last.solution
    v = 97 / 3.6
    ipopt = tr.solve(v, 0.5, x0=sol.x, lam_x0=sol.lam_x, lam_g0=sol.lam_g)
    assert ipopt.success
    with monkeypatch.context() as patch:
        patch.setattr(newton_module, 'KKT_REFACTOR_RESIDUAL', -1.0)
        patch.setattr(newton_module, 'DUAL_SCALE_MAX', np.inf)
        assert tr.solve_newton(tr.linearize(sol), v, 0.5, sol.x) is None
        assert tr.newton.last_failure.startswith('no convergence')
    lin = tr.linearize(sol)
    newton = tr.solve_newton(lin, v, 0.5, sol.x)
    assert newton is not None, tr.newton.last_failure
    assert newton.status == NEWTON_STATUS and newton.iterations <= KKT_MAX_STEPS
    # IPOPT's own points differ by this much here: at 95 km/h its cold solve from the mechanism's start and the
    # seeded planner's plan are 1.4e-9 apart (relative), its tolerance being on the scaled dual infeasibility
    assert newton.fuel_l_per_100km == pytest.approx(ipopt.fuel_l_per_100km, rel=IPOPT_REL)
    assert np.max(np.abs(newton.x - ipopt.x)) < 1e-6
    # with the refactorisation alone (the unscaled test) too: it is the fresh matrix that takes the steps below
    # KKT_TOL, and that matrix is the solution's linearisation from then on
    with monkeypatch.context() as patch:
        patch.setattr(newton_module, 'DUAL_SCALE_MAX', np.inf)
        alone = tr.solve_newton(tr.linearize(sol), v, 0.5, sol.x)
    assert alone is not None, tr.newton.last_failure
    assert alone.linearization.at_iterate and alone.iterations <= KKT_MAX_STEPS
    assert alone.fuel_l_per_100km == pytest.approx(ipopt.fuel_l_per_100km, rel=IPOPT_REL)
    # a later solve on it starts from its own multipliers and reaches IPOPT's optimum at 95 km/h again
    back = tr.solve_newton(alone.linearization, last.target_speed_mps, 0.5, alone.x, lam_g0=alone.lam_g,
                           lam_x0=alone.lam_x)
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
