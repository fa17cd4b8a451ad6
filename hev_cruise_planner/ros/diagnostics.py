"""Health of the planner node as a ``diagnostic_msgs/DiagnosticArray`` on ``/diagnostics``.

:class:`Health` is plain Python (counters, a window of solve times, the level rule); :func:`to_status`
turns it into the ROS message that monitoring tools (rqt_robot_monitor, diagnostic aggregators) read.
The level rule (documented in docs/node.md):

- ERROR after a solver failure (``planning_error``, ``internal``), when no valid input set
  (``target_speed`` and ``soc`` both inside their limits, in the closed loop with a fresh measured speed)
  has arrived for ``max_input_age_s`` seconds (0 turns that check off), or in the closed loop while the
  measured speed is older than its limit (:data:`.inputs.MEASUREMENT_MAX_AGE_PERIODS` re-plan periods);
- WARN after a refused or invalid request (``busy``, ``no_input``, ``stale_input``, ``invalid_request``,
  ``inactive``, ``plan_kept``), or while the lifecycle node is not active;
- OK after a good plan, and before the first request.
"""

from __future__ import annotations

import collections
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from .inputs import stale_measurement
from .jobs import ErrorKind, Family

SOLVE_WINDOW = 100                                      # solve times kept for solve_time_ms_p99


