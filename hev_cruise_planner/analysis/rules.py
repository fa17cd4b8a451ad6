"""Compromise Rules A and B of paper Section VI as solvable strategies.

Both rules are free-speed cruising (mean speed = target, v(0) = v(t_f), SOC(0) = SOC(t_f)) with one pulse
phase and one glide phase, and a ride-comfort limit on the acceleration in the pulse phase:

* **Rule A** - pulse: engine fixed at the sweet spot P_S, motor in charge mode (P_m <= 0) absorbing the
  power the acceleration limit does not let through; glide: engine off, first coasting (P_m = 0), then
  driving electrically (P_m >= 0) until the stored charge is spent. Both speed and SOC swing.
* **Rule B** - battery unused (P_m = 0 in both phases); pulse: engine free (the optimiser settles on the
  lower power the acceleration limit allows); glide: engine off.

The acceleration axis ``max_accel_mps2`` is a cap on dv/dt (eq. 4) at every collocation point of the
pulse phase, i.e. the largest acceleration the driver feels. Results also report the achieved mean
acceleration of the pulse (the quantity of Fig. 8(b)). Above the cap that Speed-PnG itself needs, both
rules are Speed-PnG; as the cap goes to zero Rule A tends to SOC-PnG with the engine at the sweet spot
(the speed can no longer swing, so all the surplus goes through the battery) and Rule B tends to CS.

Why Rule A's glide has two sub-phases, and why the cap also binds the electric drive: with one smooth glide
phase in which the motor is free, IPOPT drives the motor in bursts between collocation points (at low
torque the machine is inefficient, eq. 11 map), a point that forward simulation rejects (SOC error up to
7e-4). Splitting the glide into a coast phase (motor off) and an electric-drive phase with only 5 LGL
points leaves one smooth burst per cycle, which verifies. The acceleration cap applies to the electric
drive too: otherwise the burst accelerates the car harder than the comfort limit (0.4 m/s^2 at 20 km/h with a
0.2 m/s^2 cap), which would defeat the rule. Rule B's glide is a pure coast and needs neither.

Horizon: t_f = 20 s, as for Speed-PnG (paper IV-A), so that the high-acceleration end is exactly the
Speed-PnG problem. The cycle always fits in 20 s: a lower cap only lengthens the pulse share of the
horizon and shrinks the speed swing (pulse and glide durations are free), and at a fixed speed the
two-level fuel per distance does not depend on the cycle length.

Fig. 10 solves each rule over its grid of caps at one speed with :func:`solve_rule_over_caps`: a
continuation along the caps on one shared NLP, with the rule's own starts where the cap shapes the pulse,
never dearer than solving each cap alone with :func:`solve_rule_a` / :func:`solve_rule_b`.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy.integrate import cumulative_trapezoid
from scipy.optimize import brentq

from ..ocp import guesses
from ..ocp.lgl import lgl_nodes
from ..ocp.problem import PhaseTrajectory, ProblemSpec, battery_unused, rule_a_spec, rule_b_spec
from ..vehicle import model
from ..vehicle.params import HEVParams
from ..vehicle.pulse_cycles import START_PULSE_MARGIN
from .common import StrategyResult, solve_spec

RULE_HORIZON_S = 20.0
# IPOPT iterations per start of a rule solve; a start that needs more counts as failed. Measured over the full
# Fig. 10 (504 starts, 38,167 iterations with the general limit of 3,000): the 18 starts that went beyond 300
# took 7,400 of them, each wandering at mu = 1e-11 with the cost settled to 3e-7 l/100 km (dual infeasibility
# stuck near 1e-5, above the acceptable level); with this limit no point of the map moved by more than
# 2.6e-7 l/100 km, because another start or the continuation reaches the same optimum in fewer iterations.
RULE_MAX_ITER = 300
# A continuation step is not solved when the cap is inactive at its source, with this relative margin below both
# caps: the source is then a KKT point of the neighbour's NLP as well (the cap rows carry no multiplier at it).
CAP_INACTIVE_MARGIN = 1e-3


def full_accel_mps2(p: HEVParams, v_mps: float) -> float:
    """Acceleration at v with the whole sweet-spot power on the wheels (no charging), m/s^2."""
    return float(model.acceleration(p, v_mps, model.best_efficiency_point(p)[0], 0.0))


def rule_a_start(p: HEVParams, spec: ProblemSpec, v_mps: float, soc0: float, a: float):
    """Rule A start: constant acceleration ``a`` at P_S with the surplus charged, then a constant
    deceleration with the motor spending the charge (sampled into the coast and drive phases). The pulse
    length balances the SOC; None if the cap
    already lets the whole sweet-spot power through (then the Speed-PnG start applies)."""
    ps, eta_c, mass = model.best_efficiency_point(p)[0], p.vehicle.cvt_efficiency, p.vehicle.mass
    tf = spec.horizon_s
    if a <= 0:
        return None

    def profile(t_p, n=401):
        t_g = tf - t_p
        dv = a * t_p
        v0 = v_mps - dv / 2.0
        tp = np.linspace(0.0, t_p, n)
        tg = np.linspace(t_p, tf, n)
        vp = v0 + a * tp
        vg = v0 + dv - dv / t_g * (tg - t_p)
        pm_p = np.minimum(mass * vp * a + model.cruise_wheel_power(p, vp) - eta_c * ps, 0.0)
        pm_g = np.maximum(model.cruise_wheel_power(p, vg) - mass * vg * dv / t_g, 0.0)
        rp = model.soc_rate(p, model.battery_power_w(p, vp, pm_p, True))
        rg = model.soc_rate(p, model.battery_power_w(p, vg, pm_g, False))
        return tp, vp, pm_p, rp, tg, vg, pm_g, rg

    def residual(t_p):
        tp, _, _, rp, tg, _, _, rg = profile(t_p)
        return np.trapezoid(rp, tp) + np.trapezoid(rg, tg)

    lo, hi = 1e-3 * tf, min((1 - 1e-3) * tf, v_mps / a)      # keep v0 >= v / 2
    if residual(lo) * residual(hi) > 0:
        return None
    t_p = brentq(residual, lo, hi, xtol=1e-9)
    tp, vp, pm_p, rp, tg, vg, pm_g, rg = profile(t_p)
    soc_p = soc0 + cumulative_trapezoid(rp, tp, initial=0.0)
    soc_g = soc_p[-1] + cumulative_trapezoid(rg, tg, initial=0.0)
    s_p = cumulative_trapezoid(vp, tp, initial=0.0)
    s_g = s_p[-1] + cumulative_trapezoid(vg, tg, initial=0.0)
    # sample the ramp at the LGL points: phase 1 the pulse, phases 2 and 3 split the glide in halves
    t_g0, t_g1 = t_p, tf
    bounds = [(0.0, t_p), (t_g0, 0.5 * (t_g0 + t_g1)), (0.5 * (t_g0 + t_g1), t_g1)]
    out = []
    for q, ((a_, b_), ph) in enumerate(zip(bounds, spec.phases)):
        t = a_ + (lgl_nodes(ph.n_points) + 1.0) * (b_ - a_) / 2.0
        tt, vv, ss, cc, pm = (tp, vp, s_p, soc_p, pm_p) if q == 0 else (tg, vg, s_g, soc_g, pm_g)
        pm_q = np.zeros(t.size) if ph.motor_power_w == (0.0, 0.0) else np.interp(t, tt, pm)
        out.append(PhaseTrajectory(t, np.interp(t, tt, ss), np.interp(t, tt, vv), np.interp(t, tt, cc),
                                   np.full(t.size, ps if q == 0 else 0.0), pm_q))
    return out


def _safe(build, *args):
    """A start, or None if its builder fails (a start is only a hint; the other starts still run)."""
    try:
        return build(*args)
    except (ValueError, RuntimeError, ArithmeticError):
        return None


def _rule_settings(a: float, spec: ProblemSpec) -> dict:
    return {'max_accel_mps2': float(a), 'horizon_s': spec.horizon_s}


def solve_rule_a(params: HEVParams, v_mps: float, max_accel_mps2: float, soc0: float = 0.5,
                 horizon_s: float = RULE_HORIZON_S, n_points: int = 15, keep_phases: bool = True
                 ) -> StrategyResult:
    """Rule A at mean speed ``v_mps`` with the pulse acceleration capped at ``max_accel_mps2``.

    Infeasible (``success`` False) where the sweet spot cannot hold the speed (above the Speed-PnG
    break-even, ~104 km/h) or where the CVT ratio limit caps the engine below P_S at the low end of the swing.
    """
    p = params
    spec = rule_a_spec(model.best_efficiency_point(p)[0], max_accel_mps2, horizon_s, n_points)
    settings = _rule_settings(max_accel_mps2, spec)
    cs_power, cs_fuel = model.constant_speed_fuel(p, v_mps)
    if model.best_efficiency_point(p)[0] <= cs_power:
        return StrategyResult('rule_a', v_mps, False, math.nan, float(cs_fuel),
                              status='sweet-spot power below the constant-speed demand', settings=settings)
    # the ramp at the cap and at 3/4 of it (near the cap at which the surplus vanishes, the ramp at the cap
    # itself can start IPOPT where its restoration phase fails)
    sweet = model.best_efficiency_point(p)[0]
    starts = [('rule_a_ramp', _safe(rule_a_start, p, spec, v_mps, soc0, max_accel_mps2)),
              ('rule_a_ramp_0.75', _safe(rule_a_start, p, spec, v_mps, soc0, 0.75 * max_accel_mps2)),
              ('speed_png', _safe(guesses.speed_pulse_and_glide, p, spec, v_mps, soc0, sweet))]
    res = solve_spec(p, spec, 'rule_a', v_mps, soc0, starts, settings, keep_phases, RULE_MAX_ITER)
    if res.success and max_accel_mps2 < full_accel_mps2(p, v_mps):
        return res
    # Where the cap lets the whole sweet-spot power through, the optimum leaves the battery alone, and the
    # free-motor problem can land on a point with tiny motor bursts that forward simulation rejects. The
    # battery-unused subset of Rule A (P_m = 0 everywhere: a feasible Rule A plan) is solved as well and
    # the cheaper verified point is kept.
    sub = battery_unused(spec)
    alt = solve_spec(p, sub, 'rule_a', v_mps, soc0,
                     [('speed_png/battery_unused', _safe(guesses.speed_pulse_and_glide, p, sub, v_mps, soc0,
                                                                     model.best_efficiency_point(p)[0]))],
                     settings, keep_phases, RULE_MAX_ITER)
    if alt.success and (not res.success or alt.fuel_l_per_100km < res.fuel_l_per_100km):
        alt.solve_time_s += res.solve_time_s
        return alt
    if not res.success and not alt.success:
        res.status = f'{res.status}; battery-unused subset: {alt.status}'
    return res


def solve_rule_b(params: HEVParams, v_mps: float, max_accel_mps2: float, soc0: float = 0.5,
                 horizon_s: float = RULE_HORIZON_S, n_points: int = 15, keep_phases: bool = True
                 ) -> StrategyResult:
    """Rule B at mean speed ``v_mps`` with the pulse acceleration capped at ``max_accel_mps2``.

    Starts: on/off cycles (battery unused) with the engine at the power that gives ``max_accel_mps2`` at
    the mean speed and at the sweet spot; IPOPT then moves the engine power to the best one under the cap.
    """
    p = params
    spec = rule_b_spec(max_accel_mps2, horizon_s, n_points)
    settings = _rule_settings(max_accel_mps2, spec)
    cs_power, _ = model.constant_speed_fuel(p, v_mps)
    ps = model.best_efficiency_point(p)[0]
    powers = []
    for v_ref in (v_mps, 0.97 * v_mps):
        pw = (model.cruise_wheel_power(p, v_ref) + p.vehicle.mass * v_ref * max_accel_mps2) / p.vehicle.cvt_efficiency
        powers.append(min(max(pw, START_PULSE_MARGIN * cs_power), p.engine.power_max))
    if ps > START_PULSE_MARGIN * cs_power:
        powers.append(ps)
    starts = []
    for pw in powers:
        starts.append((f'on_off_{pw / 1e3:.2f}kW', _safe(guesses.speed_pulse_and_glide, p, spec, v_mps, soc0, pw)))
    return solve_spec(p, spec, 'rule_b', v_mps, soc0, starts, settings, keep_phases, RULE_MAX_ITER)


RULE_SOLVERS = {'rule_a': solve_rule_a, 'rule_b': solve_rule_b}
CAP_MONOTONE_REL_TOL = 1e-9     # a cap's fuel above a lower cap's by more than this (relative) is a local optimum


def _rule_spec(p: HEVParams, rule: str, max_accel_mps2: float, horizon_s: float, n_points: int) -> ProblemSpec:
    if rule == 'rule_a':
        return rule_a_spec(model.best_efficiency_point(p)[0], max_accel_mps2, horizon_s, n_points)
    return rule_b_spec(max_accel_mps2, horizon_s, n_points)


def peak_capped_accel_mps2(p: HEVParams, spec: ProblemSpec, phases: list[PhaseTrajectory]) -> float:
    """The largest dv/dt (eq. 4) at the LGL points of the phases of ``spec`` that carry an acceleration cap:
    the left-hand side of the cap's rows of g, m/s^2."""
    peak = -math.inf
    for ph, tr in zip(spec.phases, phases):
        if ph.max_accel_mps2 is not None:
            acc = model.acceleration(p, tr.speed_mps, tr.engine_power_w, tr.motor_power_w)
            peak = max(peak, float(np.max(acc)))
    return peak


