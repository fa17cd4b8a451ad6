"""The seeded road families: the same road for the same name, within their bounds, level at the start, smooth
where they say so, and written to a grade file that reads back as the same road."""

import numpy as np
import pytest

from hev_cruise_planner.vehicle import road_families as rf
from hev_cruise_planner.vehicle.road import GradeProfile

SUITE = rf.road_suite(12)


@pytest.mark.parametrize('family, seed', SUITE)
def test_a_road_is_named_by_its_family_and_seed(family, seed):
    a, b = rf.generated_road(family, seed), rf.generated_road(family, seed)
    assert np.array_equal(a.distance_m, b.distance_m) and np.array_equal(a.grades_percent, b.grades_percent)
    assert a.source == rf.road_name(family, seed)
    other = rf.generated_road(family, seed + 1)
    assert not np.array_equal(a.grades_percent, other.grades_percent)


@pytest.mark.parametrize('family, seed', SUITE)
def test_a_road_stays_within_its_grade_and_starts_and_ends_level(family, seed):
    road = rf.generated_road(family, seed, max_grade_percent=6.0)
    g, s = road.grades_percent, road.distance_m
    assert np.max(np.abs(g)) <= 6.0 + 1e-9
    assert np.all(g[s <= rf.LEVEL_START_M] == 0.0) and np.all(g[s >= s[-1] - rf.LEVEL_START_M] == 0.0)
    assert np.max(np.abs(g)) > 0.5                          # a hilly road, not a level one
    assert s[-1] == pytest.approx(rf.DEFAULT_LENGTH_M)


def test_vertical_curves_spread_a_grade_change_over_k_metres_per_point():
    for seed in range(6):
        road = rf.generated_road('piecewise', seed)
        slope = np.abs(np.diff(road.grades_percent)) / np.diff(road.distance_m)     # points per metre
        # a curve changes the grade at 1/K points per metre, or faster where half a segment (>= 50 m) limits it
        assert np.max(slope) <= 2 * rf.DEFAULT_MAX_GRADE_PERCENT / (2 * 50.0) + 1e-9
        assert np.median(slope[slope > 0]) <= 1.0 / rf.VERTICAL_CURVE_K_M_PER_PERCENT + 1e-9


def test_the_families_differ_in_kind():
    irregular = rf.generated_road('irregular', 0)
    climb = rf.generated_road('climb', 0)
    # the irregular road changes grade nearly everywhere, the climb only at its vertical curves
    moving = lambda r: np.mean(np.abs(np.diff(r.grades_percent)) > 1e-9)   # noqa: E731
    assert moving(irregular) > 0.9 and moving(climb) < 0.2


def test_a_written_road_reads_back_the_same(tmp_path):
    road = rf.generated_road('piecewise', 3)
    path = tmp_path / 'road.csv'
    rf.write_csv(road, str(path))
    back = GradeProfile.from_csv(str(path))
    s = np.linspace(0.0, 21000.0, 4001)
    assert np.allclose(back.grade_percent(s), road.grade_percent(s), rtol=0, atol=1e-9)


@pytest.mark.parametrize('args, match', [
    (('mountain', 0), 'not one of'), (('rolling', -1), 'seed'), (('rolling', 1.5), 'seed'),
    (('rolling', True), 'seed'), (('rolling', 0, 100.0), 'length'), (('rolling', 0, 1e4, 40.0), 'max_grade'),
    (('rolling', 0, 1e4, float('nan')), 'max_grade'),
])
def test_bad_arguments_are_refused_with_a_reason(args, match):
    with pytest.raises(ValueError, match=match):
        rf.generated_road(*args)


def test_a_suite_takes_the_families_in_turn():
    assert rf.road_suite(5) == [('piecewise', 0), ('rolling', 0), ('irregular', 0), ('climb', 0), ('piecewise', 1)]
    with pytest.raises(ValueError):
        rf.road_suite(0)
