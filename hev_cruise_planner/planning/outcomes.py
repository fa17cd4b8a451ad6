"""What a plan came out as, in types: its kind, the start it came from, why a start's point was not used.

Decide on these (``plan.kind is PlanKind.HOLD``, ``rejection.kind in BUDGET_REJECTIONS``), never on message
text. The enums are :class:`enum.StrEnum`, so a member is its own wire name (``PlanKind.HOLD == 'hold'``, in
the node's replies and the JSON of the closed-loop drives). A :class:`Rejection` is a ``str``, the message
for people, that carries its :class:`RejectionKind`. Pure Python, no ROS.
"""

from __future__ import annotations

import enum

from ..ocp.transcription import DEADLINE_STATUS


class PlanKind(enum.StrEnum):
    """What a closed-loop plan is (:class:`~.receding.HorizonPlan`)."""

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


class RejectionKind(enum.StrEnum):
    """Why a start's point was not used."""

    NOT_TRIED = 'not_tried'    # the plan's budget was spent before this start
    STOPPED = 'stopped'        # the budget stopped the solver (its deadline, or its share of the iterations)
    SOLVER = 'solver'          # the solver ended without a point (infeasible, its own iteration limit, ...)
    NEWTON = 'newton'          # a Newton method did not converge, or had nothing to start from; the next took over
    CHECK = 'check'            # the forward simulation refused the point
    DEARER = 'dearer'          # confirmed, but no cheaper than holding the target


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
