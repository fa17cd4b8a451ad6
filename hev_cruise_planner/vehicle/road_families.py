"""Seeded families of realistic road grade profiles, for testing a planner on roads it was not tuned on.

:func:`generated_road` turns a (family, seed) pair into a :class:`~.road.GradeProfile`, the same profile on
every machine (NumPy's PCG64 generator, nothing else random), so a road is named by its family and seed and
anyone can drive it again (:func:`write_csv` writes it as a ``--grade-file``). The families:

- ``piecewise``: constant grades over segments of random length (100 to 3,000 m), each grade uniform in
  +-``max_grade_percent``, joined by vertical curves: over a curve the grade changes linearly with distance
  (a parabolic vertical curve, the road designer's element), over ``K |dG|`` metres with ``K`` =
  :data:`VERTICAL_CURVE_K_M_PER_PERCENT` (limited to half of each segment it joins);
- ``rolling``: the sine hills ``A sin(2 pi s / L)`` of :func:`~.road.rolling_hills`, with a random amplitude
  (1 % to ``max_grade_percent``) and wavelength (800 to 4,000 m): the test roads' family, one among several;
- ``irregular``: a grade every 50 m from a bounded random walk (steps of 0.5 points standard deviation, held
  within +-``max_grade_percent``), the kind of surveyed profile a map gives;
- ``climb``: a long climb and a long descent (each 2 to 6 km at 2 % to ``max_grade_percent``) on level road,
  with vertical curves at the ends: where a battery fills or empties.

Every profile starts level (its first LEVEL_START_M metres, so that a drive starts on the level) and ends
level (its last LEVEL_START_M metres, as the road goes on level beyond it), and is sampled every
:data:`SAMPLE_STEP_M` metres; beyond its length the road is level (``GradeProfile``'s rule).
Pure Python with NumPy, no ROS.
"""

from __future__ import annotations

import math

import numpy as np

from .road import MAX_GRADE_PERCENT, GradeProfile

FAMILIES = ('piecewise', 'rolling', 'irregular', 'climb')
DEFAULT_MAX_GRADE_PERCENT = 6.0     # the steepest grade of a generated road: a main road in hilly country
DEFAULT_LENGTH_M = 20000.0          # long enough for a 600 s drive at 120 km/h
SAMPLE_STEP_M = 10.0                # the profile's sample spacing (the planner's preview samples every 10-40 m)
LEVEL_START_M = 200.0               # every road starts with this much level road
# Vertical curves: metres of road per point of grade change. AASHTO's Green Book (2011, Tables 3-34 and
# 3-36) gives minimum K values of 26-52 m/% for crest and 30-45 m/% for sag curves at 80-100 km/h design
# speeds; 45 m/% is a sag curve at 100 km/h, a curve drivers on a main road meet.
VERTICAL_CURVE_K_M_PER_PERCENT = 45.0
SEGMENT_LENGTH_RANGE_M = (100.0, 3000.0)
ROLLING_WAVELENGTH_RANGE_M = (800.0, 4000.0)
IRREGULAR_STEP_M = 50.0
IRREGULAR_STEP_SD_PERCENT = 0.5
CLIMB_LENGTH_RANGE_M = (2000.0, 6000.0)


def _check(family: str, seed, length_m: float, max_grade_percent: float) -> tuple[int, float, float]:
    if family not in FAMILIES:
        raise ValueError(f'road family {family!r} is not one of {", ".join(FAMILIES)}')
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f'road seed must be a whole number >= 0, got {seed!r}')
    length, top = float(length_m), float(max_grade_percent)
    if not (math.isfinite(length) and length >= 2 * LEVEL_START_M):
        raise ValueError(f'road length must be at least {2 * LEVEL_START_M:g} m, got {length_m!r}')
    if not (math.isfinite(top) and 0 < top <= MAX_GRADE_PERCENT):
        raise ValueError(f'max_grade_percent must be in (0, {MAX_GRADE_PERCENT:g}], got {max_grade_percent!r}')
    return int(seed), length, top


