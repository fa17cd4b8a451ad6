"""The road study: the closed loop on generated roads it was never tuned on, reported as distributions.

Each road is a (family, seed) pair of :mod:`~hev_cruise_planner.vehicle.road_families` or the name of a real
road (:mod:`.real_roads`), written once into the study's folder as a grade file (``<family>_<seed>.csv``,
``<name>.csv``), so every drive can be run again alone with
``python -m hev_cruise_planner closed-loop ... --grade-file FILE``. The cases are the closed-loop study's
(:class:`~.closed_loop.ClosedLoopCase`), one per road x target speed x mode x mass error, run on the same
executors (:func:`~.closed_loop.run_study`: a process pool, or a Dask cluster).

:func:`summarise` groups the drives by (mode, speed, mass error) and gives, per group, the distribution over
the roads of the fuel saving against the baseline (worst, p10, median, with the worst road named; also the saving
at equal distance and time, ``saving_at_equal_distance_and_time_percent``), of the mean speed's error against the
target (the largest in size; of the second half, and of the whole drive), of the SOC's change over the drive (the
largest in size), of the re-plans out of their budget (all of them), and the slowest re-plan's p99 and maximum;
and the issue's criteria (:func:`criteria_table`): the saving at equal distance and time in l/100 km and the roads
that lose, the same in per cent where the baseline burns enough for a percentage to mean something, the drives
off target and those whose SOC does not end near its start.
Pure Python, no ROS.
"""

from __future__ import annotations

import os

import numpy as np

from ..planning.horizon_defaults import SOC_SUSTAIN_BAND
from ..vehicle import road_families
from ..vehicle.loader import load_params
from .closed_loop import ClosedLoopCase, pulse_and_glide_pays

# The criteria, as :func:`summarise` counts them: a drive's mean speed within this of the target (per cent)
OFF_TARGET_PERCENT = 0.5
# ... its SOC within this of its start at the end (points, the planner's SOC_SUSTAIN_BAND; a road that forces more
# on the baseline too is named so)
SOC_SUSTAIN_POINTS = 100.0 * SOC_SUSTAIN_BAND
# a saving in per cent is given over the roads whose baseline burns more than this at equal distance and time
# (l/100 km): a road that is mostly descent leaves the baseline a few ml or less than nothing (the SOC it ends
# with counted as fuel), and a percentage of that is no measure (0.0057 l/100 km on the generated piecewise_2)
BURNING_L_PER_100KM = 1.0


def write_roads(roads, folder: str, length_m: float = road_families.DEFAULT_LENGTH_M) -> list[str]:
    """Write each road as ``folder/<name>.csv``: a (family, seed) pair as its generated road of ``length_m``
    (named ``<family>_<seed>``), a real road's name (:mod:`.real_roads`) as that road; the paths, in order."""
    os.makedirs(folder, exist_ok=True)
    paths = []
    for road in roads:
        if isinstance(road, str):
            from .real_roads import real_road
            profile = real_road(road)
        else:
            profile = road_families.generated_road(*road, length_m)
        path = os.path.join(folder, f'{road_file_name(road)}.csv')
        road_families.write_csv(profile, path)
        paths.append(path)
    return paths


def road_file_name(road) -> str:
    """``<family>_<seed>`` for a generated road, the name for a real one."""
    return road if isinstance(road, str) else f'{road[0]}_{road[1]}'


def road_cases(roads, folder: str, speeds_kmh, modes=('free', 'fixed'), mass_errors_percent=(0.0,), *,
               duration_s: float, params=None, **options):
    """(cases, skipped): every road x speed x mode x mass error as a :class:`ClosedLoopCase` on the road's grade
    file, and the (mode, speed) pairs not driven because pulse-and-glide does not pay there."""
    p = params or load_params()
    reach = max(road_families.DEFAULT_LENGTH_M, 1.2 * max(speeds_kmh) / 3.6 * duration_s)
    paths = write_roads(roads, folder, reach)
    cases, skipped = [], []
    for mode in modes:
        speeds = []
        for v in speeds_kmh:
            if pulse_and_glide_pays(p, mode, v):
                speeds.append(float(v))
            else:
                skipped.append({'mode': mode, 'speed_kmh': float(v),
                                'reason': f'{mode}-mode pulse-and-glide does not beat constant speed at {v:g} km/h'})
        for path in paths:
            for error in mass_errors_percent:
                cases += [ClosedLoopCase(mode, v, duration_s, grade_file=path, mass_error_percent=float(error),
                                         params=p, **options) for v in speeds]
    return cases, skipped


