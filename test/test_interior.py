"""Newton's method on the barrier problem (hev_cruise_planner.solvers.barrier_newton):
IPOPT's point on a small NLP and on
the closed-loop re-plans, its refusals, and its use by the closed-loop planner. Real CasADi/IPOPT solves."""

import casadi as ca
import numpy as np
import pytest

from hev_cruise_planner.ocp.closed_loop_starts import restrict_phase
from hev_cruise_planner.ocp.transcription import Transcription
from hev_cruise_planner.planning import receding as H
from hev_cruise_planner.solvers import barrier_newton
from hev_cruise_planner.solvers.barrier_newton import BARRIER_STATUS, BarrierNewton
from hev_cruise_planner.vehicle.road import GradePreview

KMH = 1 / 3.6
INF = np.inf


def _small_nlp():
    """min (x0-2)^2 + (x1-1)^2 + (x2+1)^2 + p1 sin(x0)  s.t.  x0 + x1 + x2 = p0,  -0.5 <= x0 - x1 <= 0.5,
    x2 >= 0: at p = (3, 0) the bound x2 >= 0 and the upper inequality are active."""
    x, p = ca.SX.sym('x', 3), ca.SX.sym('p', 2)
    f = (x[0] - 2) ** 2 + (x[1] - 1) ** 2 + (x[2] + 1) ** 2 + p[1] * ca.sin(x[0])
    g = ca.vertcat(x[0] + x[1] + x[2] - p[0], x[0] - x[1])
    nlp = {'x': x, 'p': p, 'f': f, 'g': g}
    bounds = dict(lbx=np.array([-INF, -INF, 0.0]), ubx=np.array([INF, INF, INF]),
                  lbg=np.array([0.0, -0.5]), ubg=np.array([0.0, 0.5]))
    return nlp, bounds


def _ipopt(nlp, bounds, p, **start):
    solver = ca.nlpsol('small', 'ipopt', nlp, {'print_time': False, 'ipopt.print_level': 0, 'ipopt.sb': 'yes',
                                               'ipopt.tol': 1e-12, 'ipopt.bound_relax_factor': 0.0})
    res = solver(x0=start.get('x0', np.zeros(3)), p=p, **bounds)
    assert solver.stats()['success']
    return {k: np.asarray(res[k]).ravel() for k in ('x', 'lam_x', 'lam_g', 'f')}


@pytest.mark.parametrize('p1', [0.0, 0.3])
def test_small_nlp_finds_ipopts_point_and_multipliers(p1):
    nlp, bounds = _small_nlp()
    start = _ipopt(nlp, bounds, [3.0, p1])
    assert start['x'][2] == pytest.approx(0.0, abs=1e-9) and start['x'][0] - start['x'][1] == pytest.approx(0.5)
    new_p = [3.1, p1]
    want = _ipopt(nlp, bounds, new_p)
    newton = BarrierNewton(nlp, **bounds, often_zero=[1])
    res = newton.solve(start['x'], start['lam_x'], start['lam_g'], new_p, tol=1e-8)
    assert res is not None, newton.last_failure
    assert res.steps <= barrier_newton.BARRIER_MAX_STEPS
    assert np.max(np.abs(res.x - want['x'])) < 1e-8
    assert res.f == pytest.approx(float(want['f'][0]), abs=1e-8)
    # CasADi's sign convention, as IPOPT's: the lower bound x2 >= 0 has a negative multiplier, the upper
    # inequality a positive one
    assert np.max(np.abs(res.lam_x - want['lam_x'])) < 1e-6 and res.lam_x[2] < 0
    assert np.max(np.abs(res.lam_g - want['lam_g'])) < 1e-6 and res.lam_g[1] > 0


