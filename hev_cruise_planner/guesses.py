"""Initial guesses for the knotted NLP, built from the fuel-saving mechanism of paper Section V.

The cruising problem is non-convex: from a constant-speed start IPOPT stays at constant speed, and a
poor on/off start falls into a local minimum. The guesses here are feasible (or nearly so) trajectories of
the two pulse-and-glide strategies, so that each IPOPT run starts in the basin of the optimum it represents
(constant speed needs no start: the planner adds the exact CS plan itself):

* ``speed_pulse_and_glide``: engine at a pulse power (the sweet spot) then off, battery unused; v(0) and the
  pulse length such that v(0) = v(t_f) and s(t_f) = v_e t_f (Speed-PnG, Section IV-A), from the
  semi-analytic :class:`OnOffCycle` (or Runge-Kutta shooting where that fails).
* ``soc_pulse_and_glide``: constant speed, engine at the pulse power of the charge-balanced two-level
  cycle (eqs. 28-33 with the real losses), then off while the motor drives (SOC-PnG, Section IV-B).
"""

from __future__ import annotations

from functools import lru_cache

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


_GL_X, _GL_W = np.polynomial.legendre.leggauss(24)


class OnOffCycle:
    """Periodic engine-on / engine-off cycle with the battery unused, computed semi-analytically.

    Pulse from v_low to v_high with the engine at min(P, cap(v)) (cap: the CVT-ratio bound), then a glide
    with the engine off back to v_low. The glide has a closed form (dv/dt = -(c v^2 + d) / M); the pulse
    times, distances and fuel are integrals over speed, dt = M v dv / (eta_C P_e(v) - F_r(v) v), taken by
    Gauss-Legendre quadrature with a break at the cap's kink. ``solve`` finds (v_low, v_high) such that
    the cycle lasts ``horizon_s`` and covers ``speed_mps * horizon_s``. About a millisecond; the Runge-Kutta
    shooting of :func:`shoot_on_off_cycle` is the slow independent check of the same cycle.
    """

    def __init__(self, p: HEVParams, pulse_power_w: float):
        self.p = p
        self.power = float(pulse_power_w)
        veh = p.vehicle
        self.c = 0.5 * veh.drag_coefficient * veh.air_density * veh.frontal_area
        self.d = veh.mass * veh.gravity * veh.rolling_resistance
        self.k = np.sqrt(self.d / self.c)
        self.omega = np.sqrt(self.c * self.d) / veh.mass
        # speed above which the cap no longer limits the engine
        e = p.engine
        w_needed = e.speed_at_zero_power + (e.speed_at_max_power - e.speed_at_zero_power) * self.power / e.power_max
        self.v_kink = w_needed * veh.wheel_radius / (veh.cvt_ratio_max * veh.final_drive_ratio)
        # lowest speed from which the (capped) engine can accelerate the vehicle at all
        def net(v):
            return veh.cvt_efficiency * self.engine_power(v) - model.cruise_wheel_power(p, v)
        hi = max(self.v_kink, veh.min_speed)
        self.v_accel_min = float(brentq(net, 1e-3, hi)) if net(hi) > 0 and net(1e-3) < 0 else 0.0

    def engine_power(self, v):
        return np.minimum(self.power, np.maximum(model.engine_power_cap_w(self.p, v), 0.0))

    def _pulse_integrals(self, v_low: float, v_high: float):
        """(time s, distance m, fuel l) of the pulse from v_low to v_high."""
        edges = [v_low, v_high]
        if v_low < self.v_kink < v_high:
            edges = [v_low, self.v_kink, v_high]
        t = s = fuel = 0.0
        m = self.p.vehicle.mass
        va = self.v_accel_min
        for i, (a, b) in enumerate(zip(edges[:-1], edges[1:])):
            if i == 0 and 0 < va < a:
                # the net power vanishes at v_accel_min (a simple zero), so dt/dv has a pole just below
                # the start of the pulse: integrate in u = ln(v - v_accel_min), where the integrand is smooth
                ua, ub = np.log(a - va), np.log(b - va)
                u = 0.5 * (ub - ua) * _GL_X + 0.5 * (ua + ub)
                v = va + np.exp(u)
                w = 0.5 * (ub - ua) * _GL_W * np.exp(u)
            else:
                v = 0.5 * (b - a) * _GL_X + 0.5 * (a + b)
                w = 0.5 * (b - a) * _GL_W
            pe = self.engine_power(v)
            net = self.p.vehicle.cvt_efficiency * pe - model.cruise_wheel_power(self.p, v)
            if np.any(net <= 0):
                return np.inf, np.inf, np.inf
            dt = m * v / net
            t += np.dot(w, dt)
            s += np.dot(w, dt * v)
            fuel += np.dot(w, dt * model.fuel_rate_l_per_s(self.p, pe))
        return t, s, fuel

    def _glide(self, v_high: float, v_low: float):
        th_h, th_l = np.arctan(v_high / self.k), np.arctan(v_low / self.k)
        return (th_h - th_l) / self.omega, self.p.vehicle.mass / self.c * np.log(np.cos(th_l) / np.cos(th_h))

    def glide_speed(self, v_high: float, t):
        return self.k * np.tan(np.arctan(v_high / self.k) - self.omega * np.asarray(t))

    def glide_distance(self, v_high: float, t):
        th_h = np.arctan(v_high / self.k)
        return self.p.vehicle.mass / self.c * np.log(np.cos(th_h - self.omega * np.asarray(t)) / np.cos(th_h))

    def solve(self, speed_mps: float, horizon_s: float):
        """(v_low, v_high, t_pulse, fuel l/100 km) of the cycle, or None if this power cannot sustain it."""
        cs_power, _ = model.constant_speed_fuel(self.p, speed_mps)
        if self.power <= 1.001 * cs_power:
            return None
        distance = speed_mps * horizon_s

        va = self.v_accel_min

        def lows(z):      # v_low from the first unknown: v_accel_min + exp(z0) keeps it above the pole
            return va + np.exp(z[0]) if va > 0 else z[0]

        def residual(z):
            v_low, v_high = lows(z), z[1]
            if not 0 < v_low < v_high:
                return [1e3, 1e3]
            t_p, s_p, _ = self._pulse_integrals(v_low, v_high)
            t_g, s_g = self._glide(v_high, v_low)
            if not np.isfinite(t_p):
                return [1e3, 1e3]
            return [(t_p + t_g) / horizon_s - 1.0, (s_p + s_g) / distance - 1.0]

        from scipy.optimize import fsolve
        # start: pulse fraction from the power ratio, glide deceleration at the target speed
        t_glide = horizon_s * (1.0 - cs_power / self.power)
        dv = t_glide * model.road_load_force(self.p, speed_mps) / self.p.vehicle.mass
        v_floor = max(0.3 * speed_mps, 1.05 * self.v_accel_min, self.p.vehicle.min_speed)
        low0 = max(speed_mps - 0.5 * dv, v_floor)
        z0 = [np.log(low0 - va) if va > 0 else low0, speed_mps + 0.5 * dv]
        z, info, ier, _ = fsolve(residual, z0, full_output=True, xtol=1e-13)
        if np.max(np.abs(info['fvec'])) > 1e-9:      # judged by the residual (ier may only say that
            return None                              # the last steps made little progress)
        v_low, v_high = float(lows(z)), float(z[1])
        if v_low < self.p.vehicle.min_speed or v_high > self.p.max_speed:
            return None
        t_p, s_p, fuel_p = self._pulse_integrals(v_low, v_high)
        return v_low, v_high, float(t_p), float(model.l_per_100km(fuel_p, distance))

    def pulse_states(self, v_low: float, v_high: float, t):
        """(distance m, speed m/s) at times t in the pulse, by inverting t(v) on a fine speed grid."""
        grid = np.linspace(v_low, v_high, 801)
        pe = self.engine_power(grid)
        net = self.p.vehicle.cvt_efficiency * pe - model.cruise_wheel_power(self.p, grid)
        dtdv = self.p.vehicle.mass * grid / np.maximum(net, 1e-9)
        times = np.concatenate(([0.0], np.cumsum(0.5 * (dtdv[1:] + dtdv[:-1]) * np.diff(grid))))
        dist = np.concatenate(([0.0], np.cumsum(0.5 * (dtdv[1:] * grid[1:] + dtdv[:-1] * grid[:-1])
                                                 * np.diff(grid))))
        times *= times[-1] and self._pulse_integrals(v_low, v_high)[0] / times[-1]   # exact end time
        return np.interp(t, times, dist), np.interp(t, times, grid)


