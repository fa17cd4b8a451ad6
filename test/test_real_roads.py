"""Real roads: grade profiles out of recorded drives (vehicle.road_traces), the two of the fastsim 2 wheel
(study.real_roads, the wheel that scripts/setup.sh downloads), and closed-loop-study --real-roads."""

import json
import os

import numpy as np
import pytest

from hev_cruise_planner.study import real_roads
from hev_cruise_planner.traffic.cycles import fastsim2_cycle_table, fastsim2_wheel
from hev_cruise_planner.vehicle.road import GradeProfile
from hev_cruise_planner.vehicle.road_traces import profile_from_drive_trace, trace_distance_m


def test_a_trace_becomes_the_grade_over_the_distance_driven():
    """20 s standing, then 10 m/s for 100 s; the grade rises by 0.01 % a second of driving: 0.001 % a metre."""
    t = np.arange(121.0)
    v = np.where(t < 20, 0.0, 10.0)
    v[20] = 0.0                                        # the car starts moving after t = 20 s
    grade = np.where(t < 20, 0.05, 1e-4 * (t - 20))    # the standing samples' grade is not on the road driven
    profile = profile_from_drive_trace(t, v, grade, 'test trace')
    assert isinstance(profile, GradeProfile) and profile.source == 'test trace'
    assert profile.distance_m[0] == 0.0 and profile.distance_m[-1] == pytest.approx(995.0)
    np.testing.assert_allclose(np.diff(profile.distance_m)[:-1], 10.0)     # and the last 5 m to the end
    # the first second of driving covers 5 m (the speed linear from 0 to 10 m/s); after it, 10 m a second
    s = profile.distance_m[1:]
    expected = 1e-2 * (1.0 + (s - 5.0) / 10.0)
    np.testing.assert_allclose(profile.grades_percent[1:], np.where(s <= 5.0, 1e-2 * s / 5.0, expected), atol=1e-12)
    stretch = profile_from_drive_trace(t, v, grade, 'stretch', start_m=105.0, length_m=200.0)
    assert stretch.distance_m[-1] == 200.0
    assert stretch.grade_percent(0.0) == pytest.approx(profile.grade_percent(105.0), abs=1e-12)
    assert stretch.grade_percent(200.0) == pytest.approx(profile.grade_percent(305.0), abs=1e-12)
    assert stretch.grade_percent(250.0) == 0.0         # beyond its end the road is level


@pytest.mark.parametrize('t, v, g, kwargs, message', [
    ([0, 1], [1, 1], [0, 0, 0], {}, 'at least two samples'),
    ([0, 1, 1], [1, 1, 1], [0, 0, 0], {}, 'times must increase'),
    ([0, 1, 2], [1, -1, 1], [0, 0, 0], {}, 'speeds must be >= 0'),
    ([0, 1, 2], [1, np.nan, 1], [0, 0, 0], {}, 'finite'),
    ([0, 1, 2], [10, 10, 10], [0, 0, 0], {'start_m': 15.0, 'length_m': 10.0}, 'not within the 20 m'),
    ([0, 1, 2], [10, 10, 10], [0, 0, 0], {'step_m': 0.0}, 'step_m'),
    ([0, 1, 2], [10, 10, 10], [0, 0.5, 0], {}, 'grade'),      # 50 %: beyond any road the model drives
])
def test_a_bad_trace_is_a_clear_error(t, v, g, kwargs, message):
    with pytest.raises(ValueError, match=message):
        profile_from_drive_trace(np.asarray(t, float), np.asarray(v, float), np.asarray(g, float), 'bad', **kwargs)


