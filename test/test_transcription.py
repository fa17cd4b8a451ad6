"""The transcription as a reusable NLP: specs that differ only in their acceleration caps share one; every
backend solves it through one interface."""

import numpy as np
import pytest

from hev_cruise_planner.kinds import Mode
from hev_cruise_planner.ocp import guesses
from hev_cruise_planner.ocp.problem import ProblemSpec, pulse_glide_spec, rule_b_spec
from hev_cruise_planner.ocp.transcription import Transcription, cap_structure
from hev_cruise_planner.solvers.backend import BACKENDS

V = 40 / 3.6


def _start(params, spec):
    return guesses.speed_pulse_and_glide(params, spec, V, 0.5, 9e3)


def test_a_cap_is_a_bound_the_built_nlp_takes_without_rebuilding(params):
    built = Transcription(params, rule_b_spec(0.3, 20.0))
    spec = rule_b_spec(1.0, 20.0)
    shared = built.for_spec(spec)
    assert shared.spec == spec and shared.solver is built.solver       # nothing built
    assert built.for_spec(built.spec) is built
    assert built.spec == rule_b_spec(0.3, 20.0)                      # the original keeps its own cap
    fresh = Transcription(params, spec)
    a, b = shared.solve(V, 0.5, _start(params, spec)), fresh.solve(V, 0.5, _start(params, spec))
    assert a.success and b.success
    # the same NLP with the same bounds: the same iterates to the last bit
    assert a.fuel_l_per_100km == b.fuel_l_per_100km and a.iterations == b.iterations
    assert np.array_equal(a.x, b.x)
    # and the cap does bind differently from the built one's
    c = built.solve(V, 0.5, _start(params, built.spec))
    assert c.success and c.fuel_l_per_100km > a.fuel_l_per_100km + 1e-3


def test_only_the_caps_may_differ(params):
    built = Transcription(params, rule_b_spec(0.3, 20.0))
    assert cap_structure(rule_b_spec(0.3, 20.0)) == cap_structure(rule_b_spec(2.0, 20.0))
    with pytest.raises(ValueError, match='more than their acceleration caps'):
        built.for_spec(rule_b_spec(0.3, 20.0, n_points=10))
    with pytest.raises(ValueError, match='more than their acceleration caps'):
        built.for_spec(rule_b_spec(0.3, 30.0))


def test_every_backend_takes_a_start_and_finds_plain_ipopts_point(params):
    """From the optimum 1 km/h away (its point, its multipliers and, for Newton's method on the KKT system,
    its linearisation), each backend finds the point that a plain IPOPT solve finds from the same point.
    Each stops where its optimality error is below the tolerance (1e-8), so their objectives agree to about
    that (1e-14 to 3e-8 l/100 km measured here and at 40 and 60 km/h in free mode); another local optimum
    differs by 1e-3 or more."""
    tr = Transcription(params, pulse_glide_spec('fixed', 100.0), tol=1e-8)
    v, new = 30 / 3.6, 31 / 3.6
    sol = tr.solve(v, 0.5, guesses.all_guesses(params, tr.spec, v, 0.5)[0][1])
    assert sol.converged
    plain = tr.backend('ipopt').solve(tr.start(new, 0.5, x0=sol.x))
    assert plain.success and plain.status == 'Solve_Succeeded'
    for name in BACKENDS:
        start = tr.start(new, 0.5, x0=sol.x, lam_x0=sol.lam_x, lam_g0=sol.lam_g,
                         linearization=tr.linearize(sol) if name == 'kkt_newton' else None)
        res = tr.backend(name).solve(start)
        assert res.success, (name, res.failure)
        assert res.f == pytest.approx(plain.f, abs=1e-6), name
        assert res.x.shape == res.lam_x.shape == plain.x.shape and res.lam_g.shape == plain.lam_g.shape
        found = tr.solution(res, start, new)
        assert found.converged and found.phases[0].speed_mps[0] == pytest.approx(new, abs=1e-9)
    # the warm starts: from the point and its multipliers, fewer iterations than the cold one
    warm = tr.backend('ipopt_warm').solve(tr.start(new, 0.5, x0=sol.x, lam_x0=sol.lam_x, lam_g0=sol.lam_g))
    assert warm.iterations < plain.iterations


def test_a_backend_declines_with_a_reason_or_refuses_a_start_it_cannot_take(params):
    tr = Transcription(params, pulse_glide_spec('fixed', 100.0), tol=1e-8)
    v = 30 / 3.6
    sol = tr.solve(v, 0.5, guesses.all_guesses(params, tr.spec, v, 0.5)[0][1])
    bad = tr.start(v, 0.5, x0=sol.x + 1.0)               # no NLP point: Newton's method declines
    res = tr.backend('kkt_newton').solve(bad)
    assert not res.success and res.failure == 'the start is not feasible' and res.x is None
    for name in ('ipopt_warm', 'barrier_newton'):         # these need the multipliers
        with pytest.raises(ValueError, match='multipliers'):
            tr.backend(name).solve(tr.start(v, 0.5, x0=sol.x))
    with pytest.raises(ValueError, match='no backend'):
        tr.backend('newton')


def test_a_spec_holds_its_mode_as_the_member():
    spec = pulse_glide_spec('free', 20.0)
    assert spec.mode is Mode.FREE and spec.mode == 'free'
    assert ProblemSpec(Mode.FIXED, 100.0, spec.phases).mode is Mode.FIXED
    assert spec == pulse_glide_spec(Mode.FREE, 20.0) and hash(spec) == hash(pulse_glide_spec(Mode.FREE, 20.0))
    with pytest.raises(ValueError, match="mode must be 'free' or 'fixed'"):
        ProblemSpec('cruise', 20.0, spec.phases)
