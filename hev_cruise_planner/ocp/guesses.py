"""Initial guesses for the knotted NLP, built from the fuel-saving mechanism of paper Section V.

The cruising problem is non-convex: from a constant-speed start IPOPT stays at constant speed, and a
poor on/off start falls into a local minimum. The guesses here are feasible (or nearly so) trajectories of
the two pulse-and-glide strategies, so that each IPOPT run starts in the basin of the optimum it represents
(constant speed needs no start: the planner adds the exact CS plan itself):

* ``speed_pulse_and_glide``: engine at a pulse power (the sweet spot) then off, battery unused; v(0) and the
  pulse length such that v(0) = v(t_f) and s(t_f) = v_e t_f (Speed-PnG, Section IV-A), from the
  semi-analytic :class:`~.physics.OnOffCycle` (or Runge-Kutta shooting where that fails).
* ``soc_pulse_and_glide``: constant speed, engine at the pulse power of the charge-balanced two-level
  cycle (eqs. 28-33 with the real losses), then off while the motor drives (SOC-PnG, Section IV-B).
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from ..kinds import Mode
from ..vehicle import model
from ..vehicle.params import HEVParams
from ..vehicle.pulse_cycles import (
    best_two_level_soc_cycle,
    mechanism_beats_cs,
    on_off_cycle,
    on_off_cycle_solution,
    on_off_rhs,
    shoot_on_off_cycle,
    two_level_soc_cycle,
)
from .lgl import lgl_nodes
from .problem import PhaseTrajectory, ProblemSpec


def _phase_times(spec: ProblemSpec, knot_fractions: list[float]) -> list[np.ndarray]:
    """Absolute LGL times of each phase for given phase-duration fractions."""
    out, t0 = [], 0.0
    for ph, frac in zip(spec.phases, knot_fractions):
        dur = frac * spec.horizon_s
        out.append(t0 + (lgl_nodes(ph.n_points) + 1.0) * dur / 2.0)
        t0 += dur
    return out


def _fractions_for(spec: ProblemSpec, first_fraction: float) -> list[float]:
    """Split the horizon: phase 1 gets ``first_fraction``, the rest is shared by the other free phases."""
    n = len(spec.phases)
    if n == 1:
        return [1.0]
    fixed = [ph.duration_fraction for ph in spec.phases]
    if all(f is not None for f in fixed):
        return list(fixed)
    first = fixed[0] if fixed[0] is not None else first_fraction
    rest_free = [i for i in range(1, n) if fixed[i] is None]
    remaining = 1.0 - first - sum(f for f in fixed[1:] if f is not None)
    out = [first] + [fixed[i] if fixed[i] is not None else remaining / max(len(rest_free), 1)
                     for i in range(1, n)]
    return out



def speed_pulse_and_glide(p: HEVParams, spec: ProblemSpec, speed_mps: float, soc0: float,
                          pulse_power_w: float | None = None) -> list[PhaseTrajectory] | None:
    """Speed-PnG start: engine at ``pulse_power_w`` (default: the sweet spot), then off in the last phase.

    With three phases the pulse is split where the CVT-ratio cap on engine power stops binding, so that
    each phase is smooth; with two, phase 1 is the whole pulse.
    """
    if spec.mode is not Mode.FREE or len(spec.phases) not in (2, 3):
        return None
    if pulse_power_w is None:
        pulse_power_w = model.best_efficiency_point(p)[0]
    cycle = on_off_cycle(p, float(pulse_power_w))
    solution = on_off_cycle_solution(p, float(pulse_power_w), float(speed_mps), float(spec.horizon_s))
    if solution is not None:
        v_low, v_high, t_pulse, _ = solution
        t_cap = cycle.pulse_integrals(v_low, cycle.v_kink)[0] if v_low < cycle.v_kink < v_high else None
        s_pulse_end = cycle.pulse_integrals(v_low, v_high)[1]

        def states(q, t):
            if q < len(spec.phases) - 1:
                dist, speed = cycle.pulse_states(v_low, v_high, t)
                return dist, speed, cycle.engine_power(speed)
            return (s_pulse_end + cycle.glide_distance(v_high, t - t_pulse),
                    cycle.glide_speed(v_high, t - t_pulse), np.zeros(t.size))
    else:
        # Near the lowest speeds the pulse starts where the capped engine can barely accelerate and the
        # quadrature above is singular; Runge-Kutta shooting handles that (slowly).
        shot = shoot_on_off_cycle(p, speed_mps, spec.horizon_s, pulse_power_w)
        if shot is None:
            return None
        v0, t_pulse = shot
        rhs = on_off_rhs(p, pulse_power_w, t_pulse)
        dense_pulse = solve_ivp(rhs, (0.0, t_pulse), [0.0, v0], method='DOP853', rtol=1e-10, atol=1e-10,
                                dense_output=True).sol
        dense_glide = solve_ivp(rhs, (t_pulse, spec.horizon_s), dense_pulse(t_pulse), method='DOP853',
                                rtol=1e-10, atol=1e-10, dense_output=True).sol
        t_cap = capped_pulse_time(p, dense_pulse, t_pulse, pulse_power_w)

        def states(q, t):
            if q < len(spec.phases) - 1:
                dist, speed = dense_pulse(t)
                return dist, speed, cycle.engine_power(speed)
            dist, speed = dense_glide(t)
            return dist, speed, np.zeros(t.size)
    knots = [t_pulse]
    if len(spec.phases) == 3:
        knots = [t_cap if t_cap is not None else 0.5 * t_pulse, t_pulse]
    fractions = [(b - a) / spec.horizon_s for a, b in zip([0.0] + knots, knots + [spec.horizon_s])]
    for ph, frac in zip(spec.phases, fractions):
        if ph.duration_fraction is not None and abs(ph.duration_fraction - frac) > 1e-9:
            return None  # a phase of fixed length does not fit this cycle
    out = []
    for q, t in enumerate(_phase_times(spec, fractions)):
        dist, speed, pe = states(q, t)
        out.append(PhaseTrajectory(t, dist, speed, np.full(t.size, soc0), pe, np.zeros(t.size)))
    return out


def capped_pulse_time(p: HEVParams, speed_of_t, t_pulse: float, pulse_power_w: float) -> float | None:
    """Time in the pulse at which the CVT-ratio cap on engine power rises above the pulse power.

    At low vehicle speed i_C <= i_C,max caps the engine below its pulse power; the cap rises with speed,
    so the engine power has a kink there. Returns None if the cap does not bind at the start of the pulse.
    """
    def margin(t):
        return model.engine_power_cap_w(p, float(speed_of_t(t)[1])) - pulse_power_w
    if margin(0.0) >= 0:
        return None
    if margin(t_pulse) <= 0:
        return 0.5 * t_pulse
    return float(brentq(margin, 0.0, t_pulse, xtol=1e-10))


def soc_pulse_and_glide(p: HEVParams, spec: ProblemSpec, speed_mps: float, soc0: float,
                        pulse_power_w: float | None = None) -> list[PhaseTrajectory] | None:
    """SOC-PnG start: constant speed; phase 1 engine on and charging, phase 2 engine off, motor drives."""
    if pulse_power_w is None:
        best = best_two_level_soc_cycle(p, speed_mps)
        if best is None:
            return None
        pulse_power_w = best[0]
    fuel, fraction = two_level_soc_cycle(p, speed_mps, pulse_power_w)
    if not np.isfinite(fuel):
        return None
    fractions = _fractions_for(spec, fraction)
    times = _phase_times(spec, fractions)
    wheel = model.cruise_wheel_power(p, speed_mps)
    t_knot = fractions[0] * spec.horizon_s
    pm_charge = wheel - p.vehicle.cvt_efficiency * pulse_power_w
    soc_rate_charge = model.soc_rate(p, model.battery_power_w(p, speed_mps, pm_charge, True))
    soc_rate_glide = model.soc_rate(p, model.battery_power_w(p, speed_mps, wheel, False))
    soc_peak = soc0 + soc_rate_charge * t_knot
    out = []
    for q, t in enumerate(times):
        n = t.size
        if q == 0:
            soc = soc0 + soc_rate_charge * (t - t[0])
            pe, pm = np.full(n, pulse_power_w), np.full(n, pm_charge)
        else:
            soc = soc_peak + soc_rate_glide * (t - t_knot)
            pe, pm = np.zeros(n), np.full(n, wheel)
        out.append(PhaseTrajectory(t, speed_mps * t, np.full(n, speed_mps), soc, pe, pm))
    return out


def all_guesses(p: HEVParams, spec: ProblemSpec, speed_mps: float, soc0: float):
    """The mechanism-based starts for a pulse/glide problem, as (name, trajectory) pairs.

    Free mode: Speed-PnG with the engine at the sweet spot. Fixed mode: the best two-level SOC-PnG cycle.
    Each start is offered only if its own cycle already beats constant speed: this is the planner's cheap
    check (Section V: above the break-even speed the mechanism's cycle cannot beat CS, and neither did the
    optimiser in the dense and random-restart checks of test/test_global.py). Constant speed needs no
    start: the planner adds the exact CS plan itself.
    """
    out = []
    if not mechanism_beats_cs(p, spec.mode, spec.horizon_s, speed_mps):
        return out
    if spec.mode is Mode.FREE:
        g = speed_pulse_and_glide(p, spec, speed_mps, soc0, model.best_efficiency_point(p)[0])
        if g is not None:
            out.append(('speed_png', g))
    elif len(spec.phases) >= 2:
        best = best_two_level_soc_cycle(p, speed_mps)
        g = soc_pulse_and_glide(p, spec, speed_mps, soc0, best[0])
        if g is not None:
            out.append(('soc_png', g))
    return out
