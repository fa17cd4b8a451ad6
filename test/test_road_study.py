"""The road study on real short drives: cases on written grade files, the distribution summarised with the
worst road named, and a drive of the study run again alone from its file gives the same numbers."""

import os
from concurrent.futures import ThreadPoolExecutor

import pytest

from hev_cruise_planner.study import roads as study_roads
from hev_cruise_planner.study.closed_loop import run_case, run_study
from hev_cruise_planner.vehicle.road import GradeProfile

ROADS = [('piecewise', 0), ('climb', 0)]


@pytest.fixture(scope='module')
def study(tmp_path_factory, params):
    folder = str(tmp_path_factory.mktemp('roads'))
    cases, skipped = study_roads.road_cases(ROADS, folder, [60.0], modes=('free',), duration_s=20.0,
                                            params=params)
    with ThreadPoolExecutor(1) as pool:
        rows = run_study(cases, executor=pool, progress=False)
    return folder, cases, skipped, rows


def test_every_road_is_a_grade_file_a_user_can_drive_again(study):
    folder, cases, skipped, rows = study
    assert not skipped and len(cases) == len(ROADS)
    for (family, seed), case in zip(ROADS, cases):
        assert case.grade_file == os.path.join(folder, f'{family}_{seed}.csv')
        assert GradeProfile.from_csv(case.grade_file).grades_percent.size > 100
    again = run_case(cases[1])
    assert again['fuel_saving_percent'] == rows[1]['fuel_saving_percent']


def test_the_summary_names_the_worst_road_and_the_distribution(study):
    _folder, _cases, _skipped, rows = study
    assert all(r['success'] for r in rows), [r['status'] for r in rows]
    (entry,) = study_roads.summarise(rows)
    savings = {study_roads.road_label(r): r['fuel_saving_percent'] for r in rows}
    worst = min(savings, key=savings.get)
    assert entry['saving_percent']['worst_road'] == worst
    assert entry['saving_percent']['worst'] == savings[worst]
    assert entry['saving_percent']['worst'] <= entry['saving_percent']['p10'] <= entry['saving_percent']['median']
    assert entry['roads'] == len(ROADS) and entry['failed'] == []
    equal = {study_roads.road_label(r): r['saving_at_equal_distance_and_time_percent'] for r in rows}
    assert entry['saving_at_equal_distance_and_time_percent']['worst'] == min(equal.values())
    errors = [abs(r['drive_mean_speed_mps'] / r['target_speed_mps'] - 1) * 100 for r in rows]
    assert abs(entry['drive_mean_speed_error_percent']['largest']) == pytest.approx(max(errors), rel=1e-12)
    assert entry['replans_following_previous_plan'] == sum(r['replans_following_previous_plan'] for r in rows)
    table = study_roads.summary_table([entry])
    assert worst in table[2] and len(table) == 3 and table[2].count('|') == table[0].count('|')


def test_the_criteria_are_counted_from_the_drives(study):
    """The issue's criteria in the summary: the saving at equal distance and time in l/100 km (baseline - planner)
    with every road that loses named, in per cent only over roads whose baseline burns more than
    BURNING_L_PER_100KM, the drives off target and the SOC beyond a point, each against its own drives."""
    rows = study[3]
    (entry,) = study_roads.summarise(rows)
    litres = {study_roads.road_label(r): r['baseline_fuel_at_equal_distance_and_time_l_per_100km']
              - r['fuel_at_equal_distance_and_time_l_per_100km'] for r in rows}
    x = entry['saving_at_equal_distance_and_time_l_per_100km']
    assert x['worst'] == min(litres.values()) and litres[x['worst_road']] == x['worst']
    assert [r['road'] for r in entry['losing_roads']] == sorted((k for k, v in litres.items() if v < 0), key=litres.get)
    burning = [r for r in rows if r['baseline_fuel_at_equal_distance_and_time_l_per_100km']
               > study_roads.BURNING_L_PER_100KM]
    percent = entry.get('saving_at_equal_distance_and_time_percent_burning')
    assert (percent is None) == (not burning)
    if burning:
        assert percent['roads'] == len(burning)
        # the rows hold 12 significant digits (jsonio): the fuels' rounding, 5e-12 of ~4 l/100 km each, moves a
        # percentage worked out again from them by about 3e-10 points
        assert percent['worst'] == pytest.approx(min(r['saving_at_equal_distance_and_time_percent'] for r in burning),
                                                 abs=1e-9)
    off = {study_roads.road_label(r) for r in rows
           if abs(r['drive_mean_speed_mps'] / r['target_speed_mps'] - 1) * 100 > study_roads.OFF_TARGET_PERCENT}
    assert {r['road'] for r in entry['off_target_drives']} == off
    soc = {study_roads.road_label(r) for r in rows
           if abs(r['soc_final'] - r['soc_initial']) * 100 > study_roads.SOC_SUSTAIN_POINTS}
    assert {r['road'] for r in entry['soc_beyond_sustain']} == soc
    table = study_roads.criteria_table([entry])
    assert len(table) == 3 and x['worst_road'] in table[2] and table[2].count('|') == table[0].count('|')


def test_a_failed_drive_is_counted_and_named():
    rows = [{'case': {'mode': 'free', 'speed_kmh': 60.0, 'mass_error_percent': 0.0, 'grade_file': '/x/climb_3.csv'},
             'success': False, 'status': 'PlantError: stalled'}]
    (entry,) = study_roads.summarise(rows)
    assert entry['failed'] == ['climb_3: PlantError: stalled'] and 'saving_percent' not in entry
    assert 'all failed' in study_roads.summary_table([entry])[2]


def test_the_plot_is_written(study, tmp_path):
    path = tmp_path / 'roads.png'
    study_roads.plot_summary(study[3], str(path))
    assert path.stat().st_size > 5000


def test_the_command_line_runs_a_road_study_and_names_its_worst_road(tmp_path, capsys):
    import json

    from hev_cruise_planner.cli import main
    out, roads = tmp_path / 'study.json', tmp_path / 'roads'
    code = main(['closed-loop-study', '--roads', '2', '--speeds-kmh', '60', '--modes', 'free', '--duration-s', '20',
                 '--roads-dir', str(roads), '--workers', '1', '--no-progress', '--json', str(out)])
    assert code == 0, capsys.readouterr()
    data = json.loads(out.read_text())
    assert data['roads'] == ['piecewise_0', 'rolling_0'] and sorted(os.listdir(roads)) == ['piecewise_0.csv',
                                                                                           'rolling_0.csv']
    (entry,) = data['summary']
    assert entry['saving_percent']['worst_road'] in data['roads']
    assert entry['saving_percent']['worst_road'] in capsys.readouterr().out
    assert main(['closed-loop-study', '--roads', '2', '--hills-percent', '3', '--speeds-kmh', '60',
                 '--duration-s', '20']) == 2