def road_label(row: dict) -> str:
    return os.path.splitext(os.path.basename(row['case']['grade_file']))[0]


def summarise(rows: list[dict]) -> list[dict]:
    """One dict per (mode, speed_kmh, mass_error_percent) group (see the module docstring); failed drives are
    counted and named, never left out silently."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        c = r['case']
        groups.setdefault((c['mode'], c['speed_kmh'], c['mass_error_percent']), []).append(r)
    out = []
    for (mode, speed, error), members in groups.items():
        ok = [r for r in members if r['success']]
        entry = {'mode': mode, 'speed_kmh': speed, 'mass_error_percent': error, 'roads': len(members),
                 'failed': [f"{road_label(r)}: {r['status']}" for r in members if not r['success']]}
        if ok:
            saving = np.array([r['fuel_saving_percent'] for r in ok])
            equal = np.array([r['saving_at_equal_distance_and_time_percent'] for r in ok])
            speed_error = np.array([(r['mean_speed_mps'] / r['target_speed_mps'] - 1.0) * 100.0 for r in ok])
            drive_error = np.array([(r['drive_mean_speed_mps'] / r['target_speed_mps'] - 1.0) * 100.0 for r in ok])
            k_equal, k_drive = int(np.argmin(equal)), int(np.argmax(np.abs(drive_error)))
            soc_change = np.array([(r['soc_final'] - r['soc_initial']) * 100.0 for r in ok])
            worst = int(np.argmin(saving))
            k_speed, k_soc = int(np.argmax(np.abs(speed_error))), int(np.argmax(np.abs(soc_change)))
            k_p99 = int(np.argmax([r['replan_time_ms']['p99'] for r in ok]))
            entry.update({
                'saving_percent': {'worst': float(saving[worst]), 'worst_road': road_label(ok[worst]),
                                   'p10': float(np.percentile(saving, 10)), 'median': float(np.median(saving))},
                'saving_at_equal_distance_and_time_percent': {
                    'worst': float(equal[k_equal]), 'worst_road': road_label(ok[k_equal]),
                    'p10': float(np.percentile(equal, 10)), 'median': float(np.median(equal))},
                'mean_speed_error_percent': {'largest': float(speed_error[k_speed]), 'road': road_label(ok[k_speed]),
                                             'median': float(np.median(speed_error))},
                'drive_mean_speed_error_percent': {'largest': float(drive_error[k_drive]),
                                                   'road': road_label(ok[k_drive]),
                                                   'median': float(np.median(drive_error))},
                'replans_following_previous_plan': int(sum(r['replans_following_previous_plan'] for r in ok)),
                'soc_change_points': {'largest': float(soc_change[k_soc]), 'road': road_label(ok[k_soc]),
                                      'median': float(np.median(soc_change))},
                'replans_out_of_budget': int(sum(r['replans_out_of_time'] for r in ok)),
                'replan_p99_ms': {'largest': float(ok[k_p99]['replan_time_ms']['p99']), 'road': road_label(ok[k_p99]),
                                  'median': float(np.median([r['replan_time_ms']['p99'] for r in ok]))},
                'replan_max_ms': float(max(r['replan_time_ms']['max'] for r in ok)),
            })
            entry.update(_criteria(ok, equal, drive_error, soc_change))
        out.append(entry)
    return out


def saving_l_per_100km(row: dict) -> float:
    """A drive's saving at equal distance and time, l/100 km: the baseline's fuel less the planner's."""
    return (row['baseline_fuel_at_equal_distance_and_time_l_per_100km']
            - row['fuel_at_equal_distance_and_time_l_per_100km'])


