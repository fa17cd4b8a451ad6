"""Initial guesses for the knotted NLP, built from the fuel-saving mechanism of paper Section V.

The cruising problem is non-convex: from a constant-speed start IPOPT stays at constant speed, and a
poor on/off start falls into a local minimum. The guesses here are feasible (or nearly so) trajectories of
the three candidate strategies, so that each IPOPT run starts in the basin of the optimum it represents:

* ``constant_speed``: engine only at the road-load power (CS).
* ``speed_pulse_and_glide``: engine at a pulse power (the sweet spot) then off, battery unused; v(0) and the
  pulse length found by shooting so that v(0) = v(t_f) and s(t_f) = v_e t_f (Speed-PnG, Section IV-A).
* ``soc_pulse_and_glide``: constant speed, engine at the pulse power of the charge-balanced two-level
  cycle (eqs. 28-33 with the real losses), then off while the motor drives (SOC-PnG, Section IV-B).
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq, least_squares, minimize_scalar

from . import model
from .lgl import lgl_nodes
from .params import HEVParams
from .transcription import PhaseTrajectory, ProblemSpec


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


def constant_speed(p: HEVParams, spec: ProblemSpec, speed_mps: float, soc0: float) -> list[PhaseTrajectory]:
    engine_power, _ = model.constant_speed_fuel(p, speed_mps)
    out = []
    for t in _phase_times(spec, _fractions_for(spec, 0.5)):
        n = t.size
        out.append(PhaseTrajectory(t, speed_mps * t, np.full(n, speed_mps), np.full(n, soc0),
                                   np.full(n, engine_power), np.zeros(n)))
    return out


def _on_off_rhs(p: HEVParams, pulse_power_w: float, t_pulse: float):
    def rhs(t, y):
        v = y[1]
        pe = min(pulse_power_w, max(model.engine_power_cap_w(p, v), 0.0)) if t < t_pulse else 0.0
        return [v, model.acceleration(p, v, pe, 0.0)]
    return rhs


def shoot_on_off_cycle(p: HEVParams, speed_mps: float, horizon_s: float, pulse_power_w: float):
    """Periodic engine-on/engine-off cycle with mean speed ``speed_mps`` (battery unused).

    Returns (v0, t_pulse) or None when the pulse power cannot sustain the mean speed. Independent of the
    LGL machinery (adaptive Runge-Kutta shooting), so it also serves as a check of the optimiser.
    """
    cs_power, _ = model.constant_speed_fuel(p, speed_mps)
    if pulse_power_w <= cs_power * 1.02:
        return None

    def simulate(v0, t_pulse):
        t_pulse = float(np.clip(t_pulse, 0.0, horizon_s))
        rhs = _on_off_rhs(p, pulse_power_w, t_pulse)
        y = [0.0, v0]
        for a, b in ((0.0, t_pulse), (t_pulse, horizon_s)):
            if b > a:
                y = solve_ivp(rhs, (a, b), y, method='DOP853', rtol=1e-10, atol=1e-10).y[:, -1]
        return y

    def residual(z):
        v0, t_pulse = z
        s_f, v_f = simulate(v0, t_pulse)
        return [(v_f - v0) / speed_mps, s_f / (speed_mps * horizon_s) - 1.0]

    z0 = [speed_mps * (0.5 + 0.5 * cs_power / pulse_power_w), horizon_s * cs_power / pulse_power_w]
    try:
        sol = least_squares(residual, z0, bounds=([p.vehicle.min_speed, 0.0], [p.max_speed, horizon_s]),
                            xtol=1e-15, ftol=1e-15, gtol=1e-15)
    except ValueError:
        return None
    if np.max(np.abs(sol.fun)) > 1e-7 or not 0 < sol.x[1] < horizon_s:
        return None
    return float(sol.x[0]), float(sol.x[1])


def speed_pulse_and_glide(p: HEVParams, spec: ProblemSpec, speed_mps: float, soc0: float,
                          pulse_power_w: float | None = None) -> list[PhaseTrajectory] | None:
    """Speed-PnG start: engine at ``pulse_power_w`` (default: the sweet spot), then off in the last phase.

    With three phases the pulse is split where the CVT-ratio cap on engine power stops binding
    (``capped_pulse_time``), so that each phase is smooth; with two, phase 1 is the whole pulse.
    """
    if spec.mode != 'free' or len(spec.phases) not in (2, 3):
        return None
    if pulse_power_w is None:
        pulse_power_w = model.best_efficiency_point(p)[0]
    cycle = shoot_on_off_cycle(p, speed_mps, spec.horizon_s, pulse_power_w)
    if cycle is None:
        return None
    v0, t_pulse = cycle
    rhs = _on_off_rhs(p, pulse_power_w, t_pulse)
    dense = solve_ivp(rhs, (0.0, t_pulse), [0.0, v0], method='DOP853', rtol=1e-10, atol=1e-10,
                      dense_output=True)
    knots = [t_pulse]
    if len(spec.phases) == 3:
        t_cap = capped_pulse_time(p, dense.sol, t_pulse, pulse_power_w)
        knots = [t_cap if t_cap is not None else 0.5 * t_pulse, t_pulse]
    fractions = [b / spec.horizon_s - a / spec.horizon_s for a, b in zip([0.0] + knots, knots + [spec.horizon_s])]
    for ph, frac in zip(spec.phases, fractions):
        if ph.duration_fraction is not None and abs(ph.duration_fraction - frac) > 1e-9:
            return None  # a phase of fixed length does not fit this cycle
    times = _phase_times(spec, fractions)
    out, y = [], [0.0, v0]
    for q, t in enumerate(times):
        sol = solve_ivp(rhs, (t[0], t[-1]), y, method='DOP853', rtol=1e-10, atol=1e-10, dense_output=True)
        states = sol.sol(t)
        y = sol.y[:, -1]
        pe = (np.minimum(pulse_power_w, np.maximum(model.engine_power_cap_w(p, states[1]), 0.0))
              if q < len(times) - 1 else np.zeros(t.size))
        out.append(PhaseTrajectory(t, states[0], states[1], np.full(t.size, soc0), pe, np.zeros(t.size)))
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


def soc_cycle_pulse_limit_w(p: HEVParams, speed_mps: float) -> float:
    """Highest pulse power at a fixed speed: engine range, CVT ratio (i_C <= i_C,max), motor torque and
    power limits, battery power limit (the charge current the generator may push), W."""
    wheel = model.cruise_wheel_power(p, speed_mps)
    w = model.motor_speed_radps(p, speed_mps)
    motor_room = min(model.motor_power_limit_w(p, speed_mps), p.motor.power_max)
    limit = min(p.engine.power_max, max(model.engine_power_cap_w(p, speed_mps), 0.0),
                (wheel + motor_room) / p.vehicle.cvt_efficiency)
    # battery: |P_b| = |P_m| eta_m <= limit; solve on a fine grid (eta_m varies slowly with torque)
    pm = np.linspace(0.0, motor_room, 2001)
    pb = pm * model.motor_efficiency(p, w, pm / w)
    pm_max = pm[pb <= model.battery_power_limit_w(p)].max()
    return float(min(limit, (wheel + pm_max) / p.vehicle.cvt_efficiency))


def two_level_soc_cycle(p: HEVParams, speed_mps: float, pulse_power_w: float):
    """Charge-balanced two-level SOC-PnG cycle at a fixed speed (eqs. 28-31 with the real losses).

    Engine at ``pulse_power_w`` while the generator charges, then off while the motor drives.
    Returns (l/100 km, pulse fraction of the time), or (inf, nan) when the pulse power is not above the
    road load or breaks a limit of :func:`soc_cycle_pulse_limit_w`. (The SOC bounds depend on the horizon
    and are not checked here.)
    """
    wheel = model.cruise_wheel_power(p, speed_mps)
    pm_charge = wheel - p.vehicle.cvt_efficiency * pulse_power_w
    if pm_charge >= 0 or pulse_power_w > soc_cycle_pulse_limit_w(p, speed_mps) * (1 + 1e-12):
        return np.inf, np.nan
    i_charge = model.battery_current_a(p, model.battery_power_w(p, speed_mps, pm_charge, True))
    i_glide = model.battery_current_a(p, model.battery_power_w(p, speed_mps, wheel, False))
    fraction = i_glide / (i_glide - i_charge)
    fuel_per_s = fraction * model.fuel_rate_l_per_s(p, pulse_power_w)
    return model.l_per_100km(fuel_per_s, speed_mps), fraction


def best_two_level_soc_cycle(p: HEVParams, speed_mps: float):
    """Pulse power minimising the two-level SOC-PnG cycle's fuel: (power W, l/100 km, pulse fraction)."""
    cs_power, _ = model.constant_speed_fuel(p, speed_mps)
    limit = soc_cycle_pulse_limit_w(p, speed_mps)
    if limit <= cs_power * 1.001:
        return None
    res = minimize_scalar(lambda x: two_level_soc_cycle(p, speed_mps, x)[0],
                          bounds=(cs_power * 1.001, limit), method='bounded', options={'xatol': 1e-3})
    power = float(res.x)
    if two_level_soc_cycle(p, speed_mps, limit)[0] < res.fun:   # optimum on the limit
        power = limit
    fuel, fraction = two_level_soc_cycle(p, speed_mps, power)
    return power, float(fuel), float(fraction)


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

    Free mode: Speed-PnG with the engine at the sweet spot (or, above the break-even speed, just above
    the constant-speed power, so a start exists at every target). Fixed mode: the best two-level SOC-PnG
    cycle. Constant speed needs no start: the planner adds the exact CS plan itself.
    """
    out = []
    if spec.mode == 'free':
        cs_power, _ = model.constant_speed_fuel(p, speed_mps)
        pulse = max(model.best_efficiency_point(p)[0], 1.05 * cs_power)
        g = speed_pulse_and_glide(p, spec, speed_mps, soc0, min(pulse, p.engine.power_max))
        if g is not None:
            out.append(('speed_png', g))
    elif len(spec.phases) >= 2:
        g = soc_pulse_and_glide(p, spec, speed_mps, soc0)
        if g is not None:
            out.append(('soc_png', g))
    return out