@lru_cache(maxsize=256)
def on_off_cycle_solution(p: HEVParams, pulse_power_w: float, speed_mps: float, horizon_s: float):
    """:meth:`OnOffCycle.solve`, memoised: one request asks for the same cycle in the cheap check and
    when it builds its start."""
    return OnOffCycle(p, pulse_power_w).solve(speed_mps, horizon_s)


def speed_pulse_and_glide(p: HEVParams, spec: ProblemSpec, speed_mps: float, soc0: float,
                          pulse_power_w: float | None = None) -> list[PhaseTrajectory] | None:
    """Speed-PnG start: engine at ``pulse_power_w`` (default: the sweet spot), then off in the last phase.

    With three phases the pulse is split where the CVT-ratio cap on engine power stops binding, so that
    each phase is smooth; with two, phase 1 is the whole pulse.
    """
    if spec.mode != 'free' or len(spec.phases) not in (2, 3):
        return None
    if pulse_power_w is None:
        pulse_power_w = model.best_efficiency_point(p)[0]
    cycle = OnOffCycle(p, pulse_power_w)
    solution = on_off_cycle_solution(p, float(pulse_power_w), float(speed_mps), float(spec.horizon_s))
    if solution is not None:
        v_low, v_high, t_pulse, _ = solution
        t_cap = cycle._pulse_integrals(v_low, cycle.v_kink)[0] if v_low < cycle.v_kink < v_high else None
        s_pulse_end = cycle._pulse_integrals(v_low, v_high)[1]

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
        rhs = _on_off_rhs(p, pulse_power_w, t_pulse)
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


