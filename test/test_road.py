"""Road grade: the model's grade term (floats, NumPy, CasADi) and the grade profiles of road.py."""

import math

import casadi as ca
import numpy as np
import pytest

from hev_cruise_planner.vehicle import model
from hev_cruise_planner.vehicle.road import (
    MAX_GRADE_PERCENT,
    GradePreview,
    GradeProfile,
    layout_label,
    parse_layout_label,
    preview_grade,
    rolling_hills,
)

# --- the model's grade term ----------------------------------------------------------------------------

def test_no_grade_is_bit_identical_and_zero_grade_equals_it(params):
    v = np.linspace(2.0, 40.0, 77)
    veh = params.vehicle
    eq4 = (0.5 * veh.drag_coefficient * veh.air_density * veh.frontal_area * v ** 2
           + veh.mass * veh.gravity * veh.rolling_resistance)
    assert np.array_equal(model.road_load_force(params, v), eq4)
    assert np.array_equal(model.road_load_force(params, v, 0.0), eq4)
    assert np.array_equal(model.acceleration(params, v, 5e3, -1e3, 0.0), model.acceleration(params, v, 5e3, -1e3))
    assert model.cruise_wheel_power(params, 20 / 3.6, 0.0) == model.cruise_wheel_power(params, 20 / 3.6)


def test_grade_force_is_m_g_f_cos_plus_sin_of_atan(params):
    veh = params.vehicle
    for grade in (-30.0, -3.0, 0.5, 3.0, 12.0, 30.0):
        theta = math.atan(grade / 100.0)
        expected = (veh.mass * veh.gravity * (veh.rolling_resistance * math.cos(theta) + math.sin(theta))
                    + 0.5 * veh.drag_coefficient * veh.air_density * veh.frontal_area * 15.0 ** 2)
        assert model.road_load_force(params, 15.0, grade) == pytest.approx(expected, rel=1e-14)
    # uphill costs, downhill gives: 3 % at 60 km/h is about 427 N of gravity
    v = 60 / 3.6
    up, down = model.cruise_wheel_power(params, v, 3.0), model.cruise_wheel_power(params, v, -3.0)
    flat = model.cruise_wheel_power(params, v)
    assert up - flat == pytest.approx(veh.mass * veh.gravity * 0.03 * v, rel=2e-3)
    assert down < 0 < flat < up


def test_grade_works_in_casadi_sx_like_in_numpy(params):
    v, pe, pm, g = ca.SX.sym('v'), ca.SX.sym('pe'), ca.SX.sym('pm'), ca.SX.sym('g')
    f = ca.Function('acc', [v, pe, pm, g], [model.acceleration(params, v, pe, pm, g)])
    for args in ((10.0, 8e3, -2e3, 4.0), (25.0, 0.0, 3e3, -6.0), (5.0, 1e3, 0.0, 0.0)):
        assert float(f(*args)) == pytest.approx(model.acceleration(params, *args), rel=1e-13, abs=1e-15)
    grades = np.array([-5.0, 0.0, 5.0])
    assert np.allclose(model.road_load_force(params, 20.0, grades),
                       [model.road_load_force(params, 20.0, g_) for g_ in grades], rtol=1e-15)


# --- profiles ------------------------------------------------------------------------------------------

def write(tmp_path, text, name='road.csv'):
    path = tmp_path / name
    path.write_text(text)
    return str(path)


def test_csv_profile_interpolates_linearly_and_is_flat_outside(tmp_path):
    path = write(tmp_path, '# a test road\ndistance_m,grade_percent\n100,0\n200,4\n\n400,-2\n')
    road = GradeProfile.from_csv(path)
    assert road.grade_percent(150.0) == pytest.approx(2.0)
    assert road.grade_percent(300.0) == pytest.approx(1.0)
    assert road.grade_percent(399.0) == pytest.approx(-1.97)
    assert road.grade_percent(50.0) == 0.0 and road.grade_percent(-10.0) == 0.0    # flat before its start
    assert road.grade_percent(400.0) == -2.0 and road.grade_percent(401.0) == 0.0  # flat beyond its end
    assert road.end_m == 400.0 and not road.is_flat()
    s = np.array([0.0, 150.0, 300.0, 1000.0])
    assert np.allclose(road.grade_percent(s), [0.0, 2.0, 1.0, 0.0])


