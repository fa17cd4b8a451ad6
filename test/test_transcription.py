"""The transcription as a reusable NLP: specs that differ only in their acceleration caps share one."""

import numpy as np
import pytest

from hev_cruise_planner.ocp import guesses
from hev_cruise_planner.ocp.problem import rule_b_spec
from hev_cruise_planner.ocp.transcription import Transcription, cap_structure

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
