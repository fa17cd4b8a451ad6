"""Convergence of the knotted LGL solution in the number of points per phase (5 to 30).

With the engine switch on the knot, each phase is smooth and the LGL solution converges spectrally: the
fuel settles to 1e-8 relative by 10 points per phase, and forward simulation of the interpolated controls
reproduces the plan to better than 1e-6 at every N (the planner rejects worse points).
"""

import pytest

from hev_cruise_planner.planning.periodic import CruisePlanner

NODES = (5, 8, 10, 15, 20, 30)


@pytest.fixture(scope='module', params=[('free', 20), ('free', 60), ('fixed', 20)], ids=str)
def series(request, params):
    mode, speed_kmh = request.param
    # no seed library: each plan is the cold solve at the target (what a seed at that speed would be)
    return mode, {n: CruisePlanner(params, mode=mode, nodes_per_phase=n, seed_speeds_kmh=()).solve(speed_kmh / 3.6,
                                                                                                  0.5)
                  for n in NODES}


def test_fuel_converges_in_n(series):
    mode, plans = series
    reference = plans[30].fuel_l_per_100km
    errors = {n: abs(plans[n].fuel_l_per_100km - reference) / reference for n in NODES}
    assert errors[5] < 5e-3, errors           # already within 0.5 % with 5 points
    for n in (10, 15, 20):
        assert errors[n] < 1e-8, errors        # spectral: converged by 10 points
    assert len({plans[n].strategy for n in NODES}) == 1


def test_forward_simulation_mismatch_small_at_every_n(series):
    mode, plans = series
    for n, plan in plans.items():
        fs = plan.forward_sim
        assert abs(fs.fuel_rel_error) < 1e-5, (n, fs)
        if n >= 10:
            assert abs(fs.fuel_rel_error) < 1e-9, (n, fs)
            assert abs(fs.terminal_speed_error_mps) < 1e-8, (n, fs)