@pytest.mark.parametrize('text, reason', [
    ('', 'header'),
    ('distance,grade\n0,1\n10,2\n', 'header'),
    ('0,1\n10,2\n', 'header'),
    ('distance_m,grade_percent\n0,1\n', 'at least two'),
    ('distance_m,grade_percent\n0,1\n0,2\n', 'strictly increasing'),
    ('distance_m,grade_percent\n0,1\n20,2\n10,2\n', 'strictly increasing'),
    ('distance_m,grade_percent\n0,1\n10,nan\n', 'not a finite'),
    ('distance_m,grade_percent\n0,1\nnan,1\n', 'not a finite'),
    ('distance_m,grade_percent\n0,1\n10,35\n', 'beyond'),
    ('distance_m,grade_percent\n0,-31\n10,1\n', 'beyond'),
    ('distance_m,grade_percent\n0,1\n10,abc\n', 'not a number'),
    ('distance_m,grade_percent\n0,1,2\n10,1\n', 'expected 2 values'),
])
def test_bad_csv_files_give_one_clear_value_error(tmp_path, text, reason):
    path = write(tmp_path, text)
    with pytest.raises(ValueError) as info:
        GradeProfile.from_csv(path)
    message = str(info.value)
    assert reason in message and '\n' not in message and path in message


def test_unreadable_grade_file_is_a_value_error(tmp_path):
    with pytest.raises(ValueError, match='cannot read'):
        GradeProfile.from_csv(str(tmp_path / 'missing.csv'))
    binary = tmp_path / 'binary.csv'
    binary.write_bytes(b'\xff\xfe\x00\x81')
    with pytest.raises(ValueError):
        GradeProfile.from_csv(str(binary))


def test_constant_and_sample_profiles_and_their_errors():
    assert GradeProfile.constant(2.5).grade_percent(1e6) == 2.5
    assert np.all(GradeProfile.constant(-1.0).grade_percent(np.arange(3.0)) == -1.0)
    assert GradeProfile.flat().is_flat() and GradeProfile.flat().end_m == math.inf
    road = GradeProfile.from_samples([0.0, 2.0, 4.0], step_m=10.0, s0_m=5.0)
    assert road.grade_percent(10.0) == pytest.approx(1.0) and road.grade_percent(30.0) == 0.0
    for bad in (dict(values=[1.0, 2.0], step_m=0.0), dict(values=[1.0, 2.0], step_m=float('nan')),
                dict(values=[1.0, 40.0], step_m=1.0), dict(values=[1.0, 2.0], step_m=1.0, s0_m=float('inf'))):
        with pytest.raises(ValueError):
            GradeProfile.from_samples(**bad)
    with pytest.raises(ValueError, match='beyond'):
        GradeProfile.constant(MAX_GRADE_PERCENT + 1)
    with pytest.raises(ValueError):
        GradeProfile.constant('steep')


def test_layout_label_round_trip_and_tolerant_parse():
    label = layout_label(10.0, 0.0)
    assert label == 'distance;step_m=10.0;s0_m=0.0;unit=percent'
    preview = parse_layout_label(label, [0.0, 1.0, 2.0])
    assert preview.step_m == 10.0 and preview.s0_m == 0.0 and preview.label() == label
    assert parse_layout_label('distance;step_m=10;s0_m=0;unit=percent', [1.0, 1.0]).step_m == 10.0
    assert parse_layout_label('distance;step_m=5', [1.0]).s0_m == 0.0          # s0 and unit optional
    for bad_label, values in (('time;step_m=10', [1.0]), ('distance;s0_m=0', [1.0]),
                              ('distance;step_m=-1', [1.0]), ('distance;step_m=10;unit=rad', [1.0]),
                              ('distance;step_m=10;junk', [1.0]), ('distance;step_m=10', []),
                              ('distance;step_m=10', [float('nan')]), ('distance;step_m=10', [50.0])):
        with pytest.raises(ValueError):
            parse_layout_label(bad_label, values)


