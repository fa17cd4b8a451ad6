"""The planner node in traffic: the lead and speed-limit inputs, and the closed loop's re-plans through the
pulse-and-glide follower.

With ``replan_period_s`` > 0 and a lead (:mod:`.lead`: ``lead_gap`` and ``lead_speed`` both fresh) or a fresh
``speed_limit`` preview, each re-plan is one step of a follower from the latest measurement. In free mode
:class:`~..traffic.follower_plan.PlanningFollower` (the core's :class:`~..traffic.pg_follower.PulseGlideFollower`:
pulse and glide where the gap band allows it, the ACC law where not), in real time (``max_replan_wall_s`` = the
re-plan period: a plan that took longer is late and the ACC law commands); in fixed mode
:class:`~..traffic.follower_plan.FixedPlanningFollower` (the ACC's speed law with the SOC pulse-and-glide power
split of :mod:`~..traffic.fixed_follow`; no NLP, the command for one period). The published plan carries the gap
it predicts on ``gap_setpoints`` (with a lead). Without either, the closed loop is the free road's
(:mod:`.replanning`). Each switch between the two starts the one switched to afresh (the follower; the free road's
closed loop, whose virtual vehicle at the target drove on while the car followed).

:class:`FollowingMixin` is part of :class:`.node.PlannerInterfaceMixin`; :func:`follow_job` runs in the worker
thread and calls no rcl.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
from std_msgs.msg import Float64, Float64MultiArray

from .. import jsonio
from ..errors import InvalidRequest, PlanningError
from ..kinds import Mode
from ..planning.periodic import CruisePlanner
from ..sim.drive import Measurement
from ..sim.plant import PlantError
from ..traffic.follower_plan import PLAN_KEYS, FixedPlanningFollower, PlanningFollower
from ..traffic.lead import LeadState
from ..traffic.pg_follower import PNG
from ..traffic.speed_limit import SpeedLimit
from ..vehicle.params import HEVParams
from .jobs import ErrorKind, Family, Outcome, PlanTrigger, one_line
from .lead import LEAD_MAX_AGE_PERIODS, LeadStatus, TrafficInputs
from .wire import GAP_SEQUENCE, LEAD_GAP_TOPIC, LEAD_SPEED_TOPIC, SEQUENCES, SPEED_LIMIT_TOPIC, to_multiarray


@dataclasses.dataclass(frozen=True)
class FollowRequest:
    """What the executor thread hands to one following re-plan (SI units; see :class:`.jobs.ClosedLoopRequest`)."""

    params: HEVParams
    periodic: CruisePlanner              # its mode is the follower's: free -> PlanningFollower, fixed -> Fixed...
    target_speed_mps: float
    measurement: Measurement
    lead: LeadState | None
    grade_percent: float
    speed_limit: SpeedLimit | None
    min_cycle_saving_percent: float
    generation: int
    period_s: float
    plan_id: int
    stamp_ns: int
    topics: dict
    trigger: PlanTrigger


class FollowSession:
    """The follower of the node (worker thread only): one per (vehicle, mode, generation, re-plan period,
    ``follow_min_cycle_saving_percent``); a new target speed is a new set speed of the same follower."""

    def __init__(self):
        self.follower: PlanningFollower | FixedPlanningFollower | None = None
        self.key = None

    def follower_for(self, req: FollowRequest) -> PlanningFollower | FixedPlanningFollower:
        mode = req.periodic.mode
        key = (id(req.params), mode, req.generation, req.period_s, req.min_cycle_saving_percent)
        if key != self.key:
            self.follower, self.key = None, None
            if mode == Mode.FIXED:
                self.follower = FixedPlanningFollower(req.params, req.target_speed_mps, replan_period_s=req.period_s)
            else:
                self.follower = PlanningFollower(req.params, req.target_speed_mps, replan_period_s=req.period_s,
                                                 max_replan_wall_s=req.period_s,
                                                 min_cycle_saving_percent=req.min_cycle_saving_percent)
            self.follower.speed_limit = self.follower.acc.speed_limit = req.speed_limit
            # what its first plan would build, before that plan and its deadline (the job takes that much longer)
            self.follower.prepare(req.measurement, req.lead)
            self.key = key
        elif self.follower.set_speed_mps != req.target_speed_mps:
            self.follower.set_target_speed(req.target_speed_mps)
        planner = self.follower.planner                      # None: the fixed-mode follower plans nothing
        if req.speed_limit is None and self.follower.speed_limit is not None and planner is not None:
            planner.speed_band_mps = None                    # the follower sets the band only while a limit is given
        self.follower.speed_limit = self.follower.acc.speed_limit = req.speed_limit
        return self.follower


def follow_job(session: FollowSession, req: FollowRequest) -> Outcome:
    """One following re-plan with every message built (pure computation: no rcl call)."""
    start = time.perf_counter()
    m = req.measurement
    try:
        req.periodic.validate(req.target_speed_mps, m.soc)
    except InvalidRequest as exc:
        return Outcome(ErrorKind.INVALID_REQUEST, str(exc), time.perf_counter() - start)
    try:
        follower = session.follower_for(req)
        samples = follower.plan_step(m, req.lead, req.grade_percent, req.period_s)
    except (PlanningError, PlantError, ValueError) as exc:
        session.key = None                    # the follower's state is unknown: the next re-plan starts afresh
        return Outcome(ErrorKind.PLANNING_ERROR, f'the follower failed: {one_line(exc)}; the last plan stays latched',
                       time.perf_counter() - start)
    keys = [k for k in PLAN_KEYS if k != 'gap_m' or req.lead is not None]
    if not all(np.all(np.isfinite(samples[k])) for k in keys):
        return Outcome(ErrorKind.PLANNING_ERROR, 'the follower\'s plan has non-finite samples; nothing published',
                       time.perf_counter() - start)
    # the first sample's time: the measurement's, or (the rest of a plan made earlier) that plan's sample k
    period, pid = req.period_s, req.plan_id
    stamp = max(req.stamp_ns + int(round(follower.sample0_offset_s * 1e9)), 0) if req.stamp_ns else 0
    messages = {key: to_multiarray(samples[key], period, pid, unit, stamp) for key, (_t, unit) in SEQUENCES.items()}
    topics = dict(req.topics)
    gap_key, gap_topic, gap_unit = GAP_SEQUENCE
    if req.lead is None:
        topics.pop(gap_key, None)
    else:
        messages[gap_key] = to_multiarray(samples['gap_m'], period, pid, gap_unit, stamp)
    png = follower.mode == PNG
    cap = follower.cap_mps(m)
    elapsed = time.perf_counter() - start
    info = {
        'family': Family.FOLLOWING, 'trigger': req.trigger, 'mode': str(req.periodic.mode),
        'plan_kind': 'pulse_glide' if png else 'follow', 'follower_mode': follower.mode,
        'follow_reason': follower.last_reason, 'replanned': follower.replanned,
        'measurement_stamp_ns': req.stamp_ns, 'target_speed_mps': req.target_speed_mps, 'speed_cap_mps': cap,
        'speed_limit_source': 'speed_limit' if req.speed_limit is not None else '',
        'lead_gap_m': None if req.lead is None else req.lead.gap_m,
        'lead_speed_mps': None if req.lead is None else req.lead.speed_mps,
        'predicted_min_gap_m': None if req.lead is None else float(np.min(samples['gap_m'])),
        'measured_speed_mps': m.speed_mps, 'measured_soc': m.soc, 'soc0': m.soc, 'odometer_m': m.distance_m,
        'horizon_s': float(samples['t_s'][-1]), 'solve_time_s': elapsed, 'plan_id': pid, 'setpoint_period_s': period,
        'num_samples': int(samples['t_s'].size), 'stamp_s': stamp * 1e-9, 'stamp_ns': stamp, 'topics': topics,
        'max_replan_wall_s': follower.max_replan_wall_s, 'follower_plans': follower.plans,
    }
    return Outcome(elapsed_s=elapsed, messages=messages, info=info, info_json=jsonio.dumps(info))


class FollowingMixin:
    """The node's traffic part (module docstring); uses the host's ``config``, ``inputs``, ``health``, worker and
    the helpers of :class:`.node.PlannerInterfaceMixin`."""

    def _init_following(self) -> None:
        self.traffic = TrafficInputs()
        self._follow = FollowSession()
        self._following = False            # the latest closed-loop re-plan went through the follower

    def _traffic_subscriptions(self):
        return ((Float64, LEAD_GAP_TOPIC, self._on_lead_gap), (Float64, LEAD_SPEED_TOPIC, self._on_lead_speed),
                (Float64MultiArray, SPEED_LIMIT_TOPIC, self._on_speed_limit))

    def _on_lead_gap(self, msg: Float64) -> None:
        self._warn_throttled(LEAD_GAP_TOPIC, self.traffic.set_gap(msg.data, self._now_ns()))
        self._pacer.pace(LEAD_GAP_TOPIC)

    def _on_lead_speed(self, msg: Float64) -> None:
        self._warn_throttled(LEAD_SPEED_TOPIC, self.traffic.set_speed(msg.data, self._now_ns()))
        self._pacer.pace(LEAD_SPEED_TOPIC)

    def _on_speed_limit(self, msg: Float64MultiArray) -> None:
        self._warn_throttled(SPEED_LIMIT_TOPIC, self.traffic.set_speed_limit(msg, self.inputs.measured()[1]))
        self._pacer.pace(SPEED_LIMIT_TOPIC)

    @property
    def lead_max_age_s(self) -> float | None:
        """How old the lead may be on the node clock, s (None: not re-planning, the lead is unused)."""
        period = self.config.replan_period_s
        return LEAD_MAX_AGE_PERIODS * period if period > 0 else None

    def note_lead(self):
        """(lead or None, speed limit or None) now, with the lead's status put on the health report."""
        lead, status, text = self.traffic.lead(self._now_ns(), self.lead_max_age_s)
        limit = self.traffic.fresh_speed_limit(self.config.max_input_age_s) if status != LeadStatus.UNUSED else None
        self.health.lead_status, self.health.lead_text = status, text
        self.health.lead_age_s = self.traffic.age_s(self._now_ns())
        self.health.speed_limit_source = 'speed_limit' if limit is not None else ''
        return lead, limit

    async def _solve_following(self, target, soc, measurement, stamp_ns, road, trigger):
        """A following re-plan if there is a lead or a speed limit, else None (the free road's closed loop)."""
        lead, limit = self.note_lead()
        if lead is None and limit is None:
            return None
        if not self._following:            # from the free road: the follower starts afresh (its plan, virtual
            self._following = True         # vehicle and engine timing are from before)
            self._follow.key = None
        grade = float(road.grade_percent(float(measurement.distance_m)))
        topics = dict(self._topics, **{GAP_SEQUENCE[0]: self.resolve_topic_name(GAP_SEQUENCE[1])})
        req = FollowRequest(self.planner.params, self.planner, float(target), measurement, lead,
                            grade if math.isfinite(grade) else 0.0, limit,
                            float(self.config.cfg['follow_min_cycle_saving_percent']), self.inputs.generation,
                            self.config.replan_period_s, self._plan_id + 1, stamp_ns, topics, trigger)
        outcome = await self._worker.run(lambda: follow_job(self._follow, req))
        if outcome.ok:
            self.health.follower_mode = outcome.info['follower_mode']
        return outcome