def test_parameters_often_zero_give_the_same_iterates():
    """With p1 = 0 the reduced functions (p1 substituted by zero) are evaluated: the same values, the same
    point to the last bit as with the full functions."""
    nlp, bounds = _small_nlp()
    start = _ipopt(nlp, bounds, [3.0, 0.0])
    args = (start['x'], start['lam_x'], start['lam_g'], [3.1, 0.0])
    reduced, full = BarrierNewton(nlp, **bounds, often_zero=[1]), BarrierNewton(nlp, **bounds)
    assert reduced._evaluation(np.array([3.1, 0.0])) is reduced._reduced
    a, b = reduced.solve(*args, tol=1e-8), full.solve(*args, tol=1e-8)
    assert np.array_equal(a.x, b.x) and np.array_equal(a.lam_g, b.lam_g) and a.steps == b.steps


def test_refusals_say_why(monkeypatch):
    nlp, bounds = _small_nlp()
    start = _ipopt(nlp, bounds, [3.0, 0.0])
    newton = BarrierNewton(nlp, **bounds)
    assert newton.solve(start['x'], start['lam_x'], start['lam_g'], [3.1, 0.0], tol=1e-8, deadline=0.0) is None
    assert newton.last_failure == 'deadline'
    # far from the optimum, with no multipliers: this quadratic programme takes 7 steps; with fewer allowed
    # the start is refused (IPOPT is then the one to solve it)
    far = (np.array([40.0, -30.0, 5.0]), np.zeros(3), np.zeros(2), [3.1, 0.0])
    assert newton.solve(*far, tol=1e-8).steps == 7
    monkeypatch.setattr(barrier_newton, 'BARRIER_MAX_STEPS', 6)
    assert newton.solve(*far, tol=1e-8) is None
    assert newton.last_failure.startswith('no convergence in 6 steps')
    bad = start['x'].copy()
    bad[0] = np.nan
    assert newton.solve(bad, start['lam_x'], start['lam_g'], [3.1, 0.0], tol=1e-8) is None
    assert newton.last_failure == 'non-finite values'
    with pytest.raises(ValueError, match='barrier parameter'):
        newton.solve(start['x'], start['lam_x'], start['lam_g'], [3.1, 0.0], tol=barrier_newton.BARRIER_MU)


def test_a_non_finite_residual_is_refused_not_passed_over():
    """A NaN inside the NLP's functions (here the objective's sqrt of a negative number at the start) is
    refused: the error is a maximum, and CasADi's maximum, like fmax, passes over NaN."""
    nlp, bounds = _small_nlp()
    x = nlp['x']
    nlp = dict(nlp, f=nlp['f'] + ca.sqrt(x[0] - 2.5))
    newton = BarrierNewton(nlp, **bounds)
    assert newton.solve(np.array([2.0, 1.0, 0.1]), np.zeros(3), np.zeros(2), [3.1, 0.0], tol=1e-8) is None
    assert newton.last_failure == 'non-finite values'


@pytest.mark.parametrize('seed', range(6))
def test_inertia_from_the_bunch_kaufman_factors(seed):
    rng = np.random.default_rng(seed)
    n = 40
    a = rng.normal(size=(n, n))
    a = a + a.T
    a[np.arange(0, n, 3), np.arange(0, n, 3)] = 0.0         # zero diagonal entries: 2x2 pivots
    lu, ipiv, info = barrier_newton._sytrf(np.asfortranarray(a), lower=1)
    assert info == 0 and np.any(ipiv < 0)
    eig = np.linalg.eigvalsh(a)
    assert barrier_newton._inertia(lu, ipiv) == (int(np.sum(eig > 0)), int(np.sum(eig < 0)))


# --- the closed-loop re-plans ---------------------------------------------------------------------------

@pytest.fixture(scope='module')
def planner(params):
    planner = H.HorizonPlanner(params, 'free', 60.0, max_wall_time_s=30.0)   # no outcome depends on the load
    planner.prepare(60 * KMH)
    return planner


