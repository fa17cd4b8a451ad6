"""The planners' two failure types, shared by every layer (this module imports nothing).

A caller of :meth:`~.planning.periodic.CruisePlanner.solve` or :meth:`~.planning.receding.HorizonPlanner.plan`
sees only these two; anything else escaping them is a bug.
"""


class InvalidRequest(ValueError):
    """A request that cannot be planned as asked (bad number, out of range). Nothing was solved."""


class PlanningError(RuntimeError):
    """The solver did not produce a usable plan (infeasible, not converged, time limit)."""