def test_the_real_roads_are_the_recorded_grades_of_the_wheels_drives():
    wheel = fastsim2_wheel()
    names = real_roads.real_road_names()
    assert names[0] == 'tsdc_42648' and len(names) == 1 + real_roads.LONGHAUL_STRETCHES
    # the TSDC trip: all of it, 3.4 km; at each moving sample the profile's grade is the recorded one
    table = fastsim2_cycle_table(wheel, real_roads.TSDC_MEMBER, real_roads.TSDC_HEADER)
    s = trace_distance_m(table[:, 0], table[:, 1])
    road = real_roads.real_road('tsdc_42648')
    assert road.distance_m[-1] == pytest.approx(3400.0, abs=100.0) and road.distance_m[-1] <= s[-1]
    # each sample of the profile lies between the recorded grades of the samples driven before and after it
    sm, gm = _moving(s, 100.0 * table[:, 2])
    after = np.searchsorted(sm, road.distance_m, side='left')
    before = np.maximum(after - 1, 0)
    after = np.minimum(after, sm.size - 1)
    lower, upper = np.minimum(gm[before], gm[after]), np.maximum(gm[before], gm[after])
    assert np.all(lower - 1e-12 <= road.grades_percent) and np.all(road.grades_percent <= upper + 1e-12)
    assert road.grade_percent(0.0) == gm[0]
    lo, hi = road.grades_percent.min(), road.grades_percent.max()
    assert 100.0 * table[:, 2].min() <= lo < -3.0 and 3.0 < hi <= 100.0 * table[:, 2].max()
    # the long-haul stretches: evenly spaced from the start to the end of its 805 km
    table = fastsim2_cycle_table(wheel, real_roads.LONGHAUL_MEMBER, real_roads.LONGHAUL_HEADER)
    s = trace_distance_m(table[:, 0], table[:, 1])
    assert s[-1] == pytest.approx(804.6e3, abs=100.0)
    first, last = real_roads.real_road('longhaul_00'), real_roads.real_road(names[-1])
    for road, start in ((first, 0.0), (last, s[-1] - real_roads.LONGHAUL_STRETCH_M)):
        assert road.distance_m[-1] == real_roads.LONGHAUL_STRETCH_M
        for x in (0.0, 1230.0, 19990.0, 20000.0):      # samples of the profile
            assert road.grade_percent(x) == pytest.approx(100.0 * np.interp(start + x, *_moving(s, table[:, 2])),
                                                          abs=1e-9)
    assert 'from 784.6 km' in last.source


def _moving(s, g):
    keep = np.concatenate(([True], np.diff(s) > 0))
    return s[keep], g[keep]


def test_real_road_names_are_checked():
    assert real_roads.parse_real_roads('all') == real_roads.real_road_names()
    assert real_roads.parse_real_roads(' longhaul_03,tsdc_42648 ') == ['longhaul_03', 'tsdc_42648']
    for bad in ('', 'longhaul_20', 'tsdc_42648,tsdc_42648', 'all,longhaul_00'):
        with pytest.raises(ValueError, match='--real-roads'):
            real_roads.parse_real_roads(bad)
    with pytest.raises(ValueError, match='unknown real road'):
        real_roads.real_road('longhaul_99')


def test_without_the_wheel_the_real_roads_say_how_to_get_it(tmp_path, monkeypatch, capsys):
    from hev_cruise_planner.cli import main
    monkeypatch.setenv('HEV_CYCLE_CACHE', str(tmp_path))
    with pytest.raises(ValueError, match=r'the real roads are read from the fastsim 2\.1\.5 wheel.*pip download'):
        real_roads.real_road('tsdc_42648')
    code = main(['closed-loop-study', '--real-roads', 'tsdc_42648', '--speeds-kmh', '60', '--duration-s', '20',
                 '--roads-dir', str(tmp_path / 'roads')])
    err = capsys.readouterr().err
    assert code == 2 and 'fastsim 2.1.5 wheel' in err and len(err.strip().splitlines()) == 1


def test_the_command_line_drives_a_real_road_beside_a_generated_one(tmp_path, capsys):
    from hev_cruise_planner.cli import main
    out, roads = tmp_path / 'study.json', tmp_path / 'roads'
    code = main(['closed-loop-study', '--roads', '1', '--real-roads', 'tsdc_42648', '--speeds-kmh', '60',
                 '--modes', 'free', '--duration-s', '20', '--roads-dir', str(roads), '--workers', '1',
                 '--no-progress', '--json', str(out)])
    assert code == 0, capsys.readouterr()
    data = json.loads(out.read_text())
    assert data['roads'] == ['piecewise_0', 'tsdc_42648']
    assert sorted(os.listdir(roads)) == ['piecewise_0.csv', 'tsdc_42648.csv']
    rows = {os.path.basename(r['case']['grade_file']): r for r in data['drives']}
    assert rows['tsdc_42648.csv']['success'] and rows['tsdc_42648.csv']['distance_m'] > 200.0
    again = GradeProfile.from_csv(str(roads / 'tsdc_42648.csv'))        # what closed-loop --grade-file reads
    np.testing.assert_allclose(again.grades_percent, real_roads.real_road('tsdc_42648').grades_percent,
                               rtol=1e-9, atol=1e-12)
    (entry,) = data['summary']
    assert entry['roads'] == 2
    for bad in (['--real-roads', 'nowhere_1'], ['--real-roads', 'all', '--hills-percent', '3']):
        assert main(['closed-loop-study', *bad, '--speeds-kmh', '60', '--duration-s', '20',
                     '--roads-dir', str(roads)]) == 2
