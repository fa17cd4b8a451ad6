"""Free mode: the end of a plan at its shortest horizon, kept while the vehicle is in the phase the plan began in
(docs/closed_loop.md, "The end kept").

A free-mode plan's horizon T is free (0.5 to 2 times the nominal one), and every re-plan chose it again. Where the
plan's own marginal fuel rate is above the orbit's reference rate (on the flat at 80 km/h, where the orbit saves
1.8 %), the cost fuel - r_ref T took T to its lower bound: a plan pulsed now and glided to the orbit's lowest speed at
its end, and a second later the next plan ended a second later. The glide was never driven, and the drive held the
target at the road load (-0.10 % against the cruise control at equal distance and time).

So a re-plan whose structure is the previous published plan's (the vehicle still in the phase that plan began in:
the same phases, the same engine state) for the same target keeps that plan's end where the bound, not the road,
set it: the previous plan sat at its shortest horizon, or kept its own end. Then T = the previous T less the time
since it (``ClosedLoopSpec.held_end``, the NLP's parameter ``end_s``), down to what the phases' minimum durations
need. A plan whose horizon the optimum chose inside its range is re-planned with T free, as before: on hills the
next plan moves its glide onto the next descent, which is where the saving is (the +-3 % sine hills at 60 km/h saved
9.06 % instead of 9.99 % with every end kept). The first re-plan of each phase (after an engine start or stop)
chooses T freely. The cold start keeps the free horizon (:meth:`~.receding.HorizonPlanner.starts`): it is tried
where the warm start found no point.

Pure Python, no ROS.
"""

from __future__ import annotations

from dataclasses import replace

from ..kinds import Mode
from ..ocp.problem import ProblemSpec
from .horizon_defaults import CURRENT_PHASE_MIN_S

# a horizon within this share of the nominal one above its lower bound sits at that bound: IPOPT ends within its
# tolerance (NLP_TOL, 1e-7 on the scaled horizon) of an active bound; 1e-6 leaves room and is 0.04 ms at 43 s
AT_BOUND = 1e-6


def with_held_end(spec: ProblemSpec, held: bool) -> ProblemSpec:
    """``spec`` with its horizon held at the parameter ``end_s`` (``held``) or free."""
    if spec.closed_loop is None or spec.closed_loop.held_end == held:
        return spec
    return replace(spec, closed_loop=replace(spec.closed_loop, held_end=held))


def held_end_s(spec: ProblemSpec, last, published_target_mps: float | None, target_mps: float, first_min_s: float,
               elapsed_s: float | None) -> float | None:
    """The horizon a re-plan keeps (s), or None where it is free: free mode, the previous plan (``last``, a
    confirmed candidate with ``spec`` and ``solution``) published for this target (``published_target_mps``,
    None if the last published plan was a hold plan), a warm re-plan (``elapsed_s``) on the structure of
    ``last`` (``spec``, held or not), and the end still far enough for the current phase's remaining minimum
    ``first_min_s`` and the minimum durations of the phases after it."""
    if (spec.mode is not Mode.FREE or spec.closed_loop is None or last is None or elapsed_s is None
            or published_target_mps != target_mps or with_held_end(last.spec, False) != spec):
        return None
    horizon = float(last.solution.phases[-1].t_s[-1])
    cl = spec.closed_loop
    if not (last.spec.closed_loop.held_end or horizon <= (cl.min_horizon_fraction + AT_BOUND) * spec.horizon_s):
        return None                 # the last plan's horizon was the optimum's, not the bound's: choose it again
    end = horizon - float(elapsed_s)
    current = cl.current_phase
    need = max(first_min_s, CURRENT_PHASE_MIN_S) + sum(ph.min_duration_s or 0.0 for ph in spec.phases[current + 1:])
    return end if end >= need else None