def _criteria(ok: list[dict], equal: np.ndarray, drive_error: np.ndarray, soc_change: np.ndarray) -> dict:
    """The issue's criteria over the drives ``ok``: the saving at equal distance and time in l/100 km (worst, p10,
    median) and the roads that lose; the same in per cent (``equal``, the drives' own figure) over the roads whose
    baseline burns more than BURNING_L_PER_100KM; the drives beyond OFF_TARGET_PERCENT of the target; those whose
    SOC ends beyond SOC_SUSTAIN_POINTS of its start, with the baseline's change."""
    base = np.array([r['baseline_fuel_at_equal_distance_and_time_l_per_100km'] for r in ok])
    litres = np.array([saving_l_per_100km(r) for r in ok])
    names = [road_label(r) for r in ok]
    k = int(np.argmin(litres))
    out = {'saving_at_equal_distance_and_time_l_per_100km': {
               'worst': float(litres[k]), 'worst_road': names[k], 'p10': float(np.percentile(litres, 10)),
               'median': float(np.median(litres))},
           'losing_roads': [{'road': names[i], 'l_per_100km': float(litres[i])} for i in np.argsort(litres)
                            if litres[i] < 0.0],
           'off_target_drives': [{'road': names[i], 'percent': float(drive_error[i])}
                                 for i in np.argsort(-np.abs(drive_error)) if abs(drive_error[i]) > OFF_TARGET_PERCENT],
           'soc_beyond_sustain': [{'road': names[i], 'points': float(soc_change[i]), 'baseline_points': float(
               (ok[i]['baseline']['soc_final'] - ok[i]['soc_initial']) * 100.0)}
               for i in np.argsort(-np.abs(soc_change)) if abs(soc_change[i]) > SOC_SUSTAIN_POINTS]}
    burning = np.flatnonzero(base > BURNING_L_PER_100KM)
    if burning.size:
        percent = equal[burning]
        j = int(np.argmin(percent))
        out['saving_at_equal_distance_and_time_percent_burning'] = {
            'roads': int(burning.size), 'worst': float(percent[j]), 'worst_road': names[burning[j]],
            'p10': float(np.percentile(percent, 10)), 'median': float(np.median(percent))}
    return out


def criteria_table(summary: list[dict]) -> list[str]:
    """The issue's criteria of :func:`summarise` as a Markdown table, a line per group."""
    lines = ['| mode | km/h | mass error | saving at equal distance and time, l/100 km: worst (road) / p10 / median | '
             f'the same in %, roads over {BURNING_L_PER_100KM:g} l/100 km: worst (road) / p10 / median | roads that '
             f'lose (l/100 km) | drives off target by more than {OFF_TARGET_PERCENT:g} % | SOC beyond '
             f'{SOC_SUSTAIN_POINTS:g} point (baseline) | re-plan p99, median road / largest (road), ms |',
             '| --- | ---: | ---: | --- | --- | --- | --- | --- | --- |']
    for e in summary:
        if 'losing_roads' not in e:
            continue
        x, b, p = e['saving_at_equal_distance_and_time_l_per_100km'], e.get(
            'saving_at_equal_distance_and_time_percent_burning'), e['replan_p99_ms']
        burning = (f"{b['worst']:+.2f} % ({b['worst_road']}) / {b['p10']:+.2f} / {b['median']:+.2f} % "
                   f"({b['roads']} roads)") if b else 'none'
        lose = ', '.join(f"{r['road']} {r['l_per_100km']:+.4f}" for r in e['losing_roads']) or 'none'
        off = ', '.join(f"{r['road']} {r['percent']:+.2f} %" for r in e['off_target_drives']) or 'none'
        soc = ', '.join(f"{r['road']} {r['points']:+.2f} ({r['baseline_points']:+.2f})"
                        for r in e['soc_beyond_sustain']) or 'none'
        lines.append(f"| {e['mode']} | {e['speed_kmh']:g} | {e['mass_error_percent']:+g} % | {x['worst']:+.4f} "
                     f"({x['worst_road']}) / {x['p10']:+.4f} / {x['median']:+.4f} | {burning} | {lose} | {off} | "
                     f"{soc} | {p['median']:.0f} / {p['largest']:.0f} ({p['road']}) |")
    return lines


