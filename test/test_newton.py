"""Newton's method on the KKT system (hev_cruise_planner.newton): the same optima as IPOPT, refusals when
the active set changes, and its use by the planner. Real CasADi/IPOPT solves throughout."""

import numpy as np
import pytest

from hev_cruise_planner.newton import NEWTON_STATUS
from hev_cruise_planner.planner import CruisePlanner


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
