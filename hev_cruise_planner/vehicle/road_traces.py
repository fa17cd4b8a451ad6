"""Grade profiles out of recorded drives: a trace of time, speed and grade (drive-cycle files with a grade column
carry one) turned into the road's grade over distance, a :class:`~.road.GradeProfile`.

- The distance is the speed integrated over time (trapezoidal: the speed linear between samples, as the
  cycle's own distance is).
- Samples taken while the car does not move add no distance. Of several samples at one distance the first is
  kept, so the profile has strictly increasing distances.
- The grade is resampled every ``step_m`` metres, and at the end, by linear interpolation. A recorded trace
  gives its grade once a second, every 0-35 m at 0-126 km/h.
- A stretch of the road, from ``start_m`` for ``length_m``, is shifted to start at 0 m. Beyond its end the road
  is level, by :class:`~.road.GradeProfile`'s rule.

Grades in the trace are fractions (rise over run, FASTSim's ``cycGrade``); the profile's are per cent.
Pure Python with NumPy, no ROS.
"""

from __future__ import annotations

import math

import numpy as np

from .road import GradeProfile

TRACE_STEP_M = 10.0        # the profile's sample spacing, as the generated roads' (road_families.SAMPLE_STEP_M)


def trace_distance_m(t_s, speed_mps) -> np.ndarray:
    """The distance driven at each sample of a time-speed trace, from 0 m (trapezoidal rule)."""
    t = np.asarray(t_s, dtype=float)
    v = np.asarray(speed_mps, dtype=float)
    return np.concatenate(([0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t))))


def profile_from_drive_trace(t_s, speed_mps, grade_fraction, source: str, *, start_m: float = 0.0,
                             length_m: float | None = None, step_m: float = TRACE_STEP_M) -> GradeProfile:
    """The road under a recorded drive (times s, speeds m/s, grades as fractions), from ``start_m`` metres into
    it for ``length_m`` metres (None: to its end), sampled every ``step_m`` m, starting at 0 m; ValueError
    naming ``source`` for a trace that is not one (unequal lengths, non-finite values, times not increasing,
    negative speeds) or a stretch outside it."""
    t = np.asarray(t_s, dtype=float).ravel()
    v = np.asarray(speed_mps, dtype=float).ravel()
    g = np.asarray(grade_fraction, dtype=float).ravel()
    if not (t.size == v.size == g.size) or t.size < 2:
        raise ValueError(f'{source}: a drive trace needs at least two samples of time, speed and grade alike')
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(v)) and np.all(np.isfinite(g))):
        raise ValueError(f'{source}: times, speeds and grades must be finite')
    if np.any(np.diff(t) <= 0) or np.any(v < 0):
        raise ValueError(f'{source}: times must increase and speeds must be >= 0')
    s = trace_distance_m(t, v)
    moving = np.concatenate(([True], np.diff(s) > 0))
    s, g = s[moving], g[moving]
    total = float(s[-1])
    start = float(start_m)
    length = total - start if length_m is None else float(length_m)
    step = float(step_m)
    if not (math.isfinite(step) and step > 0):
        raise ValueError(f'{source}: step_m must be a positive number of metres, got {step_m!r}')
    if not (math.isfinite(start) and math.isfinite(length) and start >= 0 and length >= step
            and start + length <= total + 1e-9):
        raise ValueError(f'{source}: the stretch {start:g}-{start + length:g} m is not within the '
                         f'{total:.0f} m the trace drives')
    grid = np.arange(0.0, length, step)
    if length - grid[-1] > 1e-6 * step:
        grid = np.append(grid, length)              # the stretch's end, less than a step after the last sample
    return GradeProfile.from_points(grid, 100.0 * np.interp(start + grid, s, g), source)
