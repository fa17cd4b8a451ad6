"""The periodic planner's recent KKT factorisations, one short list per NLP, for Newton's method to start on the one
made nearest a request (:meth:`~.periodic.CruisePlanner._solve_newton`).

Why: the chord steps on a matrix factorised 2 km/h from the request stall at a residual floor (the rounding of
the stationarity rows, amplified by the chord map; free mode 90-95 km/h: 4e-9..4.5e-8, see
:data:`~hev_cruise_planner.solvers.options.KKT_STALL_RATIO`), where on the request's own neighbourhood's they reach
1.5e-10 in three steps. Requests that alternate between two targets (the benchmark's warm re-plans; a driver's
set speed going up and down) then find each target's factorisation here instead of making it again at every other
request. Pure Python, no ROS.
"""

from __future__ import annotations

import numpy as np

from ..solvers.kkt_newton import KKTNewton, Linearization

RECENT_FACTORISATIONS = 4    # kept per NLP: the last ones a Newton point ended on (each ~0.4 MB, 200 x 200)


class RecentFactorisations:
    """The last RECENT_FACTORISATIONS linearisations of one NLP that Newton's steps ended on."""

    def __init__(self):
        self._items: list[Linearization] = []

    def add(self, lin: Linearization | None) -> None:
        if lin is None or lin.p is None or any(item is lin for item in self._items):
            return
        self._items.append(lin)
        del self._items[:-RECENT_FACTORISATIONS]

    def nearest(self, like: Linearization, p) -> Linearization:
        """Of ``like`` and those kept with its active set, the one made at the parameters nearest ``p``."""
        p = np.asarray(p, float).ravel()
        best, distance = like, np.inf if like.p is None else float(np.linalg.norm(like.p - p))
        for item in self._items:
            if item is not like and KKTNewton.same_active_set(item, like):
                d = float(np.linalg.norm(item.p - p))
                if d < distance:
                    best, distance = item, d
        return best
