"""What a plan came out as: a closed-loop plan (:class:`HorizonPlan`), its kind, the start it came from, why
a start's point was not used.

Decide on these (``plan.kind is PlanKind.HOLD``, ``rejection.kind in BUDGET_REJECTIONS``), never on message
text. The enums are :class:`enum.StrEnum`, so a member is its own wire name (``PlanKind.HOLD == 'hold'``, in
the node's replies and the JSON of the closed-loop drives). A :class:`Rejection` is a ``str``, the message
for people, that carries its :class:`RejectionKind`. Pure Python, no ROS.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np

from ..ocp.problem import ProblemSpec
from ..solvers.ipopt import DEADLINE_STATUS
from ..vehicle import model
from ..vehicle.params import HEVParams
from .hold import HoldCandidate
from .plan import ENGINE_ON_THRESHOLD_W, Plan


class PlanKind(enum.StrEnum):
    """What a closed-loop plan is (:class:`HorizonPlan`)."""

    PULSE_GLIDE = 'pulse_glide'    # an NLP plan, forward-simulated
    HOLD = 'hold'                  # the hold candidate: the baseline cruise control's powers


class Start(enum.StrEnum):
    """The closed-loop planner's starts, in the order tried (:meth:`~.receding.HorizonPlanner.starts`)."""

    WARM = 'warm'              # the last plan shifted, with its optimum's multipliers (the same structure)
    SHIFTED = 'shifted'        # the last plan shifted, without IPOPT's warm start (multipliers carried over)
    MECHANISM = 'mechanism'    # the cold start: the periodic orbit entered from the measured state
    HOLD = 'hold'              # no NLP point: the hold candidate


class HoldReason(enum.Enum):
    """Why a closed-loop plan is the hold candidate."""

    CYCLE_DOES_NOT_PAY = 'cycle_does_not_pay'    # pulse-and-glide saves nothing at this target: no NLP tried
    CHEAPER = 'cheaper'                          # the confirmed NLP plan was no cheaper than holding the target
    NO_PLAN_CONFIRMED = 'no_plan_confirmed'      # every NLP start was refused (solver, check or budget)
    OFF_TARGET = 'off_target'                    # the confirmed NLP plan ran away from the virtual vehicle
    SOC_AWAY = 'soc_away'                        # fixed mode: it left the SOC further from the drive's (sustain)


class RejectionKind(enum.StrEnum):
    """Why a start's point was not used."""

    NOT_TRIED = 'not_tried'    # the plan's budget was spent before this start
    STOPPED = 'stopped'        # the budget stopped the solver (its deadline, or its share of the iterations)
    SOLVER = 'solver'          # the solver ended without a point (infeasible, its own iteration limit, ...)
    NEWTON = 'newton'          # a Newton method did not converge, or had nothing to start from; the next took over
    CHECK = 'check'            # the forward simulation refused the point
    DEARER = 'dearer'          # confirmed, but no cheaper than holding the target
    OFF_TARGET = 'off_target'  # confirmed, but it leaves the virtual vehicle further than the orbit swings (choice)
    SOC_AWAY = 'soc_away'      # confirmed, but fixed mode's SOC returns slower than the hold plan's (sustain)
    SKIPPED = 'skipped'        # not tried: the cold start found no point on the road ahead a moment ago, or a
    # point the forward simulation refused a re-plan ago starts this one (receding, cold_start.ColdStarts)


# rejections that depend on the plan's budget: where the budget is wall time, on the machine's speed and load
BUDGET_REJECTIONS = frozenset({RejectionKind.NOT_TRIED, RejectionKind.STOPPED})
# IPOPT's return statuses when a budget stopped it: the deadline callback's, and its own wall-time limit's
BUDGET_STATUSES = frozenset({DEADLINE_STATUS, 'Maximum_WallTime_Exceeded'})


class Rejection(str):
    """Why a start's point was not used: the message for people (the string itself, so that it prints, joins
    and compares as the text it is) and its :class:`RejectionKind` (``kind``), which is what to decide on."""

    __slots__ = ('kind',)

    def __new__(cls, kind: RejectionKind | str, message: str) -> Rejection:
        self = super().__new__(cls, message)
        self.kind = RejectionKind(kind)
        return self

    def __getnewargs__(self):          # pickles as (kind, message)
        return self.kind, str(self)

    def __repr__(self) -> str:
        return f'Rejection({self.kind.name}, {str(self)!r})'

    @property
    def message(self) -> str:
        return str(self)


