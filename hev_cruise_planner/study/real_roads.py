"""Real roads for the road study: grade profiles recorded on real drives, out of the FASTSim 2 wheel the cycle cache
holds (:func:`~hev_cruise_planner.traffic.cycles.fastsim2_wheel`, downloaded by ``scripts/setup.sh``).

Two of the wheel's drive cycles carry a measured grade (``fastsim/resources/cycles/``; the others' grade
column is zero):

- ``longHaulDriveCycle.csv``: a long-haul truck drive, 83,042 s and 805 km at up to 120 km/h, grades within
  -2.3 % to +2.9 %. Its roads are LONGHAUL_STRETCHES stretches of LONGHAUL_STRETCH_M each, evenly spaced from
  its start to its end (``longhaul_00`` starts at 0 km, the last one ends where the drive does). They are
  spaced by distance alone, never picked by their grade;
- ``TSDC_tripno_42648_cycle.csv``: a car trip of NREL's Transportation Secure Data Center, 300 s and
  3.4 km, grades within -4.1 % to +5.0 %. The road ``tsdc_42648`` is all of it; beyond it, the road is level.

:func:`real_road` turns a name into a :class:`~hev_cruise_planner.vehicle.road.GradeProfile`
(:func:`~hev_cruise_planner.vehicle.road_traces.profile_from_drive_trace`); :func:`real_road_names` lists them.
The road study writes each as ``<name>.csv`` (:func:`~.roads.write_roads`), so that ``closed-loop --grade-file``
drives it again. Pure Python with NumPy, no ROS.
"""

from __future__ import annotations

import functools

from ..traffic.cycles import FASTSIM2_VERSION, fastsim2_cycle_table, fastsim2_wheel
from ..vehicle.road import GradeProfile
from ..vehicle.road_traces import profile_from_drive_trace, trace_distance_m

LONGHAUL_MEMBER, LONGHAUL_HEADER = 'longHaulDriveCycle', ('cycSecs', 'cycMps', 'cycGrade')
TSDC_MEMBER, TSDC_HEADER = 'TSDC_tripno_42648_cycle', ('time_s', 'mps', 'grade')
LONGHAUL_STRETCHES = 20
LONGHAUL_STRETCH_M = 20000.0      # a 600 s drive at 120 km/h
TSDC_ROAD = 'tsdc_42648'


def real_road_names() -> list[str]:
    """Every real road, in the order of a study: ``tsdc_42648``, then ``longhaul_00`` ... ``longhaul_19``."""
    return [TSDC_ROAD] + [f'longhaul_{k:02d}' for k in range(LONGHAUL_STRETCHES)]


def parse_real_roads(text: str) -> list[str]:
    """``all`` or comma-separated names of :func:`real_road_names` (each once); ValueError naming the ones that
    are not real roads."""
    known = real_road_names()
    names = [n.strip() for n in str(text).split(',') if n.strip()]
    if names == ['all']:
        return known
    unknown = [n for n in names if n not in known]
    if not names or unknown or len(set(names)) != len(names):
        raise ValueError(f"--real-roads must be 'all' or distinct names among {known[0]}, longhaul_00 ... "
                         f'longhaul_{LONGHAUL_STRETCHES - 1:02d}; got {text!r}')
    return names


def real_road(name: str, wheel_path: str | None = None) -> GradeProfile:
    """The grade profile of the real road ``name`` (:func:`real_road_names`) from the fastsim 2 wheel (default:
    the cycle cache's, its sha256 checked); ValueError for an unknown name or a missing wheel (saying how to get
    it)."""
    if name not in real_road_names():
        raise ValueError(f'unknown real road {name!r}; known: {TSDC_ROAD}, longhaul_00 ... '
                         f'longhaul_{LONGHAUL_STRETCHES - 1:02d}')
    wheel = wheel_path or fastsim2_wheel(what='the real roads are', instead='drive generated roads (--roads N)')
    where = f'fastsim {FASTSIM2_VERSION} wheel'
    if name == TSDC_ROAD:
        table = _table(wheel, TSDC_MEMBER, TSDC_HEADER)
        return profile_from_drive_trace(table[:, 0], table[:, 1], table[:, 2], f'real road {name} ({TSDC_MEMBER}, '
                                                                               f'{where})')
    table = _table(wheel, LONGHAUL_MEMBER, LONGHAUL_HEADER)
    total = float(trace_distance_m(table[:, 0], table[:, 1])[-1])
    k = int(name.rsplit('_', 1)[1])
    start = k * (total - LONGHAUL_STRETCH_M) / (LONGHAUL_STRETCHES - 1)
    return profile_from_drive_trace(table[:, 0], table[:, 1], table[:, 2],
                                    f'real road {name} ({LONGHAUL_MEMBER} from {start / 1e3:.1f} km, {where})',
                                    start_m=start, length_m=LONGHAUL_STRETCH_M)


@functools.lru_cache(maxsize=4)
def _table(wheel: str, member: str, header: tuple[str, ...]):
    table = fastsim2_cycle_table(wheel, member, header)
    table.flags.writeable = False
    return table
