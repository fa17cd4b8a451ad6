"""The fuel-saving mechanism of paper Section V, as functions: one home for each relation.

* the sweet spot of the engine: :func:`hev_cruise_planner.vehicle.model.best_efficiency_point` (the one function;
  nothing wraps it);
* the engine-on/engine-off cycle with the battery unused (Speed-PnG's mechanism): :class:`OnOffCycle`
  (semi-analytic, about a millisecond) and :func:`shoot_on_off_cycle` (Runge-Kutta shooting, the slow
  independent check of the same cycle);
* the charge-balanced two-level cycle at a fixed speed (SOC-PnG's mechanism, eqs. 28-33 with the real
  losses): :func:`two_level_soc_cycle`, its best pulse power :func:`best_two_level_soc_cycle`, and the highest
  pulse power the limits allow, :func:`soc_cycle_pulse_limit_w`;
* the planner's cheap check and upper bound: :func:`mechanism_fuel`, :func:`mechanism_beats_cs`;
* a lower bound no plan can beat: :func:`fuel_lower_bound_l_per_100km`.

The margins by which a pulse must exceed the constant-speed power are named here once, with their reason.
Used by the starts (:mod:`.guesses`), the planner, the analysis (:mod:`.analysis.mechanism`) and the
calibration script. Nothing here imports CasADi or ROS.
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq, fsolve, least_squares

from ..kinds import Mode
from . import model

if TYPE_CHECKING:                     # annotations only: params imports this module for its checks
    from .params import HEVParams

# A pulse at P barely above the constant-speed power P_CS needs an infinitely long pulse and the cycle
# degenerates into constant speed: a cycle exists (and is worth solving) only for P > PULSE_MARGIN * P_CS.
PULSE_MARGIN = 1.001
# Runge-Kutta shooting of the on/off cycle loses its accuracy as P approaches P_CS (the pulse fills almost
# the whole horizon and the residual becomes flat); it is only attempted above this margin.
SHOOTING_PULSE_MARGIN = 1.02
# Starts built from a pulse power (Rule B's on/off starts) keep this much room above P_CS, so that the start's
# own cycle has a glide of a few per cent of the horizon that IPOPT can move.
START_PULSE_MARGIN = 1.03

def on_off_rhs(p: HEVParams, pulse_power_w: float, t_pulse: float):
    def rhs(t, y):
        v = y[1]
        pe = min(pulse_power_w, max(model.engine_power_cap_w(p, v), 0.0)) if t < t_pulse else 0.0
        return [v, model.acceleration(p, v, pe, 0.0)]
    return rhs


def shoot_on_off_cycle(p: HEVParams, speed_mps: float, horizon_s: float, pulse_power_w: float, start=None):
    """Periodic engine-on/engine-off cycle with mean speed ``speed_mps`` (battery unused).

    Returns (v0, t_pulse) or None when the pulse power cannot sustain the mean speed. Independent of the
    LGL machinery (adaptive Runge-Kutta shooting), so it also serves as a check of the optimiser. ``start``:
    (v0, t_pulse) to start the shooting from (a start only: the answer is the shooting's own root); by default
    one from the power ratio.
    """
    cs_power, _ = model.constant_speed_fuel(p, speed_mps)
    if pulse_power_w <= cs_power * SHOOTING_PULSE_MARGIN:
        return None

    def simulate(v0, t_pulse):
        t_pulse = float(np.clip(t_pulse, 0.0, horizon_s))
        rhs = on_off_rhs(p, pulse_power_w, t_pulse)
        y = [0.0, v0]
        for a, b in ((0.0, t_pulse), (t_pulse, horizon_s)):
            if b > a:
                y = solve_ivp(rhs, (a, b), y, method='DOP853', rtol=1e-10, atol=1e-10).y[:, -1]
        return y

    def residual(z):
        v0, t_pulse = z
        s_f, v_f = simulate(v0, t_pulse)
        return [(v_f - v0) / speed_mps, s_f / (speed_mps * horizon_s) - 1.0]

    z0 = start if start is not None else \
        [speed_mps * (0.5 + 0.5 * cs_power / pulse_power_w), horizon_s * cs_power / pulse_power_w]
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
        self._pulse_rate = model.fuel_rate_l_per_s(p, np.full(_GL_X.size, self.power))   # l/s at every node

    def engine_power(self, v):
        """min(P, cap(v)), W, at a speed (a float, in plain arithmetic: Newton's Jacobian) or speeds."""
        if isinstance(v, float):
            return min(self.power, max(float(model.engine_power_cap_w(self.p, v)), 0.0))
        return np.minimum(self.power, np.maximum(model.engine_power_cap_w(self.p, v), 0.0))

    def pulse_integrals(self, v_low: float, v_high: float):
        """(time s, distance m, fuel l) of the pulse from v_low to v_high."""
        edges = [v_low, v_high]
        if v_low < self.v_kink < v_high:
            edges = [v_low, self.v_kink, v_high]
        t = s = fuel = 0.0
        m, eta = self.p.vehicle.mass, self.p.vehicle.cvt_efficiency
        va = self.v_accel_min
        for i, (a, b) in enumerate(zip(edges[:-1], edges[1:])):
            if i == 0 and 0 < va < a:
                # the net power vanishes at v_accel_min (a simple zero), so dt/dv has a pole just below
                # the start of the pulse: integrate in u = ln(v - v_accel_min), where the integrand is smooth
                ua, ub = np.log(a - va), np.log(b - va)
                e = np.exp(0.5 * (ub - ua) * _GL_X + 0.5 * (ua + ub))
                v = va + e
                w = 0.5 * (ub - ua) * _GL_W * e
            else:
                v = 0.5 * (b - a) * _GL_X + 0.5 * (a + b)
                w = 0.5 * (b - a) * _GL_W
            # above the cap's kink the engine gives the pulse power itself at every node: its fuel rate is
            # computed once (the same numbers as at each node, so the same result to the last bit)
            if a >= self.v_kink:
                pe, rate = self.power, self._pulse_rate
            else:
                pe = self.engine_power(v)
                rate = model.fuel_rate_l_per_s(self.p, pe)
            net = eta * pe - model.cruise_wheel_power(self.p, v)
            if net.min() <= 0:
                return np.inf, np.inf, np.inf
            dt = m * v / net
            t += np.dot(w, dt)
            s += np.dot(w, dt * v)
            fuel += np.dot(w, dt * rate)
        return t, s, fuel

    def _glide(self, v_high: float, v_low: float):
        """(time s, distance m) of the glide from v_high down to v_low (floats)."""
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
        if self.power <= PULSE_MARGIN * cs_power:
            return None
        distance = speed_mps * horizon_s

        va = self.v_accel_min

        def lows(z):      # v_low from the first unknown: v_accel_min + exp(z0) keeps it above the pole
            # (z0 capped at 50: beyond it v_low > 5e21 m/s fails the residual's check as an overflow to inf did,
            # without numpy's overflow warning)
            return va + np.exp(min(z[0], 50.0)) if va > 0 else z[0]

        last = []           # [v_low, v_high, pulse integrals] of the last residual

        def residual(z):
            v_low, v_high = lows(z), z[1]
            if not 0 < v_low < v_high:
                return [1e3, 1e3]
            last[:] = [v_low, v_high, self.pulse_integrals(v_low, v_high)]
            t_p, s_p, _ = last[2]
            t_g, s_g = self._glide(v_high, v_low)
            if not np.isfinite(t_p):
                return [1e3, 1e3]
            return [(t_p + t_g) / horizon_s - 1.0, (s_p + s_g) / distance - 1.0]

        # start: pulse fraction from the power ratio, glide deceleration at the target speed
        t_glide = horizon_s * (1.0 - cs_power / self.power)
        dv = t_glide * model.road_load_force(self.p, speed_mps) / self.p.vehicle.mass
        v_floor = max(0.3 * speed_mps, 1.05 * self.v_accel_min, self.p.vehicle.min_speed)
        low0 = max(speed_mps - 0.5 * dv, v_floor)
        z0 = [np.log(low0 - va) if va > 0 else low0, speed_mps + 0.5 * dv]
        z = self._newton(residual, lows, z0, horizon_s, distance)
        if z is None:       # Newton's method did not converge: SciPy's hybrid method from the same start
            z, info, ier, _ = fsolve(residual, z0, full_output=True, xtol=1e-13)
            if np.max(np.abs(info['fvec'])) > 1e-9:      # judged by the residual (ier may only say that
                return None                              # the last steps made little progress)
        v_low, v_high = float(lows(z)), float(z[1])
        if v_low < self.p.vehicle.min_speed or v_high > self.p.max_speed:
            return None
        # the last residual's integrals if they are of this point (they are after Newton's last step)
        t_p, s_p, fuel_p = last[2] if last and last[:2] == [v_low, v_high] else self.pulse_integrals(v_low, v_high)
        return v_low, v_high, float(t_p), float(model.l_per_100km(fuel_p, distance))

    def _newton(self, residual, lows, z0, horizon_s: float, distance: float, max_steps: int = 30):
        """Newton's method on the two cycle conditions with their exact Jacobian: the pulse integrals'
        derivatives in their end speeds are the integrands there, the glide's are closed-form. About six
        steps from the start of :meth:`solve` (SciPy's fsolve needs 16 evaluations); None if it fails."""
        m, eta, k, omega, c = self.p.vehicle.mass, self.p.vehicle.cvt_efficiency, self.k, self.omega, self.c
        z = np.array(z0, dtype=float)
        r = np.asarray(residual(z))
        for _ in range(max_steps):
            norm = max(abs(r[0]), abs(r[1]))
            if norm <= 1e-13:
                return z
            v_low, v_high = float(lows(z)), float(z[1])
            dlow_dz = (v_low - self.v_accel_min) if self.v_accel_min > 0 else 1.0
            dtdv_l, dtdv_h = (m * v / (eta * self.engine_power(v) - float(model.cruise_wheel_power(self.p, v)))
                              for v in (v_low, v_high))
            dth_l, dth_h = (1.0 / (k * (1.0 + (v / k) ** 2)) for v in (v_low, v_high))
            # d(time)/d(v_low, v_high) and d(distance)/d(v_low, v_high): pulse plus glide
            a11 = (-dtdv_l - dth_l / omega) * dlow_dz / horizon_s
            a12 = (dtdv_h + dth_h / omega) / horizon_s
            a21 = (-dtdv_l * v_low - m / c * (v_low / k) * dth_l) * dlow_dz / distance
            a22 = (dtdv_h * v_high + m / c * (v_high / k) * dth_h) / distance
            det = a11 * a22 - a12 * a21
            if not (math.isfinite(det) and det != 0.0):
                return None
            step = np.array([(a22 * r[0] - a12 * r[1]) / det, (a11 * r[1] - a21 * r[0]) / det])
            for _ in range(20):                  # halve the step until the residual is defined and smaller
                trial = z - step
                r_trial = np.asarray(residual(trial))
                if max(abs(r_trial[0]), abs(r_trial[1])) < norm:
                    break
                step = 0.5 * step
            else:
                return None
            z, r = trial, r_trial
        return z if max(abs(r[0]), abs(r[1])) <= 1e-13 else None

    def pulse_states(self, v_low: float, v_high: float, t):
        """(distance m, speed m/s) at times t in the pulse, by inverting t(v) on a fine speed grid."""
        grid = np.linspace(v_low, v_high, 801)
        pe = self.engine_power(grid)
        net = self.p.vehicle.cvt_efficiency * pe - model.cruise_wheel_power(self.p, grid)
        dtdv = self.p.vehicle.mass * grid / np.maximum(net, 1e-9)
        times = np.concatenate(([0.0], np.cumsum(0.5 * (dtdv[1:] + dtdv[:-1]) * np.diff(grid))))
        dist = np.concatenate(([0.0], np.cumsum(0.5 * (dtdv[1:] * grid[1:] + dtdv[:-1] * grid[:-1])
                                                 * np.diff(grid))))
        times *= times[-1] and self.pulse_integrals(v_low, v_high)[0] / times[-1]   # exact end time
        return np.interp(t, times, dist), np.interp(t, times, grid)


@lru_cache(maxsize=64)
def on_off_cycle(p: HEVParams, pulse_power_w: float) -> OnOffCycle:
    """The :class:`OnOffCycle` of a vehicle and pulse power, made once: it does not depend on the speed,
    and making it costs a root search (the lowest speed the pulse can accelerate from). Each
    :meth:`~OnOffCycle.solve` starts from the same start whatever was solved before, so that its result
    never depends on the order of the requests."""
    return OnOffCycle(p, pulse_power_w)


@lru_cache(maxsize=256)
def on_off_cycle_solution(p: HEVParams, pulse_power_w: float, speed_mps: float, horizon_s: float):
    """:meth:`OnOffCycle.solve`, memoised: one request asks for the same cycle in the cheap check and
    when it builds its start."""
    return on_off_cycle(p, float(pulse_power_w)).solve(speed_mps, horizon_s)


@lru_cache(maxsize=256)
def soc_cycle_pulse_limit_w(p: HEVParams, speed_mps: float) -> float:
    """Highest pulse power at a fixed speed: engine range, CVT ratio (i_C <= i_C,max), motor torque and
    power limits, battery power limit (the charge current the generator may push), W.

    Memoised (a fine grid of motor powers, about 45 us): a fixed-mode request needs it for the best cycle and
    again for that cycle's trajectory."""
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
    return TwoLevelCycles(p, speed_mps, limit_w)(pulse_power_w)


class TwoLevelCycles:
    """:func:`two_level_soc_cycle` at one speed for many pulse powers: what does not depend on the power
    (the wheel power, the glide's battery current, the limit) is computed once, the rest as there.
    ``wheel_w``: the wheel power the cycle supplies (default: the road load at that speed, the paper's cycle;
    the fixed-mode follower, :mod:`~hev_cruise_planner.traffic.fixed_follow`, gives its ACC's)."""

    def __init__(self, p: HEVParams, speed_mps: float, limit_w: float | None = None, wheel_w: float | None = None):
        self.p, self.speed = p, speed_mps
        self.wheel = model.cruise_wheel_power(p, speed_mps) if wheel_w is None else wheel_w
        self.limit = soc_cycle_pulse_limit_w(p, speed_mps) if limit_w is None else limit_w
        self.i_glide = model.battery_current_a(p, model.battery_power_w(p, speed_mps, self.wheel, False))

    def charge_balance(self, pulse_power_w: float):
        """(pulse fraction of the time, fuel l/s over the cycle, the pulse's battery power W) of the cycle whose
        pulse charges at ``pulse_power_w`` and whose glide drives on the motor, charge-balanced; no limit checked."""
        p, speed_mps = self.p, self.speed
        pb = model.battery_power_w(p, speed_mps, self.wheel - p.vehicle.cvt_efficiency * pulse_power_w, True)
        i_charge = model.battery_current_a(p, pb)
        fraction = self.i_glide / (self.i_glide - i_charge)
        return fraction, fraction * model.fuel_rate_l_per_s(p, pulse_power_w), pb

    def __call__(self, pulse_power_w: float):
        pm_charge = self.wheel - self.p.vehicle.cvt_efficiency * pulse_power_w
        if pm_charge >= 0 or pulse_power_w > self.limit * (1 + 1e-12):
            return np.inf, np.nan
        fraction, fuel_per_s, _ = self.charge_balance(pulse_power_w)
        return model.l_per_100km(fuel_per_s, self.speed), fraction


def minimize_bounded(f, lo: float, hi: float, xatol: float):
    """A minimum of a scalar function on [lo, hi] by Brent's method (golden-section steps, parabolic
    interpolation where it falls inside and shrinks the bracket); (x, f(x)), x within about ``xatol`` of a
    local minimum. SciPy's ``minimize_scalar(method='bounded')`` is the same method; on the hot path of a
    fixed-mode request it cost 250-300 us a call, of which its 14 evaluations are 30-45 us (this: 70 us)."""
    golden = 0.5 * (3.0 - math.sqrt(5.0))
    a, b = float(lo), float(hi)
    x = w = v = a + golden * (b - a)
    fx = fw = fv = f(x)
    d = e = 0.0
    while True:
        m = 0.5 * (a + b)
        tol1 = 1.5e-8 * abs(x) + xatol / 3.0
        tol2 = 2.0 * tol1
        if abs(x - m) <= tol2 - 0.5 * (b - a):
            return x, fx
        parabolic = False
        if abs(e) > tol1:                                   # a parabola through x, w, v
            r = (x - w) * (fx - fv)
            q = (x - v) * (fx - fw)
            num = (x - v) * q - (x - w) * r
            q = 2.0 * (q - r)
            if q > 0.0:
                num = -num
            q = abs(q)
            e_old, e = e, d
            if abs(num) < abs(0.5 * q * e_old) and q * (a - x) < num < q * (b - x):
                d = num / q
                parabolic = True
                if (x + d) - a < tol2 or b - (x + d) < tol2:
                    d = tol1 if x < m else -tol1
        if not parabolic:                                   # golden section into the larger part
            e = (b - x) if x < m else (a - x)
            d = golden * e
        u = x + (d if abs(d) >= tol1 else math.copysign(tol1, d))
        fu = f(u)
        if fu <= fx:
            if u < x:
                b = x
            else:
                a = x
            v, fv, w, fw, x, fx = w, fw, x, fx, u, fu
        else:
            if u < x:
                a = u
            else:
                b = u
            if fu <= fw or w == x:
                v, fv, w, fw = w, fw, u, fu
            elif fu <= fv or v == x or v == w:
                v, fv = u, fu


@lru_cache(maxsize=256)
def best_two_level_soc_cycle(p: HEVParams, speed_mps: float):
    """Pulse power minimising the two-level SOC-PnG cycle's fuel: (power W, l/100 km, pulse fraction).

    Memoised: one request asks for it in the cheap check, for its start and for its exact candidate.
    """
    cs_power, _ = model.constant_speed_fuel(p, speed_mps)
    limit = soc_cycle_pulse_limit_w(p, speed_mps)
    if limit <= cs_power * PULSE_MARGIN:
        return None
    cycles = TwoLevelCycles(p, speed_mps, limit)
    power, fuel = minimize_bounded(lambda x: cycles(x)[0], cs_power * PULSE_MARGIN, limit, xatol=1e-3)
    if cycles(limit)[0] < fuel:   # optimum on the limit
        power = limit
    fuel, fraction = cycles(power)
    return float(power), float(fuel), float(fraction)


def mechanism_fuel(p: HEVParams, mode: str, horizon_s: float, speed_mps: float) -> float | None:
    """Fuel (l/100 km) of the mechanism's own cycle (Section V), a feasible plan and so an upper bound on
    the optimum: free mode, the engine-on/off cycle at the sweet spot; fixed mode, the best two-level SOC
    cycle. inf if the cycle does not exist (the sweet spot cannot sustain the speed; no two-level cycle),
    None if it exists but its fast solution failed (the optimiser must decide)."""
    cs_power, _ = model.constant_speed_fuel(p, speed_mps)
    if Mode(mode) is Mode.FREE:
        sweet = model.best_efficiency_point(p)[0]
        if sweet <= PULSE_MARGIN * cs_power:
            return np.inf
        cycle = on_off_cycle_solution(p, sweet, float(speed_mps), float(horizon_s))
        return None if cycle is None else float(cycle[3])
    best = best_two_level_soc_cycle(p, speed_mps)
    return np.inf if best is None else float(best[1])


def mechanism_beats_cs(p: HEVParams, mode: str, horizon_s: float, speed_mps: float) -> bool:
    """The planner's cheap check: does the mechanism's own cycle (Section V) beat constant speed?

    True also when the cycle's fast solution fails, so that the optimiser decides.
    """
    fuel = mechanism_fuel(p, mode, horizon_s, speed_mps)
    return fuel is None or fuel < model.constant_speed_fuel(p, speed_mps)[1]


def fuel_lower_bound_l_per_100km(p: HEVParams, speed_mps: float) -> float:
    """Fuel per distance that no charge-balanced cycle with mean speed ``speed_mps`` can beat, l/100 km.

    Over a cycle that ends at its start speed and SOC, the engine supplies the road-load work and every
    loss. The road-load power F_r(v) v = c v^3 + d v is convex in v, so its time mean is at least
    F_r(v_mean) v_mean (Jensen); the wheels get at most eta_C of the engine power, and the engine converts
    fuel at most at its sweet-spot efficiency eta_S. Hence fuel >= F_r(v_mean) distance / (eta_C eta_S),
    which Speed-PnG approaches (2.046 against 2.054 l/100 km at 20 km/h). A plan below it is an artefact
    (a horizon too short for its SOC tolerance, a broken vehicle file), not a saving.
    """
    eta_s = model.best_efficiency_point(p)[1]
    work_per_m = model.road_load_force(p, speed_mps)
    return float(work_per_m * 1.0e5 / (p.vehicle.cvt_efficiency * eta_s * p.fuel.energy_per_litre))


def _hold_margin_w(p: HEVParams, speed_mps):
    """Engine power to spare when holding ``speed_mps`` with the engine alone: min(P_max, CVT cap) - P_CS."""
    cap = np.minimum(p.engine.power_max, model.engine_power_cap_w(p, speed_mps))
    return cap - model.constant_speed_fuel(p, speed_mps)[0]


def cruise_speed_range_mps(p: HEVParams) -> tuple[float, float]:
    """(lowest, highest) speed the engine can hold alone, m/s: within the CVT ratio limit i_C <= i_C,max,
    the engine's power and the motor's speed limit (eq. 9). ValueError if the vehicle holds no speed at all.

    Scanned on a grid from the minimum speed to the motor's limit, the ends refined by bisection; the set is
    an interval for any sensible vehicle (the CVT cap grows with speed, the road load faster at the top).
    """
    lo_limit, hi_limit = p.vehicle.min_speed, p.max_speed
    if not hi_limit > lo_limit:
        raise ValueError(f'the motor speed limit allows at most {hi_limit:.3g} m/s, not more than the minimum '
                         f'speed {lo_limit:.3g} m/s')
    grid = np.linspace(lo_limit, hi_limit, 801)
    with np.errstate(all='ignore'):
        margin = _hold_margin_w(p, grid)
    ok = np.flatnonzero(np.isfinite(margin) & (margin >= 0))
    if ok.size == 0:
        raise ValueError(f'the engine cannot hold any speed between {lo_limit:.3g} and {hi_limit:.3g} m/s '
                         '(too little engine power for the road load, or the CVT ratio limit caps it)')
    i, j = int(ok[0]), int(ok[-1])
    lo = grid[i] if i == 0 else brentq(lambda v: _hold_margin_w(p, v), grid[i - 1], grid[i], xtol=1e-9)
    hi = grid[j] if j == grid.size - 1 else brentq(lambda v: _hold_margin_w(p, v), grid[j], grid[j + 1],
                                                    xtol=1e-9)
    return float(lo), float(hi)