def solver_rejection(status: str) -> Rejection:
    """The rejection of an IPOPT solve that ended with ``status`` (its return status) without success."""
    kind = RejectionKind.STOPPED if status in BUDGET_STATUSES else RejectionKind.SOLVER
    return Rejection(kind, f'IPOPT: {status}')


@dataclass
class HorizonPlan:
    """One closed-loop plan (SI units; times from the measurement). ``kind``: PlanKind.PULSE_GLIDE (an NLP plan,
    forward-simulated) or PlanKind.HOLD (the hold candidate, for ``hold_reason``).

    ``corrected_fuel_l`` (and ``hold_corrected_fuel_l``, the hold candidate from the same state) is the measure
    by which the planner compares the two (:func:`~hev_cruise_planner.vehicle.equivalence.corrected_fuel_l`):
    fuel burnt, start penalties, and the fuel equivalents of the SOC and the speed a plan leaves against the
    target state (the target speed, the plan's terminal SOC reference). Both plans start from the measured
    state, whose own energy is counted in neither: a vehicle measured above the target speed or with more
    charge than the reference brings energy that a plan stores or spends, and the figure is negative where
    that credit exceeds the fuel burnt (from 142.8 km/h to a 60 km/h target: the excess kinetic energy
    regenerated into the battery, about -1.6 l/100 km). It is a comparison, not a consumption; the fuel a
    plan burns is ``plan.fuel_l_per_100km`` (an NLP plan) or ``hold.fuel_l`` (the hold candidate).
    """

    kind: PlanKind
    target_speed_mps: float
    horizon_s: float
    corrected_fuel_l: float             # by corrected_fuel_l
    distance_m: float
    hold_corrected_fuel_l: float
    hold_distance_m: float
    engine_starts: int
    solve_time_s: float
    start: Start
    converged: bool
    iterations: int
    params: HEVParams = field(repr=False)   # the model's vehicle (engine speed, CVT)
    plan: Plan | None = None            # the NLP plan ('pulse_glide')
    hold: HoldCandidate | None = None
    rejected: dict[str, Rejection] = field(default_factory=dict)     # start (/ method) -> why not used
    spec: ProblemSpec | None = None
    hold_reason: HoldReason | None = None                        # set on a hold plan

    @property
    def fallback(self) -> bool:
        """A hold plan for want of a confirmed pulse-and-glide plan (not because holding is cheaper)."""
        return self.hold_reason is HoldReason.NO_PLAN_CONFIRMED

    @property
    def corrected_l_per_100km(self) -> float:
        return model.l_per_100km(self.corrected_fuel_l, self.distance_m)

    @property
    def out_of_time(self) -> bool:
        """An NLP start was stopped by, or not tried for, the plan's budget (BUDGET_REJECTIONS): with a
        wall-time budget the plan depends on the machine's speed and load; a drive none of whose plans ran out
        of time is deterministic."""
        return any(reason.kind in BUDGET_REJECTIONS for reason in self.rejected.values())

    @property
    def hold_corrected_l_per_100km(self) -> float:
        return model.l_per_100km(self.hold_corrected_fuel_l, self.hold_distance_m)

    def resample(self, period_s: float) -> dict:
        """Setpoints on t_k = k period_s from the measurement, the keys of :meth:`~.plan.Plan.resample`
        (``t_s``, ``engine_power_w``, ``motor_power_w``, ``speed_mps``, ``soc``, ``engine_speed_radps``,
        ``cvt_ratio``). A hold plan's powers are held over each of its steps; its speed and SOC are the
        model's at the start of the step (piecewise constant, exact at the step boundaries)."""
        if self.plan is not None:
            return self.plan.resample(period_s)
        h = self.hold
        n = int(math.floor(h.step_s * h.engine_power_w.size / period_s + 1e-9)) + 1
        t = np.arange(n) * period_s
        k = np.minimum((t / h.step_s + 1e-9).astype(int), h.engine_power_w.size - 1)
        out = {'t_s': t, 'engine_power_w': h.engine_power_w[k], 'motor_power_w': h.motor_power_w[k]}
        if h.speed_mps is not None:
            p = self.params
            pe, v = out['engine_power_w'], h.speed_mps[k]
            on = pe > ENGINE_ON_THRESHOLD_W
            out.update(speed_mps=v, soc=h.soc[k],
                       engine_speed_radps=np.where(on, model.engine_speed_radps(p, pe), 0.0),
                       cvt_ratio=np.where(on, model.cvt_ratio(p, v, pe), 0.0))
        return out