def test_preview_samples_the_road_ahead_and_casadi_interpolates_it_the_same():
    road = rolling_hills(3.0, 2000.0, 20000.0)
    preview = road.preview(1234.0, 1500.0, 10.0)
    assert isinstance(preview, GradePreview) and preview.values.size == 151 and preview.length_m == 1500.0
    assert np.allclose(preview.values, road.grade_percent(1234.0 + 10.0 * np.arange(151)))
    # linear between samples, the same as the profile up to the profile's own sampling
    rel = np.linspace(-20.0, 1520.0, 301)
    assert np.allclose(preview.grade_percent(rel)[(rel >= 0) & (rel <= 1500)],
                       road.grade_percent(1234.0 + rel[(rel >= 0) & (rel <= 1500)]), atol=3e-3)
    assert preview.grade_percent(-1.0) == 0.0 and preview.grade_percent(1501.0) == 0.0
    # the CasADi form with the samples as parameters equals the NumPy interpolation, also outside
    s, g = ca.SX.sym('s'), ca.SX.sym('g', preview.values.size)
    f = ca.Function('grade', [s, g], [preview_grade(g, preview.step_m, s)])
    for x in rel[(rel >= 0) & (rel <= 1500)]:
        assert float(f(x, preview.values)) == pytest.approx(preview.grade_percent(x), abs=1e-12)
    # outside: continuous, to zero over one step
    assert float(f(-5.0, preview.values)) == pytest.approx(0.5 * preview.values[0], abs=1e-12)
    assert float(f(1505.0, preview.values)) == pytest.approx(0.5 * preview.values[-1], abs=1e-12)
    assert float(f(-10.0, preview.values)) == 0.0 and float(f(1511.0, preview.values)) == 0.0
    # the alternative the docstring names: CasADi's parametric linear interpolant, equal between the samples
    interp = ca.interpolant('grade', 'linear', [preview.s0_m + preview.step_m * np.arange(preview.values.size)], 1)
    fi = ca.Function('grade_i', [s, g], [interp(s, g)])
    for x in rel[(rel >= 0) & (rel <= 1500)]:
        assert float(fi(x, preview.values)) == pytest.approx(preview.grade_percent(x), abs=1e-12)
    assert preview_grade([1.0, 3.0], 10.0, 5.0) == pytest.approx(2.0)         # plain floats too
    shifted = GradePreview(step_m=10.0, s0_m=20.0, values=np.array([1.0, 3.0]))
    assert float(preview_grade(shifted.values, 10.0, 25.0, s0_m=20.0)) == pytest.approx(shifted.grade_percent(25.0))
    # a received preview as an absolute profile
    assert preview.to_profile(1234.0).grade_percent(1234.0 + 500.0) == pytest.approx(road.grade_percent(1734.0))
    with pytest.raises(ValueError):
        road.preview(0.0, -1.0)



