"""HorizonPlanner.plan as a hostile caller uses it (issue 29's Python API), with real solves.

The contract of ``CruisePlanner.solve`` (test_fuzz_core.py): bad input gives one InvalidRequest with a
one-line reason and changes nothing (the next plan's warm start is the one before); anything else is a plan
whose every figure is finite, whose setpoints stay within the vehicle's limits, and whose corrected fuel is
what HorizonPlan documents. Property-based (hypothesis) and one test per case the issue lists.
"""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hev_cruise_planner.errors import InvalidRequest, PlanningError
from hev_cruise_planner.planning.horizon_defaults import DEFAULT_PLAN_ITERATIONS
from hev_cruise_planner.planning.outcomes import PlanKind
from hev_cruise_planner.planning.receding import HorizonPlanner
from hev_cruise_planner.vehicle import model
from hev_cruise_planner.vehicle.equivalence import corrected_fuel_l
from hev_cruise_planner.vehicle.road import MAX_GRADE_PERCENT, GradePreview

KMH = 1 / 3.6
NAN, INF = float('nan'), float('inf')
SETTINGS = dict(deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                      HealthCheck.too_slow], derandomize=True)
ANY_FLOAT = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 5e-324, -1.0, 1e308, -1e308, 0.3, 0.5, 0.8, 2.0, 16.7]),
    st.floats(min_value=-100.0, max_value=100.0))
ANYTHING = st.one_of(ANY_FLOAT, st.none(), st.booleans(), st.integers(-3, 3), st.text(max_size=3),
                     st.just([0.5]), st.just(10 ** 400))


@pytest.fixture(scope='module')
def planner(params):
    planner = HorizonPlanner(params, 'free', 60.0, max_plan_iterations=DEFAULT_PLAN_ITERATIONS)
    planner.prepare(60 * KMH)
    return planner


def assert_plan_sound(planner: HorizonPlanner, r) -> None:
    p = planner.params
    assert r.kind in (PlanKind.PULSE_GLIDE, PlanKind.HOLD)
    for name in ('corrected_fuel_l', 'hold_corrected_fuel_l', 'distance_m', 'hold_distance_m', 'horizon_s',
                 'corrected_l_per_100km', 'hold_corrected_l_per_100km', 'solve_time_s'):
        assert math.isfinite(getattr(r, name)), name
    assert r.distance_m > 0 and r.hold_distance_m > 0 and r.horizon_s > 0
    assert r.corrected_l_per_100km <= r.hold_corrected_l_per_100km + 1e-12     # never dearer than holding
    samples = r.resample(0.1)
    for key, values in samples.items():
        assert np.all(np.isfinite(values)), key
    assert np.all(samples['engine_power_w'] >= 0.0) and np.all(samples['engine_power_w'] <= p.engine.power_max)
    assert np.all(samples['soc'] >= p.battery.soc_min) and np.all(samples['soc'] <= p.battery.soc_max)
    # the motor's drive within its limit (a braking demand beyond its regeneration goes to the friction brake)
    assert np.all(samples['motor_power_w'] <= p.motor.power_max + 1e-3)


def unchanged(planner, before) -> bool:
    """The planner holds the very objects it held at ``before`` (its checkpoint: the last confirmed plan and the
    refused point that starts the next re-plan)."""
    now = planner.checkpoint()
    return len(now) == len(before) and all(a is b for a, b in zip(now, before))


def plan_or_refuse(planner, *args, **kwargs):
    """The plan, or None after an InvalidRequest that left the planner as it was."""
    before = planner.checkpoint()
    try:
        r = planner.plan(*args, **kwargs)
    except InvalidRequest as exc:
        assert str(exc) and '\n' not in str(exc)
        assert unchanged(planner, before)
        return None
    assert_plan_sound(planner, r)
    return r


# --- each case of issue 29, and its neighbours ---------------------------------------------------------------

def _preview(values, step_m=40.0, s0_m=0.0):
    return GradePreview(step_m, s0_m, np.asarray(values, dtype=float))