class Health:
    """Counters and the latest outcome of the planner node (not thread-safe: the executor thread owns it)."""

    def __init__(self, mode: str, clock=time.monotonic):
        self._clock = clock
        self.started = clock()
        self.mode = mode
        self.plans_published = 0
        self.requests = 0
        self.requests_refused = 0
        self.last_error_kind: ErrorKind | None = None   # of the latest answer (None: a plan)
        self.last_message = 'no request yet'
        self.last_solve_time_s: float | None = None
        self.last_valid_input = None     # clock() when the latest valid input pair was complete
        self.active = True
        self._solve_times_s = collections.deque(maxlen=SOLVE_WINDOW)
        # the closed loop (replan_period_s > 0)
        self.replan_period_s = 0.0
        self.replans = 0                 # plans made by the re-plan timer
        self.replan_failures = 0         # timer ticks that gave no plan (no input, stale input, solver)
        self.replans_kept = 0            # timer re-plans not published: the plan being followed stays (plan_kept)
        self.replan_ticks_skipped = 0    # timer ticks that came while a solve ran (skipped, not queued)
        self.last_replan_stamp_s: float | None = None   # node clock (s) of the latest closed-loop plan's start
        self.closed_loop_target_mps: float | None = None
        self.grade_source = ''           # 'road_grade' or 'road_grade_percent' at the latest closed-loop plan
        self.measurement_age_s: float | None = None      # of the latest measured speed (node clock), closed loop
        self.measurement_max_age_s: float | None = None  # its limit
        # traffic (.following): the lead at the latest closed-loop plan, the follower's mode
        self.lead_status = ''            # fresh, stale, absent or unused (.lead.LeadStatus)
        self.lead_text = ''              # one line: the lead, or why there is none
        self.lead_age_s: float | None = None
        self.follower_mode = ''          # png or follow while the follower plans, '' on the free road
        self.speed_limit_source = ''     # 'speed_limit' while a fresh preview bounds the speed

    def valid_input(self) -> None:
        self.last_valid_input = self._clock()

    def record(self, error_kind: ErrorKind | None, message: str, solve_time_s: float | None = None,
               request: bool = True) -> None:
        """One answered request (``request``) or re-plan: a plan (``error_kind`` None) or a failure."""
        self.requests += int(request)
        self.last_error_kind = error_kind
        self.last_message = message
        if error_kind is None:
            self.plans_published += 1
        elif request:
            self.requests_refused += 1
        if solve_time_s is not None:
            self.last_solve_time_s = solve_time_s
            self._solve_times_s.append(solve_time_s)

    def note_outcome(self, outcome, target_mps: float, request: bool) -> None:
        """What a request (``request``) or a timer re-plan gave: a published plan or why there is none
        (``outcome``: a :class:`.jobs.Outcome`)."""
        kind, info = outcome.error_kind, outcome.info
        if kind is not None:
            if not request:
                self.replans_kept += kind is ErrorKind.PLAN_KEPT
                self.replan_failures += kind is not ErrorKind.PLAN_KEPT
            self.record(kind, f'last {"request" if request else "re-plan"} failed ({kind}): {outcome.error}',
                        outcome.elapsed_s if kind is ErrorKind.PLANNING_ERROR else None, request=request)
            return
        if info['family'] in (Family.CLOSED_LOOP, Family.FOLLOWING):
            self.replans += not request
            self.last_replan_stamp_s = info['stamp_s']
            self.closed_loop_target_mps = target_mps
        if info['family'] == Family.FOLLOWING:
            self.record(None, f"plan {info['plan_id']} published: following ({info['follower_mode']})",
                        info['solve_time_s'], request=request)
            return
        self.record(None, f"plan {info['plan_id']} published: {info['strategy']}, "
                          f"{info['fuel_l_per_100km']:.3f} l/100km", info['solve_time_s'], request=request)

    def input_age_s(self) -> float:
        """Seconds since the latest valid input pair (since start-up if there was none)."""
        return self._clock() - (self.last_valid_input if self.last_valid_input is not None else self.started)

    def level_and_message(self, max_input_age_s: float) -> tuple[bytes, str]:
        if max_input_age_s > 0 and self.input_age_s() > max_input_age_s:
            what = 'no valid input yet' if self.last_valid_input is None else 'no valid input'
            needed = 'target_speed, soc and vehicle_speed' if self.replan_period_s > 0 else 'target_speed and soc'
            return DiagnosticStatus.ERROR, (f'{what} for {self.input_age_s():.1f} s (max_input_age_s '
                                            f'{max_input_age_s:g} s): publish {needed}')
        if (self.replan_period_s > 0 and self.measurement_age_s is not None
                and self.measurement_age_s > self.measurement_max_age_s):
            return DiagnosticStatus.ERROR, stale_measurement(self.measurement_age_s, self.measurement_max_age_s)
        if not self.active:
            return DiagnosticStatus.WARN, 'inactive: activate the lifecycle node to plan'
        if self.last_error_kind is not None and self.last_error_kind.is_fault:
            return DiagnosticStatus.ERROR, self.last_message
        if self.last_error_kind is not None:
            return DiagnosticStatus.WARN, self.last_message
        return DiagnosticStatus.OK, self.last_message

    def values(self) -> dict:
        times = np.asarray(self._solve_times_s) * 1e3
        return {
            'plans_published': self.plans_published,
            'requests': self.requests,
            'requests_refused': self.requests_refused,
            'last_solve_time_ms': '' if self.last_solve_time_s is None else f'{self.last_solve_time_s * 1e3:.3f}',
            'last_error_kind': self.last_error_kind or '',
            'solve_time_ms_p99': f'{np.percentile(times, 99):.3f}' if times.size else '',
            'solve_time_window': times.size,
            'mode': self.mode,
            'uptime_s': f'{self._clock() - self.started:.1f}',
            'input_age_s': f'{self.input_age_s():.2f}',
            'replan_period_s': f'{self.replan_period_s:g}',
            'replans': self.replans,
            'replan_failures': self.replan_failures,
            'replans_kept': self.replans_kept,
            'replan_ticks_skipped': self.replan_ticks_skipped,
            'last_replan_stamp_s': '' if self.last_replan_stamp_s is None else f'{self.last_replan_stamp_s:.3f}',
            'closed_loop_target_mps': ('' if self.closed_loop_target_mps is None
                                       else f'{self.closed_loop_target_mps:.3f}'),
            'grade_source': self.grade_source,
            'measurement_age_s': '' if self.measurement_age_s is None else f'{self.measurement_age_s:.2f}',
            'lead': self.lead_status,
            'lead_status': self.lead_text,
            'lead_age_s': '' if self.lead_age_s is None else f'{self.lead_age_s:.2f}',
            'follower_mode': self.follower_mode,
            'speed_limit_source': self.speed_limit_source,
        }


def to_status(health: Health, name: str, max_input_age_s: float) -> DiagnosticStatus:
    level, message = health.level_and_message(max_input_age_s)
    return DiagnosticStatus(level=level, name=name, message=' '.join(str(message).split()),
                            hardware_id='', values=[KeyValue(key=k, value=str(v))
                                                    for k, v in health.values().items()])


def to_array(status: DiagnosticStatus, stamp) -> DiagnosticArray:
    msg = DiagnosticArray(status=[status])
    msg.header.stamp = stamp
    return msg
