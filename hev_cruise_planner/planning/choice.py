"""The closed loop's choice between the NLP plan and the hold plan, and the virtual vehicle both keep to.

:func:`choose` is the last step of :meth:`~.receding.HorizonPlanner.plan`: the confirmed NLP plan if it stays
near the virtual vehicle (:func:`runs_away`) and is no dearer than the hold candidate (by
:func:`~hev_cruise_planner.vehicle.equivalence.corrected_fuel_l` per distance), else the hold plan. Both keep
the drive's mean speed on the virtual vehicle at the target (issue 27): the NLP plan by its terminal condition
s(T) = v_e T + gap, the hold candidate by holding :func:`hold_speed_mps`, the speed that closes the gap over the
nominal horizon (holding the target itself kept whatever gap a descent's plans had left: 89 m, +1.8 % over a
300 s drive on the generated road piecewise_4). Pure Python, no ROS.
"""

from __future__ import annotations

import numpy as np

from ..kinds import Mode
from ..ocp.forward_sim import planned_fuel_l
from ..vehicle import model
from ..vehicle.equivalence import corrected_fuel_l
from .hold import hold_candidate
from .outcomes import HoldReason, HorizonPlan, PlanKind, Rejection, RejectionKind, Start
from .plan import Plan
from .sustain import SOC_RETURN_CHECK_S, hold_soc_reference, strays

# How far a plan may take the vehicle from the virtual vehicle, in peak-to-peak swings of the periodic orbit about it
# (ReferenceCycle.excursion_m: 28.2, 31.6 and 41.4 m at 80, 60 and 40 km/h). Entering the orbit a plan swings more
# than the orbit (on the flat from the target speed: 44.6 m at 60 km/h, test_choice), and on hills the optimum runs
# ahead on the descents and falls behind on the rises: the cold plans on the +-3 % sine hills from 250 m before a
# crest (test_horizon) reach 82 m ahead, 2.6 swings; in the 600 s hill drive at 60 km/h a band of 2 swings refused
# one plan (saving 8.46 -> 8.00 %, 7.97 -> 7.96 % at equal distance and time), 3 swings none. On the generated road
# piecewise_4 the plans had run 184 m ahead down its 2.8 km descents; with 3 swings (95 m at 60 km/h) the drive's
# mean speed is 0.33 % above the target (docs/closed_loop.md).
RUN_AWAY_SWINGS = 3.0
# beyond the band by more than this, m (the plan's distance is the NLP's collocated one; a metre is well above
# its error)
RUN_AWAY_MARGIN_M = 1.0


def hold_speed_mps(target_speed_mps: float, gap_m: float, horizon_s: float, band: tuple[float, float]) -> float:
    """The speed the hold candidate holds: the target plus the gap to the virtual vehicle (m, positive: behind
    it) spread over ``horizon_s``, within the plans' speed ``band`` (lo, hi), m/s."""
    return float(np.clip(target_speed_mps + gap_m / horizon_s, band[0], band[1]))


def virtual_vehicle_offsets(phases, target_speed_mps: float, gap_m: float) -> np.ndarray:
    """How far ahead of the virtual vehicle (m) a plan is at each of its points: s(t) - (v_e t + gap); -gap at
    its start, 0 at its end where the terminal condition holds."""
    t = np.concatenate([np.asarray(ph.t_s, dtype=float) for ph in phases])
    s = np.concatenate([np.asarray(ph.distance_m, dtype=float) for ph in phases])
    return s - target_speed_mps * t - gap_m


def runs_away(offsets: np.ndarray, gap_m: float, excursion_m: float) -> bool:
    """Does a plan (its :func:`virtual_vehicle_offsets`) take the vehicle further from the virtual vehicle than
    it is now and than RUN_AWAY_SWINGS of the periodic orbit's own swing (``excursion_m``,
    :attr:`~.reference.ReferenceCycle.excursion_m`), by more than RUN_AWAY_MARGIN_M? Such a plan puts the return
    to the virtual vehicle at the end of its horizon, which the next plan moves on again: on a long descent the
    vehicle ran 184 m ahead (issue 27). Refused, the drive holds (:func:`hold_speed_mps`), so that the lead
    cannot grow beyond max(the lead now, the band)."""
    band = RUN_AWAY_SWINGS * excursion_m
    ahead, behind = max(-gap_m, band), min(-gap_m, -band)
    return bool(np.max(offsets) > ahead + RUN_AWAY_MARGIN_M or np.min(offsets) < behind - RUN_AWAY_MARGIN_M)