BAD = {
    'soc_reference text': dict(soc_reference='x'),
    'soc_reference nan': dict(soc_reference=NAN),
    'soc_reference inf': dict(soc_reference=INF),
    'soc_reference outside the battery limits': dict(soc_reference=0.95),
    'grade_preview text': dict(grade_preview='garbage'),
    'grade_preview nan sample': dict(grade_preview=_preview([0.0, NAN, 1.0])),
    'grade_preview steeper than any road': dict(grade_preview=_preview([0.0, MAX_GRADE_PERCENT + 1.0])),
    'grade_preview of no step': dict(grade_preview=_preview([0.0, 1.0], step_m=0.0)),
    'grade_preview nan origin': dict(grade_preview=_preview([0.0, 1.0], s0_m=NAN)),
    'grade_preview of text samples': dict(grade_preview=GradePreview(40.0, 0.0, 'abc')),
    'gap_m nan': dict(gap_m=NAN),
    'gap_m inf': dict(gap_m=INF),
    'gap_m text': dict(gap_m='x'),
    'first_min_s nan': dict(first_min_s=NAN),
    'first_min_s negative': dict(first_min_s=-5.0),
    'first_min_s inf': dict(first_min_s=INF),
    'elapsed_s negative': dict(elapsed_s=-1.0),
    'elapsed_s nan': dict(elapsed_s=NAN),
    'elapsed_s inf': dict(elapsed_s=INF),
    'engine_on text': dict(engine_on='no'),
    'engine_on number': dict(engine_on=1),
    'target speed too large an int': dict(target_speed_mps=10 ** 400),
}


@pytest.mark.parametrize('case', BAD, ids=list(BAD))
def test_bad_arguments_are_one_invalid_request_that_changes_nothing(planner, case):
    args = dict(v0_mps=60 * KMH, soc0=0.5, target_speed_mps=60 * KMH)
    warm = planner.plan(**args)                 # the warm start the refused request must leave alone
    assert warm.kind is PlanKind.PULSE_GLIDE
    before = planner.checkpoint()
    with pytest.raises(InvalidRequest) as info:
        planner.plan(**{**args, **BAD[case]})
    assert str(info.value) and '\n' not in str(info.value), str(info.value)
    assert unchanged(planner, before)


def test_the_good_neighbours_of_the_bad_arguments_plan(planner):
    """What stays accepted: a negative gap (ahead of the virtual vehicle), no time elapsed, numpy's bool, a
    SOC reference at a battery limit, a flat and a steep preview within the limit, an empty minimum time."""
    v = 60 * KMH
    planner.plan(v, 0.5, v)
    for kwargs in (dict(gap_m=-30.0), dict(gap_m=1e6), dict(elapsed_s=0.0), dict(engine_on=np.bool_(True)),
                   dict(soc_reference=planner.params.battery.soc_min), dict(first_min_s=0.0),
                   dict(grade_preview=_preview(np.zeros(80))),
                   dict(grade_preview=_preview(np.full(80, MAX_GRADE_PERCENT)))):
        assert plan_or_refuse(planner, v, 0.5, v, **kwargs) is not None, kwargs


@pytest.mark.parametrize('mode, v0_kmh, target_kmh', [('free', 142.8, 60.0), ('fixed', 142.8, 30.0)])
def test_a_measured_speed_far_above_the_target(params, mode, v0_kmh, target_kmh):
    """Issue 29: 142.8 km/h measured against a 60 km/h target (fixed mode: 30 km/h) gave corrected fuels of
    -1.59 and -5.15 l/100 km. The corrected fuel is the planner's comparison of a plan with holding the target
    from the same state: fuel burnt plus start penalties plus the fuel equivalents of the SOC and speed the plan
    leaves against the target state (HorizonPlan.corrected_fuel_l). A vehicle measured this far above the target
    brings kinetic energy that a plan regenerates into the battery on its way down: the SOC left above the
    reference is a credit larger than the fuel burnt, and the figure is negative. It is not a consumption, and
    a plan reports it as what it is: the same number as its terms, finite, its credit the SOC, and never more
    than the measured kinetic energy above the target's at the equivalence's efficiency."""
    planner = HorizonPlanner(params, mode, 60.0, max_plan_iterations=DEFAULT_PLAN_ITERATIONS)
    v0, target = v0_kmh * KMH, target_kmh * KMH
    r = plan_or_refuse(planner, v0, 0.5, target)
    assert r is not None
    hold = r.hold
    req = planner.request(v0, 0.5, target)
    assert r.hold_corrected_fuel_l == corrected_fuel_l(params, hold.fuel_l, hold.starts, planner.start_penalty_l,
                                                       req.soc_end, hold.final_soc, hold.final_speed_mps, target)
    assert r.hold_corrected_fuel_l < 0 <= hold.fuel_l                 # the credit of the regenerated energy
    assert hold.final_soc > req.soc_end and hold.final_speed_mps == pytest.approx(target, abs=0.5)
    # the credit is at most the measured kinetic energy above the target's, at the sweet spot's efficiency
    surplus_l = 0.5 * params.vehicle.mass * (v0 ** 2 - target ** 2) / (
        model.best_efficiency_point(params)[1] * params.vehicle.cvt_efficiency) / params.fuel.energy_per_litre
    assert -r.hold_corrected_fuel_l < surplus_l