def _cheaper(a: StrategyResult | None, b: StrategyResult) -> StrategyResult:
    """The cheaper verified result of two at one cap, with the solve time of both."""
    if a is None:
        return b
    best = b if b.success and (not a.success or b.fuel_l_per_100km < a.fuel_l_per_100km) else a
    best.solve_time_s = a.solve_time_s + b.solve_time_s
    if not best.success and a is not b:
        best.status = f'{a.status}; {b.status}'
    return best


def solve_rule_over_caps(params: HEVParams, rule: str, v_mps: float, caps_mps2, soc0: float = 0.5,
                         horizon_s: float = RULE_HORIZON_S, n_points: int = 15, keep_phases: bool = True
                         ) -> list[StrategyResult]:
    """Rule A or B (``rule`` 'rule_a' or 'rule_b') at mean speed ``v_mps`` over acceleration caps (m/s^2),
    with continuation along the caps: one result per cap, in the order given (Fig. 10).

    Every cap below the acceleration of the whole sweet-spot power at the mean speed (:func:`full_accel_mps2`,
    where the cap shapes the pulse) is solved from the rule's own starts, as :func:`solve_rule_a` and
    :func:`solve_rule_b` do, so there the result is never dearer than theirs. A larger cap only enlarges the
    feasible set (one bound relaxed), so the optimal fuel cannot rise with the cap: every cap above the
    lowest is also solved from the best verified point of the cap below it (feasible there), and, on the way
    back down to that acceleration, every cap from the best point of the cap above it; each keeps the
    cheapest point that forward simulation confirms. Where the cap is inactive at the neighbour's point (its
    peak capped acceleration below both caps by :data:`CAP_INACTIVE_MARGIN`), that point is taken as it is:
    it is a KKT point of this cap's NLP too. Above that acceleration the cap stops shaping the optimum, which
    the continuation carries up; a cap left there without a verified point, or with one dearer than a lower
    cap's (a local optimum, since the feasible set only grew), is solved from the rule's own starts too, and
    keeps the cheaper. All caps share one NLP (a cap is a bound,
    :meth:`~..transcription.Transcription.for_spec`). Every start has :data:`RULE_MAX_ITER` IPOPT iterations.
    """
    if rule not in RULE_SOLVERS:
        raise ValueError(f'rule must be one of {sorted(RULE_SOLVERS)}, got {rule!r}')
    caps = sorted({float(a) for a in caps_mps2})
    shaping = full_accel_mps2(params, v_mps)
    best: dict[float, StrategyResult] = {}
    own_done = set()

    def own(a: float) -> None:
        own_done.add(a)
        best[a] = _cheaper(best.get(a), RULE_SOLVERS[rule](params, v_mps, a, soc0, horizon_s, n_points,
                                                            keep_phases=True))

    def from_neighbour(a: float, src: StrategyResult, direction: str) -> None:
        spec = _rule_spec(params, rule, a, horizon_s, n_points)
        src_cap = src.settings['max_accel_mps2']
        label = f'continuation {direction} from {src_cap:g} m/s^2'
        if peak_capped_accel_mps2(params, spec, src.phases) < (1.0 - CAP_INACTIVE_MARGIN) * min(a, src_cap):
            # the cap is inactive at the source and stays so: the source is a KKT point of this cap's NLP
            # too, with the same cost and the same forward simulation; IPOPT would start there anew
            res = dataclasses.replace(src, settings=_rule_settings(a, spec), solve_time_s=0.0,
                                      start=f'{label} (cap inactive)')
        else:
            res = solve_spec(params, spec, rule, v_mps, soc0, [(label, src.phases)], _rule_settings(a, spec),
                             keep_phases=True, max_iter=RULE_MAX_ITER)
        best[a] = _cheaper(best.get(a), res)

    source = None                 # the best verified point of the last cap, on the way up, then down
    for a in caps:
        if source is None or a < shaping:
            own(a)
        if source is not None:
            from_neighbour(a, source, 'up')
        source = best[a] if best[a].success else source
    for a in reversed(caps[:-1]):
        if a < shaping:
            break                 # the own starts ran at every cap from here down
        if source is not None:
            from_neighbour(a, source, 'down')
        source = best[a] if best[a].success else source
    lowest_fuel = math.inf
    for a in caps:
        res = best[a]
        if a not in own_done and (not res.success or res.fuel_l_per_100km > lowest_fuel * (1.0 + CAP_MONOTONE_REL_TOL)):
            own(a)
            res = best[a]
        if res.success:
            lowest_fuel = min(lowest_fuel, res.fuel_l_per_100km)
    out = []
    for a in (float(x) for x in caps_mps2):
        res = best[a]
        if not keep_phases:
            res = dataclasses.replace(res, phases=None)
        out.append(res)
    return out
