"""The solve chain under both planners: attempts tried in order until one is confirmed, within a budget.

* An :class:`Attempt` is one NLP solve to try: a label, a problem (:class:`~hev_cruise_planner.ocp.problem.
  ProblemSpec`), a start and, for a warm start, the previous optimum's multipliers.
* A :class:`StartChain` is a named start with its fallbacks: :func:`run_chain` tries its attempts in order
  until one gives a point that is solved and verified, a :class:`Candidate`. :func:`run_chains` runs chains
  one after the other and collects their candidates; a ``fallback`` chain only runs if no chain before it
  gave one.
* A :class:`Budget` gives each attempt its :class:`Share` (a deadline, an iteration limit) or refuses it
  when it is spent. :class:`WallClock` budgets in wall time (what the node needs: a plan in real time);
  :class:`Iterations` in solver iterations (what a simulated drive needs: a plan that depends on nothing but
  its inputs, not on the machine's speed or load).
* Every attempt's outcome goes to the :class:`Tally`: the candidates' fuel (None where the attempt gave no
  point), why each refused point was not used (a :class:`~.outcomes.Rejection`), the solvers' iterations.

The planners give what differs between them: how an attempt is solved (``solve(attempt, share, tally) ->
NLPSolution | None``: which solvers, from which start; None if it gave no point, e.g. a Newton method that
did not converge where the cold starts come next) and how a point is verified (``check(attempt, solution) ->
(ForwardSimResult, problem or None)``, the forward simulation). Pure Python, no ROS.
"""

from __future__ import annotations

import math
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

from ..errors import PlanningError
from ..ocp.forward_sim import ForwardSimResult
from ..ocp.problem import ProblemSpec
from ..ocp.transcription import NLPSolution
from .outcomes import Rejection, RejectionKind, solver_rejection


@dataclass(frozen=True)
class Attempt:
    """One NLP solve to try: a problem and a start (SI trajectories, a warm point of the periodic planner, or
    a function that makes the trajectories when the attempt is tried); ``multipliers``: the previous optimum's
    ({'lam_x0', 'lam_g0'}) for a warm start, or None."""

    label: str
    spec: ProblemSpec
    start: object
    multipliers: dict | None = None


@dataclass(frozen=True)
class StartChain:
    """A named start with its fallback chain: attempts tried in order until one is confirmed. A ``fallback``
    chain is only tried if no chain before it gave a candidate (:func:`run_chains`)."""

    name: str
    attempts: list[Attempt]
    fallback: bool = False


@dataclass(frozen=True)
class Candidate:
    """A confirmed plan: from an NLP (``spec`` set: it can seed a warm re-plan) or exact (``spec`` None)."""

    label: str
    solution: NLPSolution
    spec: ProblemSpec | None
    check: ForwardSimResult | None

    @property
    def fuel_l_per_100km(self) -> float:
        return self.solution.fuel_l_per_100km


@dataclass(frozen=True)
class Share:
    """What one attempt may spend: until ``deadline`` (a ``time.perf_counter()`` value) and at most
    ``max_iter`` solver iterations (None: the solver's own limit)."""

    deadline: float = math.inf
    max_iter: int | None = None


class Budget(ABC):
    """What the attempts of one plan may spend together."""

    @abstractmethod
    def share(self, last: bool) -> Share | None:
        """The next attempt's share (``last``: no attempt follows it in its chain), or None if the budget is
        spent (the attempt is not tried)."""

    def spend(self, iterations: int) -> None:
        """An attempt's solver took ``iterations`` iterations (or Newton steps)."""

    def check(self) -> None:
        """Raise :class:`~hev_cruise_planner.errors.PlanningError` if the plan has overrun a strict budget."""

    spent_message = 'no time left'