# --- any request -----------------------------------------------------------------------------------------------

@st.composite
def previews(draw):
    kind = draw(st.sampled_from(['none', 'flat', 'wave', 'random', 'bad']))
    if kind == 'none':
        return None
    n = draw(st.integers(2, 120))
    if kind == 'flat':
        return _preview(np.zeros(n))
    if kind == 'wave':
        return _preview(draw(st.floats(-MAX_GRADE_PERCENT, MAX_GRADE_PERCENT)) * np.sin(np.arange(n) / 7.0))
    if kind == 'random':
        return _preview(draw(st.lists(st.floats(-MAX_GRADE_PERCENT, MAX_GRADE_PERCENT), min_size=n, max_size=n)))
    return draw(st.one_of(st.just('garbage'), st.just(_preview([0.0, NAN])), st.just(_preview([0.0, 31.0])),
                          st.just(GradePreview(-40.0, 0.0, np.zeros(3)))))


@settings(max_examples=60, **SETTINGS)
@given(v0=st.one_of(st.floats(2.0, 45.0), ANY_FLOAT), soc=st.one_of(st.floats(0.3, 0.8), ANY_FLOAT),
       target=st.one_of(st.sampled_from([60 * KMH, 40 * KMH, 130 * KMH]), ANY_FLOAT), preview=previews(),
       gap=ANYTHING, soc_reference=ANYTHING, engine_on=ANYTHING, first_min_s=ANYTHING, elapsed_s=ANYTHING)
def test_any_request_is_a_sound_plan_or_an_invalid_request_that_changes_nothing(
        planner, v0, soc, target, preview, gap, soc_reference, engine_on, first_min_s, elapsed_s):
    try:
        plan_or_refuse(planner, v0, soc, target, preview, gap, soc_reference=soc_reference, engine_on=engine_on,
                       first_min_s=first_min_s, elapsed_s=elapsed_s)
    except PlanningError as exc:          # allowed by the contract (no usable plan), with a reason
        assert str(exc) and '\n' not in str(exc)


@st.composite
def good_previews(draw):
    preview = draw(previews())
    if isinstance(preview, str) or preview is None or preview.step_m <= 0:
        return None
    values = preview.values
    return preview if np.all(np.isfinite(values) & (np.abs(values) <= MAX_GRADE_PERCENT)) else None


@settings(max_examples=30, **SETTINGS)
@given(v0_kmh=st.floats(10.0, 140.0), soc=st.floats(0.3, 0.8), target_kmh=st.sampled_from([60.0, 40.0, 130.0]),
       preview=good_previews(), gap=st.floats(-1e3, 1e3), soc_reference=st.one_of(st.none(), st.floats(0.3, 0.8)),
       engine_on=st.one_of(st.none(), st.booleans()), first_min_s=st.floats(0.0, 20.0),
       elapsed_s=st.one_of(st.none(), st.floats(0.0, 5.0)))
def test_every_valid_request_is_a_sound_plan(planner, v0_kmh, soc, target_kmh, preview, gap, soc_reference,
                                             engine_on, first_min_s, elapsed_s):
    """Within the ranges, every request plans (or, at worst, is a PlanningError with a reason): no refusal."""
    try:
        r = plan_or_refuse(planner, v0_kmh * KMH, soc, target_kmh * KMH, preview, gap, soc_reference=soc_reference,
                           engine_on=engine_on, first_min_s=first_min_s, elapsed_s=elapsed_s)
    except PlanningError as exc:
        assert str(exc) and '\n' not in str(exc)
        return
    assert r is not None