def summary_table(summary: list[dict]) -> list[str]:
    """The summary as a Markdown table, a line per group."""
    lines = ['| mode | km/h | mass error | roads | saving worst (road) / p10 / median | saving at equal distance and '
             'time, worst (road) / p10 / median | mean speed error over the drive, largest (road) / median | '
             'SOC change, largest (road) | out of budget (kept the previous plan) | re-plan p99 largest / max ms |',
             '| --- | ---: | ---: | ---: | --- | --- | --- | --- | ---: | --- |']
    for e in summary:
        head = f"| {e['mode']} | {e['speed_kmh']:g} | {e['mass_error_percent']:+g} % | {e['roads']} |"
        if 'saving_percent' not in e:
            lines.append(f"{head} all failed: {'; '.join(e['failed'])} | | | | |")
            continue
        s, v, q = e['saving_percent'], e['drive_mean_speed_error_percent'], e['soc_change_points']
        x = e['saving_at_equal_distance_and_time_percent']
        failed = f" ({len(e['failed'])} failed)" if e['failed'] else ''
        lines.append(f"{head} {s['worst']:.2f} % ({s['worst_road']}) / {s['p10']:.2f} / {s['median']:.2f} %{failed} | "
                     f"{x['worst']:.2f} % ({x['worst_road']}) / {x['p10']:.2f} / {x['median']:.2f} % | "
                     f"{v['largest']:+.3f} % ({v['road']}) / {v['median']:+.3f} % | "
                     f"{q['largest']:+.2f} ({q['road']}) | "
                     f"{e['replans_out_of_budget']} ({e['replans_following_previous_plan']}) | "
                     f"{e['replan_p99_ms']['largest']:.0f} / {e['replan_max_ms']:.0f} |")
    return lines


def plot_summary(rows: list[dict], path: str) -> None:
    """The saving at equal distance and time on every road, l/100 km (the baseline's less the planner's: a per cent
    of a descent road's few ml is no measure), one column of points per (mode, speed, mass error), the median
    marked."""
    from .plotting import pyplot, save_figure
    plt = pyplot()
    groups: dict[tuple, list[float]] = {}
    for r in rows:
        if r['success']:
            c = r['case']
            groups.setdefault((c['mode'], c['speed_kmh'], c['mass_error_percent']), []).append(
                saving_l_per_100km(r))
    keys = sorted(groups, key=lambda k: (('free', 'fixed').index(k[0]), k[1], k[2]))
    fig, ax = plt.subplots(figsize=(max(5.0, 0.8 * len(keys) + 2.0), 4.2))
    for i, key in enumerate(keys):
        values = np.array(groups[key])
        ax.plot(np.full(values.size, i) + np.linspace(-0.15, 0.15, values.size), values, 'o', ms=3,
                color='C0' if key[0] == 'free' else 'C1')
        ax.plot([i - 0.3, i + 0.3], [np.median(values)] * 2, 'k-', lw=1.5)
    ax.axhline(0.0, color='k', lw=0.6)
    ax.set_xticks(range(len(keys)), [f'{m}\n{v:g} km/h\n{e:+g} %' for m, v, e in keys], fontsize=7)
    ax.set_ylabel('saving at equal distance and time (l/100 km)')
    ax.set_title('closed loop on generated roads (each point a road; bar: median)', fontsize=9, loc='left')
    ax.grid(alpha=0.3, axis='y')
    fig.tight_layout()
    try:
        save_figure(fig, path, dpi=120)
    finally:
        plt.close(fig)
