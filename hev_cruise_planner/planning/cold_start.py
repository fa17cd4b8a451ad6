"""The receding-horizon planner's cold start on a grade: when it is tried (:class:`ColdStarts`: the wait after a
cold start without a point, the refused point that starts the next re-plan warm instead) and, in free mode, the
better of two IPOPT points (:func:`better_cold_point`). Pure CasADi/NumPy, no ROS."""

from __future__ import annotations

import numpy as np

from ..ocp.problem import CLOSED_LOOP_PARAMETERS
from ..ocp.transcription import NLPSolution, Transcription
from .chain import Attempt, Candidate, Share, Tally
from .horizon_defaults import COLD_SKIP_MAX
from .outcomes import Rejection, RejectionKind, Start


class ColdStarts:
    """Whether a re-plan on a grade tries the cold start (Start.MECHANISM), and what it starts from instead.

    * **The wait**: a cold start that IPOPT ended without a point (infeasible, or its own iteration limit; not the
      budget) is skipped in the next 1, 2, 4, ... re-plans (at most COLD_SKIP_MAX in a row), until a re-plan
      confirms a point. Down a long descent the closed-loop problem has no point, and IPOPT takes 74-300
      iterations to say so (horizon_defaults).
    * **The refused point**: a re-plan that confirms no point, but solved one that the forward simulation refused,
      keeps that point (``refused``, the last such of the re-plan). The next re-plan starts warm from it, shifted
      (:meth:`~.receding.HorizonPlanner.starts`), and does not try the cold start: on a grade the cold points are
      refused in runs (the plan's terminal speed off the simulation's by more than PLAN_GRADE_SPEED_REL_TOL; on
      the generated road irregular_2 at 60 km/h 34 cold starts of 150-300 iterations each), and the last point
      shifted is nearer the next optimum than the cold start is. A re-plan whose attempts give no point at all
      tries the cold start again in the next one.

    A flat road ahead, and a confirmed point, end both (:meth:`reset`, :meth:`record`)."""

    def __init__(self):
        self.reset()

    def reset(self) -> None:
        self.failures, self.skips = 0, 0           # cold starts without a point in a row; re-plans still to skip
        self.refused: Candidate | None = None

    def attempts(self, attempts: list[Attempt], tally: Tally) -> list[Attempt]:
        """A grade re-plan's ``attempts`` without the cold start while it waits or a refused point starts it (the
        reason in ``tally``)."""
        reason = None
        if self.skips > 0:
            self.skips -= 1
            reason = f'the cold start found no point on the road ahead {self.failures} time(s) in a row'
        if self.refused is not None:
            reason = 'a point the forward simulation refused a re-plan ago starts this one warm'
        if reason is None:
            return attempts
        tally.rejected[Start.MECHANISM] = Rejection(RejectionKind.SKIPPED, reason)
        return [a for a in attempts if a.label is not Start.MECHANISM]

    def record(self, candidate: Candidate | None, tally: Tally, refused: Candidate | None) -> None:
        """After a grade re-plan: its confirmed point (or None), and the last point the forward simulation refused
        in it (or None)."""
        if candidate is not None:
            self.reset()
            return
        self.refused = refused
        kind = tally.rejected[Start.MECHANISM].kind if Start.MECHANISM in tally.rejected else None
        if kind is RejectionKind.SOLVER:
            self.failures += 1
            self.skips = min(2 ** (self.failures - 1), COLD_SKIP_MAX)
        elif kind is not None and kind is not RejectionKind.SKIPPED:
            self.failures, self.skips = 0, 0


def better_cold_point(tr: Transcription, target_mps: float, soc0: float, guess, parameters, share: Share,
                      direct: NLPSolution) -> NLPSolution:
    """Free mode's cold start on a grade: the better (lower objective) of IPOPT's point from ``guess``
    (``direct``) and a second point by continuation in the road ahead's terminal value (IPOPT from ``guess``
    without it, ``terminal_weight`` 0, then IPOPT's warm start from that optimum with it), in what is left of
    ``share``; the iterations of both counted on the one returned. Only the point returned is checked.

    Why: which local optimum a cold IPOPT path on a grade reaches is decided by the rounding (the BLAS kernel,
    a 1e-14 change of the start; docs/closed_loop.md, Limits). On a long descent (test_choice.py) the
    unperturbed start under OpenBLAS's SkylakeX kernels goes to an optimum of objective -2.154 that the
    forward simulation refuses, where 20 of 20 perturbed starts reach -2.428; the continuation reaches -2.428
    under every kernel tried."""
    left = None if share.max_iter is None else share.max_iter - direct.iterations
    if left is not None and left < 2:
        return direct
    without = np.array(parameters, dtype=float)
    without[CLOSED_LOOP_PARAMETERS.index('terminal_weight')] = 0.0
    first = tr.solve(target_mps, soc0, guess, deadline=share.deadline, parameters=without,
                     max_iter=None if left is None else left - 1)
    other = first
    if first.success:
        rest = None if left is None else max(1, left - first.iterations)
        other = tr.solve(target_mps, soc0, x0=first.x, lam_x0=first.lam_x, lam_g0=first.lam_g,
                         deadline=share.deadline, parameters=parameters, max_iter=rest)
        other.iterations += first.iterations
    better = other if other.success and (not direct.success
                                         or other.fuel_l_per_100km < direct.fuel_l_per_100km) else direct
    better.iterations = direct.iterations + other.iterations
    return better