def _with_vertical_curves(breaks_m: np.ndarray, grades: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Grade at ``s`` for constant ``grades[i]`` on [breaks[i], breaks[i+1]), each change spread linearly over
    K |dG| metres centred on the break (at most half of either segment); the change out of the first grade
    (the level start) starts at its break and the change into the last (the level end) ends at its break,
    so the road is level up to the one and from the other on."""
    out = np.full(s.shape, grades[0])
    last = grades.size - 1
    for i in range(1, grades.size):
        change = grades[i] - grades[i - 1]
        left = breaks_m[i] - breaks_m[i - 1]
        right = left if i == last else breaks_m[i + 1] - breaks_m[i]
        half = min(0.5 * VERTICAL_CURVE_K_M_PER_PERCENT * abs(change), 0.5 * left, 0.5 * right)
        centre = breaks_m[i] - half if i == last else breaks_m[i] + half if i == 1 else breaks_m[i]
        out += change * np.clip((s - (centre - half)) / (2 * half), 0.0, 1.0)
    return out


def _segments(rng, end_m: float, top: float, lengths_m) -> tuple[np.ndarray, np.ndarray]:
    """Segment boundaries and grades: level to LEVEL_START_M, random segments to ``end_m`` (the last one
    lengthened rather than cut below the shortest length), level beyond."""
    breaks, grades = [0.0, LEVEL_START_M], [0.0]
    while breaks[-1] < end_m:
        nxt = breaks[-1] + float(rng.uniform(*lengths_m))
        if end_m - nxt < lengths_m[0]:
            nxt = end_m
        breaks.append(nxt)
        grades.append(float(rng.uniform(-top, top)))
    breaks.append(breaks[-1] + 1e6)       # level beyond the end
    grades.append(0.0)
    return np.asarray(breaks), np.asarray(grades)


def generated_road(family: str, seed: int, length_m: float = DEFAULT_LENGTH_M,
                   max_grade_percent: float = DEFAULT_MAX_GRADE_PERCENT) -> GradeProfile:
    """The road of this family and seed (grade in per cent over metres; see the module docstring)."""
    seed, length, top = _check(family, seed, length_m, max_grade_percent)
    rng = np.random.Generator(np.random.PCG64([FAMILIES.index(family), seed]))
    s = np.arange(int(math.floor(length / SAMPLE_STEP_M + 1e-9)) + 1) * SAMPLE_STEP_M
    end = length - LEVEL_START_M           # the road is level before LEVEL_START_M and after this
    if family == 'piecewise':
        breaks, grades = _segments(rng, end, top, SEGMENT_LENGTH_RANGE_M)
        g = _with_vertical_curves(breaks, grades, s)
    elif family == 'rolling':
        amplitude = float(rng.uniform(min(1.0, top), top))
        wavelength = float(rng.uniform(*ROLLING_WAVELENGTH_RANGE_M))
        x = s - LEVEL_START_M
        whole = wavelength * math.floor((end - LEVEL_START_M) / wavelength)      # whole hills only
        g = np.where((x > 0) & (x <= whole), amplitude * np.sin(2.0 * math.pi * x / wavelength), 0.0)
    elif family == 'irregular':
        points = np.arange(int(math.floor(length / IRREGULAR_STEP_M)) + 1) * IRREGULAR_STEP_M
        walk = np.zeros(points.size)
        for k in range(1, points.size):
            walk[k] = np.clip(walk[k - 1] + rng.normal(0.0, IRREGULAR_STEP_SD_PERCENT), -top, top)
        walk[(points <= LEVEL_START_M) | (points >= end)] = 0.0
        g = np.interp(s, points, walk)
    else:                                  # climb: level, up, level, down, level
        up, down = (float(rng.uniform(*CLIMB_LENGTH_RANGE_M)) for _ in range(2))
        g_up, g_down = float(rng.uniform(min(2.0, top), top)), float(rng.uniform(min(2.0, top), top))
        level = max(LEVEL_START_M, (length - up - down) / 3.0)
        breaks = np.cumsum([0.0, level, up, level, down, level + 1e3])
        g = _with_vertical_curves(breaks, np.array([0.0, g_up, 0.0, -g_down, 0.0]), s)
    g = np.where(s <= LEVEL_START_M, 0.0, g)
    return GradeProfile.from_points(s, np.round(g, 6), source=road_name(family, seed))


def road_name(family: str, seed: int) -> str:
    """How a generated road is named in reports: enough to make it again."""
    return f'generated {family} seed {seed}'


def road_suite(count: int, first_seed: int = 0, families=FAMILIES) -> list[tuple[str, int]]:
    """``count`` (family, seed) pairs, the families in turn: seeds first_seed, first_seed + 1, ... per family."""
    if isinstance(count, bool) or not isinstance(count, int) or count < 1:
        raise ValueError(f'count must be a whole number >= 1, got {count!r}')
    return [(families[i % len(families)], first_seed + i // len(families)) for i in range(count)]


def write_csv(profile: GradeProfile, path: str) -> None:
    """Write a profile with points as a grade file (header ``distance_m,grade_percent``, one row a point)."""
    if profile.constant_percent is not None:
        raise ValueError('a constant grade has no points to write: use --grade-file with two rows instead')
    with open(path, 'w', encoding='utf-8', newline='\n') as f:
        f.write('distance_m,grade_percent\n')
        for d, g in zip(profile.distance_m, profile.grades_percent):
            f.write(f'{d:.10g},{g:.10g}\n')