class WallClock(Budget):
    """``seconds`` of wall time from ``started`` (``time.perf_counter()``).

    ``split``: an attempt but the last gets half of what is left, so that a stalled one leaves time for the
    next (the closed-loop planner; a start that finds no time left is not tried). Else every attempt may run
    to the end (the periodic planner), and ``strict``: a plan that has overrun it is an error
    (:meth:`share` and :meth:`check` raise :class:`~hev_cruise_planner.errors.PlanningError`)."""

    def __init__(self, seconds: float, started: float | None = None, *, split: bool = False, strict: bool = False):
        self.seconds = float(seconds)
        self.started = time.perf_counter() if started is None else float(started)
        self.deadline = self.started + self.seconds
        self.split, self.strict = split, strict

    def share(self, last: bool) -> Share | None:
        if self.strict:
            self.check()
            return Share(self.deadline)
        now = time.perf_counter()
        if now > self.deadline:
            return None
        return Share(self.deadline if last or not self.split else now + 0.5 * (self.deadline - now))

    def check(self) -> None:
        elapsed = time.perf_counter() - self.started
        if self.strict and elapsed > self.seconds:
            raise PlanningError(f'solve exceeded max_wall_time_s = {self.seconds:g} s (after {elapsed:.2f} s)')


class Iterations(Budget):
    """``iterations`` solver iterations (IPOPT's, and the Newton steps of the points a Newton method found) over
    all attempts of a plan; no deadline. ``split``: an attempt but the last gets half of what is left (as
    :class:`WallClock` splits its time)."""

    spent_message = 'no iterations left'

    def __init__(self, iterations: int, *, split: bool = True):
        self.iterations = int(iterations)
        self.used = 0
        self.split = split

    def share(self, last: bool) -> Share | None:
        left = self.iterations - self.used
        if left <= 0:
            return None
        return Share(max_iter=left if last or not self.split else max(1, left // 2))

    def spend(self, iterations: int) -> None:
        self.used += max(int(iterations), 0)


@dataclass
class Tally:
    """The bookkeeping of one plan's attempts, and its budget."""

    budget: Budget
    candidates: dict[str, float | None] = field(default_factory=dict)   # label -> l/100 km, None: no point
    rejected: dict[str, Rejection] = field(default_factory=dict)        # label (/ method) -> why not used
    iterations: int = 0


Solve = Callable[[Attempt, Share, Tally], NLPSolution | None]
Check = Callable[[Attempt, NLPSolution], tuple[ForwardSimResult | None, str | None]]


def run_chain(chain: StartChain, solve: Solve, check: Check, tally: Tally) -> Candidate | None:
    """Try the attempts of a chain in order; the first whose point is solved and confirmed."""
    for i, attempt in enumerate(chain.attempts):
        label = attempt.label
        share = tally.budget.share(last=i == len(chain.attempts) - 1)
        if share is None:
            tally.rejected[label] = Rejection(RejectionKind.NOT_TRIED, tally.budget.spent_message)
            continue
        sol = solve(attempt, share, tally)
        if sol is None:                    # a Newton method failed, and the cold starts come next
            tally.candidates[label] = None
            continue
        tally.iterations += sol.iterations
        tally.budget.spend(sol.iterations)
        if not sol.success:
            tally.candidates[label] = None
            tally.rejected[label] = solver_rejection(sol.status)
            continue
        tally.candidates[label] = sol.fuel_l_per_100km
        result, problem = check(attempt, sol)
        if problem is None:
            return Candidate(label, sol, attempt.spec, result)
        tally.rejected[label] = Rejection(RejectionKind.CHECK, problem)
    return None


def run_chains(chains: Iterable[StartChain], solve: Solve, check: Check, tally: Tally,
               confirmed: Iterable[Candidate] = ()) -> list[Candidate]:
    """``confirmed`` and the candidate of each chain in turn (a fallback chain only if there is none yet)."""
    confirmed = list(confirmed)
    for chain in chains:
        if chain.fallback and confirmed:
            continue
        candidate = run_chain(chain, solve, check, tally)
        if candidate is not None:
            confirmed.append(candidate)
    return confirmed