def _state_after(plan, t: float, target: float):
    """Speed, SOC and gap t seconds into a plan, on its collocation polynomials (a vehicle that follows it)."""
    phase = next(ph for ph in plan.plan.phases if ph.t_s[-1] > t)
    at = restrict_phase(phase, t, 3, 0.0, 0.0)
    return float(at.speed_mps[0]), float(at.soc[0]), target * t - float(at.distance_m[0])


def test_warm_re_plans_by_newton_match_ipopt_from_the_same_start(planner, monkeypatch):
    """Re-plans a second apart on a flat road: each is found by Newton's method on the barrier problem (no
    IPOPT call), forward-simulated like any plan, and IPOPT's warm start from the same point finds the same
    optimum."""
    target = 60 * KMH
    calls = []
    solve_barrier, solve = Transcription.solve_barrier, Transcription.solve

    def spy_barrier(tr, *args, **kwargs):
        sol = solve_barrier(tr, *args, **kwargs)
        calls.append(('barrier', tr, args, kwargs, sol))
        return sol

    def spy_solve(tr, *args, **kwargs):
        calls.append(('ipopt', tr, args, kwargs, None))
        return solve(tr, *args, **kwargs)

    monkeypatch.setattr(Transcription, 'solve_barrier', spy_barrier)
    monkeypatch.setattr(Transcription, 'solve', spy_solve)
    plan = planner.plan(target, 0.5, target)
    assert plan.kind == 'pulse_glide'
    converged = 0
    for _ in range(4):
        v, soc, gap = _state_after(plan, 1.0, target)
        calls.clear()
        plan = planner.plan(v, soc, target, gap_m=gap, soc_reference=0.5, engine_on=False, elapsed_s=1.0)
        assert plan.kind == 'pulse_glide', plan.rejected
        kinds = [c[0] for c in calls]
        if plan.start == 'warm' and kinds == ['barrier']:
            converged += 1
            _, tr, args, kwargs, sol = calls[0]
            assert sol.status == BARRIER_STATUS and sol.converged and plan.plan.converged
            assert abs(plan.plan.forward_sim.fuel_rel_error) < 1e-5
            ipopt = solve(tr, *args[:3], **kwargs)
            assert ipopt.success
            assert sol.fuel_l_per_100km <= ipopt.fuel_l_per_100km + 1e-8     # the objective: no dearer
            assert sol.fuel_l_per_100km == pytest.approx(ipopt.fuel_l_per_100km, abs=1e-6)
            assert np.max(np.abs(sol.x - ipopt.x)) < 1e-3
    assert converged >= 3          # measured: 113 of 113 flat re-plans of a drive (module docstring)


def test_a_refused_newton_re_plan_goes_to_ipopt(planner, monkeypatch):
    target = 60 * KMH
    first = planner.plan(target, 0.5, target)
    v, soc, gap = _state_after(first, 1.0, target)
    monkeypatch.setattr(barrier_newton, 'BARRIER_MAX_STEPS', 0)    # no step allowed: the warm start is no KKT point
    second = planner.plan(v, soc, target, gap_m=gap, soc_reference=0.5, engine_on=False, elapsed_s=1.0)
    assert second.kind == 'pulse_glide' and second.start == 'warm'
    assert second.rejected['warm/barrier'].startswith('no convergence in 0 steps')
    assert second.plan.converged


def test_on_a_grade_the_warm_re_plan_is_ipopts(planner, monkeypatch):
    target = 60 * KMH
    hill = GradePreview(10.0, 0.0, np.full(40, 1.0))
    first = planner.plan(target, 0.5, target, grade_preview=hill)
    assert first.kind == 'pulse_glide'
    v, soc, gap = _state_after(first, 1.0, target)
    tried = []
    monkeypatch.setattr(Transcription, 'solve_barrier', lambda *a, **k: tried.append(1))
    second = planner.plan(v, soc, target, grade_preview=hill, gap_m=gap, soc_reference=0.5, engine_on=False,
                          elapsed_s=1.0)
    assert second.kind == 'pulse_glide' and tried == [] and 'warm/barrier' not in second.rejected
