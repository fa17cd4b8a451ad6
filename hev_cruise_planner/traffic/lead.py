"""A lead vehicle driven along a speed trace, what the ego measures of it, and its prediction.

:class:`LeadVehicle` drives a :class:`~.cycles.SpeedTrace` from ``position_m`` (its rear bumper, in the ego's
road coordinate, m): the speed is the trace's, linear between samples, held at its first value before the
trace and at its last value after it (a cycle ends standing); the position is the exact integral of that
speed (a quadratic within each sample interval).

:class:`LeadState` is what the ego's sensor gives: the gap (m, the lead's rear bumper to the ego's front
bumper) and the lead's speed (m/s), the two inputs the issue gives the node (``lead_gap``, ``lead_speed``);
no lead acceleration.

**The prediction over a horizon is constant speed** (:func:`predict_constant_speed`): the lead's rear bumper
at ``gap + v_lead tau`` ahead of where the ego is now, ``tau`` from now. Why: (1) the ego measures gap and
speed only; an acceleration would have to be differentiated from a noisy sensor speed, and a drive cycle's
acceleration changes sign often (beyond +-0.05 m/s^2: 39 times in HWFET's 765 s, 115 times in UDDS's
1369 s), so extrapolating it over a horizon of tens of seconds is no better than holding the speed;
(2) the followers we compare with use no more (a constant-time-gap ACC and IDM act on the gap and the
relative speed only); (3) the prediction is never what keeps the car safe: the safety filter (:mod:`.safety`)
assumes the worst case instead, the lead braking at its limit from now on, so a wrong prediction costs fuel,
never the minimum gap. Pure Python with NumPy, no ROS.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .cycles import SpeedTrace


@dataclass(frozen=True)
class LeadState:
    """The lead as measured: ``gap_m`` (lead's rear bumper to the ego's front bumper, m) and ``speed_mps``."""

    gap_m: float
    speed_mps: float


class LeadVehicle:
    """A vehicle following ``trace`` from ``position_m`` (rear bumper, m) at ``t_s = trace.t_s[0]``."""

    def __init__(self, trace: SpeedTrace, position_m: float = 0.0):
        x = float(position_m)
        if not math.isfinite(x):
            raise ValueError(f'lead position must be finite, got {position_m!r}')
        self.trace = trace
        self.position0_m = x
        t, v = trace.t_s, trace.speed_mps
        self._t, self._v = t, v
        # cumulative distance at each sample (trapezoid = exact for a piecewise-linear speed)
        self._s = np.concatenate(([0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t))))

    @property
    def name(self) -> str:
        return self.trace.name

    def speed_mps(self, t_s: float) -> float:
        return float(np.interp(t_s, self._t, self._v))

    def acceleration_mps2(self, t_s: float) -> float:
        """The trace's slope at t (right-continuous), 0 outside it."""
        t = self._t
        if t_s < t[0] or t_s >= t[-1]:
            return 0.0
        k = int(np.searchsorted(t, t_s, side='right')) - 1
        return float((self._v[k + 1] - self._v[k]) / (t[k + 1] - t[k]))

    def position_m(self, t_s: float) -> float:
        """Rear-bumper position at time t (s), m."""
        t, v = self._t, self._v
        if t_s <= t[0]:
            return self.position0_m + float(v[0]) * (t_s - t[0])
        if t_s >= t[-1]:
            return self.position0_m + float(self._s[-1]) + float(v[-1]) * (t_s - t[-1])
        k = int(np.searchsorted(t, t_s, side='right')) - 1
        dt = t_s - t[k]
        slope = (v[k + 1] - v[k]) / (t[k + 1] - t[k])
        return self.position0_m + float(self._s[k] + v[k] * dt + 0.5 * slope * dt * dt)

    def measured(self, t_s: float, ego_position_m: float) -> LeadState:
        """What the ego's sensor reads at time t with its front bumper at ``ego_position_m``."""
        return LeadState(gap_m=self.position_m(t_s) - ego_position_m, speed_mps=self.speed_mps(t_s))


def predict_constant_speed(lead: LeadState, tau_s) -> np.ndarray:
    """The lead's rear bumper ``tau_s`` seconds from now, relative to the ego's front bumper now, m:
    ``gap + v_lead tau`` (see the module docstring). ``tau_s`` a float or an array of offsets >= 0."""
    tau = np.asarray(tau_s, dtype=float)
    if np.any(tau < 0) or not np.all(np.isfinite(tau)):
        raise ValueError('prediction offsets must be finite and >= 0')
    return lead.gap_m + lead.speed_mps * tau
