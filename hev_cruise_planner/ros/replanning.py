"""The planner node's closed loop (``replan_period_s`` > 0): the re-plan timer, the preparation of the
closed-loop controller for a new target speed, the closed-loop plan from the latest measurement, and what
the node says when it loses that measurement.

:class:`ReplanningMixin` is part of :class:`.node.PlannerInterfaceMixin` (it uses that class's ``config``,
``inputs``, ``health``, worker and publishers); the re-plan policy itself is
:class:`..planning.closed_loop.ClosedLoop`, run in the worker thread.
"""

from __future__ import annotations

import time

from std_msgs.msg import String

from .. import jsonio
from . import jobs
from .jobs import Outcome, PlanTrigger


class ReplanningMixin:
    """The closed loop's part of the planner node (see the module docstring)."""

    def _set_replan_timer(self) -> None:
        """(Re)create the re-plan timer for replan_period_s (node clock: /clock with use_sim_time); none if 0."""
        if self._replan_timer is not None:
            self.destroy_timer(self._replan_timer)
            self._replan_timer = None
        if self.replanning:
            self._replan_timer = self.create_timer(self.config.replan_period_s, self._on_replan_tick,
                                                   callback_group=self._group)

    def _announce_stale(self, error: str) -> None:
        """The closed loop has lost its measured speed: the plan being followed is published again on
        ~/plan_info with ``stale: true`` and the reason (once, until the next plan)."""
        if self._last_info is not None and not self._last_stale:
            self._last_stale = True
            stale = dict(self._last_info, stale=True, stale_reason=jobs.one_line(error))
            self._info_pub.publish(String(data=jsonio.dumps(stale)))

    def _maybe_prepare(self) -> None:
        """In the closed loop, build the controller for a new valid target speed in the worker (its NLPs
        take about a second each) so that the first re-plan does not pay for it. Skipped while a solve
        runs (the next plan then builds it)."""
        if not (self.replanning and self._active and self.config.configured) or self.solving:
            return
        if self.inputs.target_problem(self.planner) is not None or self.executor is None:
            return
        with self.inputs.lock:
            target, generation = float(self.inputs.target_speed_mps), self.inputs.generation
        horizon, period = self.config.horizon, self.config.setpoint_period_s
        if (id(horizon), target, generation, period) != self._prepared:
            self._prepared = (id(horizon), target, generation, period)
            self.executor.create_task(self._prepare, horizon, target, generation, period)

    async def _prepare(self, horizon, target, generation, period) -> None:
        if self.solving:
            self._prepared = None
            return
        started = time.perf_counter()
        outcome = await self._worker.run(lambda: self._loop.prepare(horizon, target, generation, period))
        if isinstance(outcome, Outcome):          # the worker's report of an exception
            self._prepared = None
            self.get_logger().error(f'closed loop: preparing for {target:.3f} m/s failed: {outcome.error}')
            return
        self.health.closed_loop_target_mps = target
        self.get_logger().info(f'closed loop ready for {target:.3f} m/s ({time.perf_counter() - started:.2f} s)')

    async def _on_replan_tick(self) -> None:
        """Timer: a closed-loop plan from the latest measurement, published without a request. A tick while
        a solve (or a preparation) runs is skipped and counted, not queued."""
        if not self._active:
            return
        if self.solving:
            self.health.replan_ticks_skipped += 1
            return
        self._conclude(*await self._solve_closed_loop(PlanTrigger.TIMER), request=False)

    async def _solve_closed_loop(self, trigger: PlanTrigger):
        """The closed-loop plan from the latest measurement (its arrival time is the plan's stamp)."""
        target, soc, refusal = self._take_inputs()
        if refusal is not None:
            return refusal, target, soc
        max_age, constant = self.config.max_input_age_s, float(self.config.cfg['road_grade_percent'])
        measurement, stamp_ns, road, source, stale = self.inputs.closed_loop_state(soc, max_age, constant)
        self._warn_throttled('clock', jobs.CLOCK_ZERO_WARNING if stamp_ns == 0 else None)
        following = await self._solve_following(target, soc, measurement, stamp_ns, road, trigger)
        if following is not None:                 # a lead or a speed limit: the follower plans (.following)
            self.health.grade_source = source
            return following.mark_clock_zero(stamp_ns), target, soc
        if self._following:                       # back on the free road: its closed loop starts afresh (its
            self._following = False               # virtual vehicle drove on while the car followed)
            self.inputs.new_generation()
        self.health.follower_mode = ''
        req = jobs.ClosedLoopRequest(self.config.horizon, self.planner, float(target), measurement, road, source,
                                     self.inputs.generation, self.config.setpoint_period_s, self._plan_id + 1,
                                     stamp_ns, self._topics, trigger)
        if stale:
            self._warn_throttled('grade_stale', f'the latest road_grade is older than max_input_age_s = {max_age:g} s: '
                                                f'planning on road_grade_percent = {constant:g} %')
        self.health.grade_source = source
        outcome = await self._worker.run(lambda: jobs.closed_loop_job(self._loop, req))
        return outcome.mark_clock_zero(stamp_ns), target, soc
