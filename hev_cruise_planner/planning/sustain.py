"""Fixed mode's charge-sustaining rules in the closed loop (issue 27): a plan's SOC band, the hold plan is the
baseline's own law, and a plan that leaves the battery away from the drive's SOC is not driven.

* :func:`plan_soc_band`: the SOC band of a fixed-mode plan (the NLP's ``soc_low`` and ``soc_high``).

* :func:`hold_soc_reference`: the SOC the hold candidate sustains. In fixed mode the drive's SOC reference (its first
  SOC), the baseline cruise control's own rule; a drive whose every re-plan holds is then the baseline's drive. It was
  each plan's terminal SOC, which fixed mode puts half the cycle's swing (0.8 points at 40 km/h) below the reference:
  on the generated road irregular_1, where every re-plan held, the hold plans' assist spent those 0.8 points and the
  drive lost 0.86 % against the baseline (the SOC's fuel equivalent at the sweet spot is worth more than the
  assist saves). Free mode keeps the plan's terminal SOC (the same as the reference within SOC_END_STEP).
* :func:`strays`: with the SOC more than SOC_SUSTAIN_BAND from the drive's reference (a descent charged it, or a
  climb drained it), a fixed-mode NLP plan whose SOC after SOC_RETURN_CHECK_S is further from the reference than
  the hold plan's (the baseline's law, which returns with a time constant of about 49 s) is not driven: only its
  first second would be, and each next plan puts the return at its end again (on the generated road piecewise_0
  the plans up a 5 % climb held the engine at the road load and never gave back the 2 points the descent before had
  charged: +1.87 points at the end, the baseline +0.39).

Pure Python, no ROS.
"""

from __future__ import annotations

import numpy as np

from ..kinds import Mode
from .horizon_defaults import SOC_BAND_MARGIN, SOC_PLAN_BAND, SOC_SUSTAIN_BAND

# how far into a plan its SOC is compared with the hold plan's, s: a few re-plan periods, short against the plans'
# 100 s cycle and the baseline's 49 s time constant, long enough that one step's rounding does not decide
SOC_RETURN_CHECK_S = 10.0
# a plan's SOC may be this much further from the reference than the hold plan's at that time (the forward
# simulation's SOC tolerance, PLAN_SOC_TOL, is 1e-3 over a whole plan; the first seconds are far closer)
SOC_RETURN_TOL = 1e-4


def plan_soc_band(battery, req) -> tuple[float, float]:
    """Fixed mode: a plan's SOC band (fractions), the orbit's swing from the request's SOC_end with a margin
    (SOC_BAND_MARGIN of it), within SOC_PLAN_BAND of the drive's reference, with room for the SOC now; ``req`` a
    :class:`~.receding.PlanRequest`, ``battery`` the model's."""
    cycle = req.cycle
    margin = SOC_BAND_MARGIN * cycle.soc_swing
    low = max(req.soc_end - margin, min(req.soc_reference - SOC_PLAN_BAND, req.soc_end))
    high = min(req.soc_end + cycle.soc_swing + margin, max(req.soc_reference + SOC_PLAN_BAND,
                                                            req.soc_end + cycle.soc_swing))
    return max(battery.soc_min, min(low, req.soc_in)), min(battery.soc_max, max(high, req.soc_in))


def hold_soc_reference(mode: Mode, soc_reference: float, soc_end: float) -> float:
    """The SOC the hold candidate's cruise control sustains: the drive's ``soc_reference`` in fixed mode, the
    plan's terminal ``soc_end`` in free mode."""
    return float(soc_reference) if mode is Mode.FIXED else float(soc_end)


def soc_at(t_s: float, phases) -> float:
    """A plan's SOC at ``t_s`` (linear between its collocation points; its end beyond it)."""
    t = np.concatenate([np.asarray(ph.t_s, dtype=float) for ph in phases])
    soc = np.concatenate([np.asarray(ph.soc, dtype=float) for ph in phases])
    return float(np.interp(t_s, t, soc))


def hold_soc_at(t_s: float, hold) -> float:
    """The hold candidate's SOC at ``t_s`` (its steps' start values; its final SOC beyond them)."""
    soc = np.append(np.asarray(hold.soc, dtype=float), hold.final_soc)
    t = hold.step_s * np.arange(soc.size)
    return float(np.interp(t_s, t, soc))


def strays(mode: Mode, soc_now: float, soc_reference: float, phases, hold) -> tuple[bool, float, float]:
    """(refuse the plan, its SOC, the hold's SOC at the check time): fixed mode, the SOC now more than
    SOC_SUSTAIN_BAND from ``soc_reference``, and the plan (``phases``) further from it after SOC_RETURN_CHECK_S
    (or at its end, if shorter) than the hold candidate ``hold`` by more than SOC_RETURN_TOL."""
    if mode is not Mode.FIXED or abs(soc_now - soc_reference) <= SOC_SUSTAIN_BAND:
        return False, float('nan'), float('nan')
    end = float(phases[-1].t_s[-1]) - float(phases[0].t_s[0])
    check = min(SOC_RETURN_CHECK_S, end, hold.step_s * np.asarray(hold.soc).size)
    planned, held = soc_at(float(phases[0].t_s[0]) + check, phases), hold_soc_at(check, hold)
    return abs(planned - soc_reference) > abs(held - soc_reference) + SOC_RETURN_TOL, planned, held