def two_level_soc_cycle(p: HEVParams, speed_mps: float, pulse_power_w: float, limit_w: float | None = None):
    """Charge-balanced two-level SOC-PnG cycle at a fixed speed (eqs. 28-31 with the real losses).

    Engine at ``pulse_power_w`` while the generator charges, then off while the motor drives.
    Returns (l/100 km, pulse fraction of the time), or (inf, nan) when the pulse power is not above the
    road load or breaks a limit of :func:`soc_cycle_pulse_limit_w`. (The SOC bounds depend on the horizon
    and are not checked here.)
    """
    wheel = model.cruise_wheel_power(p, speed_mps)
    pm_charge = wheel - p.vehicle.cvt_efficiency * pulse_power_w
    if limit_w is None:
        limit_w = soc_cycle_pulse_limit_w(p, speed_mps)
    if pm_charge >= 0 or pulse_power_w > limit_w * (1 + 1e-12):
        return np.inf, np.nan
    i_charge = model.battery_current_a(p, model.battery_power_w(p, speed_mps, pm_charge, True))
    i_glide = model.battery_current_a(p, model.battery_power_w(p, speed_mps, wheel, False))
    fraction = i_glide / (i_glide - i_charge)
    fuel_per_s = fraction * model.fuel_rate_l_per_s(p, pulse_power_w)
    return model.l_per_100km(fuel_per_s, speed_mps), fraction


@lru_cache(maxsize=256)
def best_two_level_soc_cycle(p: HEVParams, speed_mps: float):
    """Pulse power minimising the two-level SOC-PnG cycle's fuel: (power W, l/100 km, pulse fraction).

    Memoised: one request asks for it in the cheap check, for its start and for its exact candidate.
    """
    cs_power, _ = model.constant_speed_fuel(p, speed_mps)
    limit = soc_cycle_pulse_limit_w(p, speed_mps)
    if limit <= cs_power * 1.001:
        return None
    res = minimize_scalar(lambda x: two_level_soc_cycle(p, speed_mps, x, limit)[0],
                          bounds=(cs_power * 1.001, limit), method='bounded', options={'xatol': 1e-3})
    power = float(res.x)
    if two_level_soc_cycle(p, speed_mps, limit, limit)[0] < res.fun:   # optimum on the limit
        power = limit
    fuel, fraction = two_level_soc_cycle(p, speed_mps, power, limit)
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


def mechanism_fuel(p: HEVParams, spec: ProblemSpec, speed_mps: float) -> float | None:
    """Fuel (l/100 km) of the mechanism's own cycle (Section V), a feasible plan and so an upper bound on
    the optimum: free mode, the engine-on/off cycle at the sweet spot; fixed mode, the best two-level SOC
    cycle. inf if the cycle does not exist (the sweet spot cannot sustain the speed; no two-level cycle),
    None if it exists but its fast solution failed (the optimiser must decide)."""
    cs_power, _ = model.constant_speed_fuel(p, speed_mps)
    if spec.mode == 'free':
        sweet = model.best_efficiency_point(p)[0]
        if sweet <= 1.001 * cs_power:
            return np.inf
        cycle = on_off_cycle_solution(p, sweet, float(speed_mps), float(spec.horizon_s))
        return None if cycle is None else float(cycle[3])
    best = best_two_level_soc_cycle(p, speed_mps)
    return np.inf if best is None else float(best[1])


def mechanism_beats_cs(p: HEVParams, spec: ProblemSpec, speed_mps: float) -> bool:
    """The planner's cheap check: does the mechanism's own cycle (Section V) beat constant speed?

    True also when the cycle's fast solution fails, so that the optimiser decides.
    """
    fuel = mechanism_fuel(p, spec, speed_mps)
    return fuel is None or fuel < model.constant_speed_fuel(p, speed_mps)[1]


def all_guesses(p: HEVParams, spec: ProblemSpec, speed_mps: float, soc0: float):
    """The mechanism-based starts for a pulse/glide problem, as (name, trajectory) pairs.

    Free mode: Speed-PnG with the engine at the sweet spot. Fixed mode: the best two-level SOC-PnG cycle.
    Each start is offered only if its own cycle already beats constant speed: this is the planner's cheap
    check (Section V: above the break-even speed the mechanism's cycle cannot beat CS, and neither did the
    optimiser in the dense and random-restart checks of test/test_global.py). Constant speed needs no
    start: the planner adds the exact CS plan itself.
    """
    out = []
    if not mechanism_beats_cs(p, spec, speed_mps):
        return out
    if spec.mode == 'free':
        g = speed_pulse_and_glide(p, spec, speed_mps, soc0, model.best_efficiency_point(p)[0])
        if g is not None:
            out.append(('speed_png', g))
    elif len(spec.phases) >= 2:
        best = best_two_level_soc_cycle(p, speed_mps)
        g = soc_pulse_and_glide(p, spec, speed_mps, soc0, best[0])
        if g is not None:
            out.append(('soc_png', g))
    return out