def test_rounded_preview_is_smooth_close_to_linear_and_the_same_in_casadi():
    """rounding_steps > 0: the interpolant with its corners rounded; NumPy and CasADi agree, the slope is
    continuous where the linear one jumps, and the grade stays within r/2 x the slope change of the linear one
    (plus the far ramps' r^2 / 4|x| tails)."""
    rng = np.random.default_rng(3)
    values = rng.uniform(-3.0, 3.0, 12)
    step, r = 40.0, 1.0
    linear = GradePreview(step, 0.0, values)
    rounded = GradePreview(step, 0.0, values, rounding_steps=r)
    s, g = ca.SX.sym('s'), ca.SX.sym('g', values.size)
    f = ca.Function('grade', [s, g], [preview_grade(g, step, s, rounding_steps=r)])
    grid = np.linspace(-60.0, 12 * step + 60.0, 2001)
    numpy_values = rounded.grade_percent(grid)
    casadi_values = np.array([float(f(x, values)) for x in grid])
    assert np.allclose(numpy_values, casadi_values, atol=1e-12)
    assert float(preview_grade(list(values), step, 123.0, rounding_steps=r)) == pytest.approx(
        rounded.grade_percent(123.0), abs=1e-12)                                    # plain floats too
    c = np.abs(np.diff(np.concatenate((values[:1], values, values[-1:])), 2)).max()   # held flat at the ends
    inside = (grid >= 0) & (grid <= 11 * step)
    assert np.max(np.abs(numpy_values - linear.grade_percent(grid))[inside]) <= 0.5 * r * c * 1.5
    # smooth: at a sample the one-sided slopes agree (the linear one's differ by the second difference)
    h = 1e-4
    for k in range(1, 11):
        x = k * step
        left = (rounded.grade_percent(x) - rounded.grade_percent(x - h)) / h
        right = (rounded.grade_percent(x + h) - rounded.grade_percent(x)) / h
        assert abs(left - right) < 1e-4
    # a linear grade is kept far from the preview's ends (their corners' tails fall off as r^2 c / 4|x|);
    # a flat preview is exactly 0
    ramp = GradePreview(step, 0.0, 0.1 * np.arange(40.0), rounding_steps=r)
    assert ramp.grade_percent(20.5 * step) == pytest.approx(2.05, abs=5e-3)
    assert np.all(GradePreview(step, 0.0, np.zeros(8), rounding_steps=r).grade_percent(grid) == 0.0)
    with pytest.raises(ValueError):
        preview_grade(g, step, s, rounding_steps=-1.0)


def test_rounded_preview_keeps_the_grade_at_the_vehicle():
    # The plan starts at the first sample, on a hill: the rounding must not move the grade there (dropping to 0
    # outside the samples made a corner as large as the grade itself: 2.75 % came out 1.97 %; holding the
    # first sample flat before it made one of the first segment's slope: 0.19 points off on the 40 m samples
    # of the planner, where a 3 % hill crosses level). r = 0.5: the planner's free-mode rounding.
    hills = 3.0 * np.sin(2 * np.pi * (370.0 + 20.0 * np.arange(60)) / 2000.0)       # 3 % hills, 20 m samples
    linear, rounded = GradePreview(20.0, 0.0, hills), GradePreview(20.0, 0.0, hills, rounding_steps=0.5)
    span = np.linspace(0.0, 59 * 20.0, 1181)
    # within r ln 2 x the largest slope change (0.07 % at the first sample) of the linear grade, end to end
    assert np.max(np.abs(rounded.grade_percent(span) - linear.grade_percent(span))) < 0.025
    assert rounded.grade_percent(0.0) == pytest.approx(hills[0], abs=0.002)
    crossing = 3.0 * np.sin(2 * np.pi * 40.0 * np.arange(40) / 2000.0)             # 40 m samples, from level
    first = np.linspace(0.0, 40.0, 41)
    assert np.max(np.abs(GradePreview(40.0, 0.0, crossing, rounding_steps=0.5).grade_percent(first)
                         - GradePreview(40.0, 0.0, crossing).grade_percent(first))) < 0.01
    # the first segment continued before the first sample, held flat beyond the last one
    assert rounded.grade_percent(-100.0) == pytest.approx(hills[0] - 5.0 * (hills[1] - hills[0]), abs=1e-6)
    assert rounded.grade_percent(60 * 20.0 + 200.0) == pytest.approx(hills[-1], abs=0.01)


def test_rolling_hills_climb_and_descend_equally():
    road = rolling_hills(3.0, 2000.0, 20000.0)
    s = np.linspace(0.0, 20000.0, 200001)
    height = np.trapezoid(road.grade_percent(s) / 100.0, s)
    assert abs(height) < 1e-6 and road.grade_percent(500.0) == pytest.approx(3.0)
    assert road.grade_percent(20500.0) == 0.0