def choose(planner, req, candidate, grade_preview, tally) -> HorizonPlan:
    """The plan of :meth:`~.receding.HorizonPlanner.plan` for the checked request ``req`` (a
    :class:`~.receding.PlanRequest`): the NLP ``candidate`` (a confirmed :class:`~.chain.Candidate`, or None) if
    it does not run away from the virtual vehicle (free mode) and is no dearer than the hold candidate (by
    corrected_fuel_l per distance), else the hold plan; over the NLP plan's horizon (or the nominal one)."""
    p, target, rejected = planner.params, req.target, tally.rejected
    horizon = (sum(float(ph.t_s[-1] - ph.t_s[0]) for ph in candidate.solution.phases) if candidate is not None
               else planner.horizon_s)
    speed = hold_speed_mps(target, req.gap_m, planner.horizon_s, planner.band(target))
    hold = hold_candidate(p, req.v0, req.soc0, speed, hold_soc_reference(planner.mode, req.soc_reference, req.soc_end),
                          horizon, grade_preview, req.engine_on)
    hold_cost = corrected_fuel_l(p, hold.fuel_l, hold.starts, planner.start_penalty_l, req.soc_end, hold.final_soc,
                                 hold.final_speed_mps, target)
    common = dict(target_speed_mps=target, horizon_s=horizon, hold_corrected_fuel_l=hold_cost,
                  hold_distance_m=hold.distance_m, solve_time_s=0.0, iterations=tally.iterations, hold=hold,
                  rejected=rejected, params=p)
    if candidate is not None:
        label, spec, sol = candidate.label, candidate.spec, candidate.solution
        phases = sol.phases
        last = phases[-1]
        fuel = planned_fuel_l(p, phases)
        starts = spec.closed_loop.engine_starts(spec)
        cost = corrected_fuel_l(p, fuel, starts, planner.start_penalty_l, req.soc_end, float(last.soc[-1]),
                                float(last.speed_mps[-1]), target)
        distance = float(last.distance_m[-1])
        offsets = virtual_vehicle_offsets(phases, target, req.gap_m)
        if planner.mode is Mode.FREE and runs_away(offsets, req.gap_m, req.cycle.excursion_m):
            rejected[label] = Rejection(RejectionKind.OFF_TARGET, (
                f'leaves the virtual vehicle ({offsets.min():.1f} to {offsets.max():.1f} m ahead of it, now '
                f'{-req.gap_m:.1f}; the band {RUN_AWAY_SWINGS * req.cycle.excursion_m:.1f} m)'))
            reason = HoldReason.OFF_TARGET
        elif (away := strays(planner.mode, req.soc_in, req.soc_reference, phases, hold))[0]:
            rejected[label] = Rejection(RejectionKind.SOC_AWAY, (
                f'SOC {away[1]:.4f} after {SOC_RETURN_CHECK_S:g} s, the hold plan {away[2]:.4f}: further from the '
                f"drive's {req.soc_reference:.4f} (now {req.soc_in:.4f})"))
            reason = HoldReason.SOC_AWAY
        elif model.l_per_100km(cost, distance) <= model.l_per_100km(hold_cost, hold.distance_m):
            cs_power, cs_fuel = model.constant_speed_fuel(p, target)
            plan = Plan(mode=planner.mode, target_speed_mps=target, soc0=req.soc_in, horizon_s=horizon,
                        fuel_l_per_100km=model.l_per_100km(fuel, distance), cs_fuel_l_per_100km=float(cs_fuel),
                        cs_engine_power_w=float(cs_power), knot_times_s=list(sol.knot_times_s),
                        converged=sol.converged, solve_time_s=0.0, phases=phases,
                        charging_modes=sol.charging_modes, start=label, iterations=tally.iterations,
                        forward_sim=candidate.check, rejected=rejected, params=p)
            return HorizonPlan(kind=PlanKind.PULSE_GLIDE, corrected_fuel_l=cost, distance_m=distance,
                               engine_starts=starts, start=label, converged=sol.converged, plan=plan, spec=spec,
                               **common)
        else:
            rejected[label] = Rejection(RejectionKind.DEARER, 'no cheaper than holding the target')
            reason = HoldReason.CHEAPER
    else:
        reason = HoldReason.NO_PLAN_CONFIRMED if rejected else HoldReason.CYCLE_DOES_NOT_PAY
    return HorizonPlan(kind=PlanKind.HOLD, corrected_fuel_l=hold_cost, distance_m=hold.distance_m,
                       engine_starts=hold.starts, start=Start.HOLD, converged=True, hold_reason=reason, **common)
