"""Free mode's cold start on a grade in the receding-horizon planner: the better of two IPOPT points (see
:func:`better_cold_point`). Pure CasADi/NumPy, no ROS."""

from __future__ import annotations

import numpy as np

from ..ocp.problem import CLOSED_LOOP_PARAMETERS
from ..ocp.transcription import NLPSolution, Transcription
from .chain import Share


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
