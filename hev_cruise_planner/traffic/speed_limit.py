"""A speed limit that changes along the road, read ahead by distance like the grade.

:class:`SpeedLimit` is piecewise constant in distance: each limit holds from its distance until the next one
(the first from the road's start, the last to its end), the way road signs work. :meth:`SpeedLimit.ahead`
is the preview a plan needs: the lowest limit over a stretch of road ahead. A CSV file
(:func:`read_speed_limit_csv`) has the header ``distance_m,speed_limit_kmh``, then one row per sign,
distances strictly increasing from 0, limits finite and > 0 km/h (blank lines and lines starting with ``#``
ignored); a bad file raises one :class:`ValueError` naming the file and the line. Pure Python with NumPy,
no ROS.
"""

from __future__ import annotations

import numpy as np

from ..csvio import read_pairs

CSV_HEADER = ('distance_m', 'speed_limit_kmh')
MAX_SPEED_LIMIT_KMH = 300.0


class SpeedLimit:
    """Limits ``limits_mps[k]`` from ``distance_m[k]`` on (``distance_m[0]`` = 0), m and m/s."""

    def __init__(self, distance_m, limits_mps, source: str = 'speed limit'):
        s = np.asarray(distance_m, dtype=float)
        v = np.asarray(limits_mps, dtype=float)
        if s.ndim != 1 or s.shape != v.shape or s.size < 1:
            raise ValueError(f'{source}: distances and limits must be two lists of the same length >= 1')
        if not (np.all(np.isfinite(s)) and np.all(np.isfinite(v))):
            raise ValueError(f'{source}: distances and limits must be finite')
        if s[0] != 0.0 or np.any(np.diff(s) <= 0):
            raise ValueError(f'{source}: distances must start at 0 and increase strictly')
        if np.any(v <= 0) or np.any(v > MAX_SPEED_LIMIT_KMH / 3.6):
            raise ValueError(f'{source}: limits must be within (0, {MAX_SPEED_LIMIT_KMH:g}] km/h')
        self.distance_m, self.limits_mps, self.source = s, v, source

    @classmethod
    def constant(cls, limit_mps: float) -> 'SpeedLimit':
        return cls([0.0], [float(limit_mps)], f'{float(limit_mps) * 3.6:g} km/h')

    def at(self, distance_m: float) -> float:
        """The limit in force at this distance, m/s (the first one before the road's start)."""
        k = int(np.searchsorted(self.distance_m, float(distance_m), side='right')) - 1
        return float(self.limits_mps[max(k, 0)])

    def ahead(self, distance_m: float, length_m: float) -> float:
        """The lowest limit over ``[distance_m, distance_m + length_m]``, m/s."""
        s0, s1 = float(distance_m), float(distance_m) + max(float(length_m), 0.0)
        k0 = max(int(np.searchsorted(self.distance_m, s0, side='right')) - 1, 0)
        k1 = max(int(np.searchsorted(self.distance_m, s1, side='right')) - 1, 0)
        return float(np.min(self.limits_mps[k0:k1 + 1]))


def read_speed_limit_csv(path: str) -> SpeedLimit:
    """Read a ``distance_m,speed_limit_kmh`` file (see the module docstring)."""
    rows, last = read_pairs(path, CSV_HEADER, 'speed limits')
    distances, limits = [], []
    for n, s, v in rows:
        if not distances and s != 0.0:
            raise ValueError(f'{path}: line {n}: the first limit must be at distance 0, got {s:g} m')
        if distances and s <= distances[-1]:
            raise ValueError(f'{path}: line {n}: distance {s:g} m is not after the previous {distances[-1]:g} m')
        if not 0.0 < v <= MAX_SPEED_LIMIT_KMH:
            raise ValueError(f'{path}: line {n}: limit {v:g} km/h is outside (0, {MAX_SPEED_LIMIT_KMH:g}]')
        distances.append(s)
        limits.append(v / 3.6)
    if not distances:
        raise ValueError(f'{path}: line {last}: no speed limit after the header')
    return SpeedLimit(distances, limits, path)
