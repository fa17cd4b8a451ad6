"""The node's traffic inputs as received: the lead (``lead_gap``, ``lead_speed``) and the ``speed_limit`` preview.

:class:`TrafficInputs` keeps the latest of each with its arrival time, behind one lock (the executor thread
writes, the node's properties and tests read). A value that is not finite or out of range is refused with a
one-line reason and changes nothing.

**When there is a lead.** Both ``lead_gap`` and ``lead_speed`` have arrived and neither is older than
:data:`LEAD_MAX_AGE_PERIODS` re-plan periods on the node clock (the same limit as the measured speed: the
lead changes what is possible within a second, and a gap measured three periods ago is not the gap now);
otherwise there is no lead (never received, or stale), said on ``/diagnostics`` (``lead`` and
``lead_status``). Without re-planning (``replan_period_s`` 0) the lead is not used.

**The speed limit** is placed on the odometer where the vehicle is when it arrives (as ``road_grade``) and
used while it is younger than ``max_input_age_s`` (steady clock; 0: any age); sample k holds from
``s0_m + k step_m`` ahead to the next sample, the first also before it, the last beyond the preview's end.
"""

from __future__ import annotations

import enum
import math
import threading
import time

import numpy as np

from ..traffic.lead import LeadState
from ..traffic.speed_limit import SpeedLimit
from .jobs import one_line
from .wire import LEAD_GAP_TOPIC, LEAD_SPEED_TOPIC, parse_speed_limit

LEAD_MAX_AGE_PERIODS = 3          # a lead older than this many re-plan periods (node clock) is no lead
MAX_LEAD_GAP_M = 1000.0           # beyond any sensor's range: a larger gap is taken as a mistake
MAX_LEAD_SPEED_MPS = 100.0


class LeadStatus(enum.StrEnum):
    """The ``lead`` key on /diagnostics."""

    FRESH = 'fresh'                   # followed
    STALE = 'stale'                   # older than its limit: no lead
    ABSENT = 'absent'                 # lead_gap or lead_speed never received: no lead
    UNUSED = 'unused'                 # replan_period_s is 0


class TrafficInputs:
    """The latest lead and speed-limit inputs (module docstring)."""

    def __init__(self):
        self.lock = threading.Lock()
        self.gap_m: float | None = None
        self.speed_mps: float | None = None
        self.stamp_ns: dict[str, int] = {}       # topic -> node clock at its latest accepted message
        self.speed_limit: SpeedLimit | None = None
        self.speed_limit_at: float | None = None  # time.monotonic() of its arrival
        self.taken = 0

    def set_gap(self, value: float, now_ns: int) -> str | None:
        """A measured gap, m; the reason of a refusal (nothing changes) or None."""
        if not (math.isfinite(value) and 0.0 < value <= MAX_LEAD_GAP_M):
            return (f'lead_gap {value} m refused: must be in (0, {MAX_LEAD_GAP_M:g}] m (bumper to bumper); '
                    'the last lead stays and goes stale')
        with self.lock:
            self.gap_m, self.stamp_ns[LEAD_GAP_TOPIC] = float(value), now_ns
            self.taken += 1
        return None

    def set_speed(self, value: float, now_ns: int) -> str | None:
        """A measured lead speed, m/s; the reason of a refusal (nothing changes) or None."""
        if not (math.isfinite(value) and 0.0 <= value <= MAX_LEAD_SPEED_MPS):
            return (f'lead_speed {value} m/s refused: must be in [0, {MAX_LEAD_SPEED_MPS:g}] m/s; '
                    'the last lead stays and goes stale')
        with self.lock:
            self.speed_mps, self.stamp_ns[LEAD_SPEED_TOPIC] = float(value), now_ns
            self.taken += 1
        return None

    def age_s(self, now_ns: int) -> float | None:
        """The age of the older of lead_gap and lead_speed on the node clock, s (None: one never arrived)."""
        with self.lock:
            stamps = [self.stamp_ns.get(t) for t in (LEAD_GAP_TOPIC, LEAD_SPEED_TOPIC)]
        return None if None in stamps else (now_ns - min(stamps)) * 1e-9

    def lead(self, now_ns: int, max_age_s: float | None) -> tuple[LeadState | None, LeadStatus, str]:
        """(the lead to follow or None, its status, one line saying why) at ``now_ns``; ``max_age_s`` None:
        not re-planning, the lead is unused."""
        if max_age_s is None:
            return None, LeadStatus.UNUSED, 'no lead used: replan_period_s is 0 (the lead is a closed-loop input)'
        age = self.age_s(now_ns)
        with self.lock:
            gap, speed = self.gap_m, self.speed_mps
        if age is None:
            missing = ' and '.join(t for t, x in ((LEAD_GAP_TOPIC, gap), (LEAD_SPEED_TOPIC, speed)) if x is None)
            return None, LeadStatus.ABSENT, f'no lead: {missing} never received (free road)'
        if age > max_age_s:
            return None, LeadStatus.STALE, (f'no lead: the latest lead_gap or lead_speed is {age:.2f} s old, more than '
                                            f'{LEAD_MAX_AGE_PERIODS} re-plan periods ({max_age_s:g} s) (free road)')
        return LeadState(gap, speed), LeadStatus.FRESH, f'lead {gap:.1f} m ahead at {speed:.2f} m/s'

    def set_speed_limit(self, msg, origin_m: float) -> str | None:
        """A ``speed_limit`` array placed at odometer ``origin_m``; the reason of a refusal or None."""
        try:
            step, s0, limits = parse_speed_limit(msg)
            start = float(origin_m) + s0
            distances = start + step * np.arange(limits.size)
            distances[0] = 0.0                       # the first limit also holds before the preview's start
            if limits.size > 1 and distances[1] <= 0.0:
                raise ValueError('the preview lies behind the road start')
            limit = SpeedLimit(distances, limits, 'speed_limit')
        except ValueError as exc:
            return f'speed_limit refused, the limit in use is unchanged: {one_line(exc)}'
        with self.lock:
            self.speed_limit, self.speed_limit_at = limit, time.monotonic()
            self.taken += 1
        return None

    def fresh_speed_limit(self, max_age_s: float) -> SpeedLimit | None:
        """The latest speed limit if younger than ``max_age_s`` (0: any age), else None."""
        with self.lock:
            limit, at = self.speed_limit, self.speed_limit_at
        if limit is None or (max_age_s > 0 and time.monotonic() - at > max_age_s):
            return None
        return limit
