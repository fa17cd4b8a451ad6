"""The power split of the following bound (:mod:`.following_bound`): the least fuel rate at a speed and a wheel
power, with the battery's charge priced as the harness prices it, and its convex envelope in the wheel power.

**The price of charge.** :class:`~.following.FollowingResult`'s corrected fuel is the fuel burnt plus
:func:`~hev_cruise_planner.vehicle.equivalence.soc_fuel_equivalent_l` of the SOC difference at the drive's mean
speed ``distance / duration``: linear in the SOC difference. The SOC rate is ``-I(P_b) / Q`` with the current
``I(P_b)`` of :func:`~hev_cruise_planner.vehicle.model.battery_current_a` (constant V_oc and R: it depends on the
battery power alone), so the corrected fuel of a drive is exactly ``integral of (fuel rate + k I(P_b)) dt`` with
``k`` = :func:`charge_price_l_per_coulomb` at its mean speed (litres per coulomb drawn; a credit where it charges).

**The pointwise split** (:func:`split_costs`) at speed ``v`` and wheel power ``W`` (eq. 4: ``W = eta_C P_e + P_m +
P_brake``): ``min over P_e in {0} U [P_min, cap(v)]`` of ``fuel_rate(P_e) + k I(P_b(v, P_m))``, ``P_m = max(W - eta_C
P_e, P_m,min(v))`` within ``P_m <= P_m,max(v)`` (the friction brake takes what the motor does not: more motor power
only costs charge), ``cap(v)`` the engine's limit with the CVT-ratio cap (:func:`~hev_cruise_planner.sim.plant.
engine_power_limit_w`), the motor's range that of the machine and the battery's power limit
(:func:`~hev_cruise_planner.sim.plant.motor_power_limits_w` at an SOC inside its limits: the SOC limits are not
kept). By a grid of SPLIT_ENGINE_POINTS engine powers and a golden-section refinement in the best cell.

**The convex envelope in W** (:class:`EnvelopeRow`). The plant takes a new command every 0.1 s and charges nothing
for an engine start, so a follower may alternate two commands of the same speed as fast as it likes (pulse and
glide of a period of a few steps: the speed moves by about ``Delta W dt / (M v)``, 0.1 m/s); the mean of the two
costs is then reached at the mean wheel power (Filippov's relaxation). A bound on every follower must allow it: at
each speed the cost rate is the lower convex envelope of the pointwise split over W (a monotone-chain hull of
ENVELOPE_POWER_POINTS points from the motor's largest regeneration to the largest wheel power; below it the brake:
the same cost). :meth:`EnvelopeRow.command` realises a point of the envelope as the two pointwise splits at the
ends of its chord, for the playback. Vectorised NumPy; pure Python, no ROS.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from ..sim.plant import engine_power_limit_w, motor_power_limits_w
from ..vehicle import model
from ..vehicle.equivalence import soc_fuel_equivalent_l
from ..vehicle.params import HEVParams
from .stop_and_go import max_traction_force_n

SPLIT_ENGINE_POINTS = 161            # engine powers of the split's grid, before its refinement
SPLIT_REFINE_STEPS = 24              # golden-section steps in the best cell (to < 1e-4 of it)
ENVELOPE_POWER_POINTS = 321          # wheel powers of an envelope row
GOLDEN = 0.618033988749895


def charge_price_l_per_coulomb(p: HEVParams, mean_speed_mps: float) -> float:
    """Litres of fuel the harness counts for one coulomb drawn from the battery, at a drive's mean speed."""
    return soc_fuel_equivalent_l(p, 1.0, 0.0, mean_speed_mps) / p.battery.charge_capacity


def _soc_middle(p: HEVParams) -> float:
    return 0.5 * (p.battery.soc_min + p.battery.soc_max)


def split_costs(p: HEVParams, speed_mps: float, wheel_w, price_l_per_c: float,
                engine_points: int = SPLIT_ENGINE_POINTS, refine_steps: int = SPLIT_REFINE_STEPS):
    """The pointwise split at one speed (> 0) for an array of wheel powers: (cost l/s, engine W, motor W), the
    cost inf (the powers nan) where no split delivers W. See the module docstring."""
    v = float(speed_mps)
    w = np.atleast_1d(np.asarray(wheel_w, dtype=float))
    eta = p.vehicle.cvt_efficiency
    lo, hi = motor_power_limits_w(p, v, _soc_middle(p))
    cap = float(engine_power_limit_w(p, v))
    pe_min = p.engine.power_min

    def cost(pe):                                    # pe broadcast against w[:, None]
        pm_raw = w[:, None] - eta * pe
        pm = np.maximum(pm_raw, lo)
        with np.errstate(invalid='ignore'):
            current = model.battery_current_a(p, model.battery_power_any_sign(p, v, pm))
            c = model.fuel_rate_l_per_s(p, pe) + price_l_per_c * current
        return np.where((pm_raw <= hi) & np.isfinite(c), c, np.inf), pm

    off, pm_off = cost(np.zeros((1, 1)))
    best, best_pe = off[:, 0], np.zeros_like(w)
    if cap > max(pe_min, 0.0):
        grid = np.linspace(max(pe_min, 0.0), cap, engine_points)[None, :]
        c, _ = cost(grid)
        k = np.argmin(c, axis=1)
        a = grid[0, np.maximum(k - 1, 0)]
        b = grid[0, np.minimum(k + 1, engine_points - 1)]
        for _ in range(refine_steps):              # golden section in the best cell, every W at once
            x1, x2 = b - GOLDEN * (b - a), a + GOLDEN * (b - a)
            f1, f2 = cost(x1[:, None])[0][:, 0], cost(x2[:, None])[0][:, 0]
            left = f1 <= f2
            b, a = np.where(left, x2, b), np.where(left, a, x1)
        # the refined point, and the kinks a grid misses: the engine alone (P_m = 0, where the motor's losses
        # change branch) and the motor at its charging limit
        lo_pe = max(pe_min, 0.0)
        kinks = np.clip(np.column_stack([w / eta, (w - lo) / eta]), lo_pe, cap)
        cand = np.column_stack([grid[0, k], 0.5 * (a + b), kinks])
        cc = np.column_stack([c[np.arange(w.size), k]] + [cost(cand[:, i:i + 1])[0][:, 0] for i in range(1, 4)])
        j = np.argmin(cc, axis=1)
        on, pe_on = cc[np.arange(w.size), j], cand[np.arange(w.size), j]
        better = on < best
        best, best_pe = np.where(better, on, best), np.where(better, pe_on, best_pe)
    pm = np.maximum(w - eta * best_pe, lo)
    feasible = np.isfinite(best)
    return best, np.where(feasible, best_pe, np.nan), np.where(feasible, pm, np.nan)


def max_wheel_power_w(p: HEVParams, speed_mps: float) -> float:
    """The largest wheel power at this speed: the engine at its cap through the CVT plus the motor's largest, W."""
    v = float(speed_mps)
    _, hi = motor_power_limits_w(p, v, _soc_middle(p))
    return p.vehicle.cvt_efficiency * float(engine_power_limit_w(p, v)) + hi


def lower_hull(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Indices of the lower convex hull of the points (x increasing), left to right (Andrew's monotone chain)."""
    hull: list[int] = []
    for k in range(x.size):
        while len(hull) >= 2:
            i, j = hull[-2], hull[-1]
            if (y[j] - y[i]) * (x[k] - x[i]) >= (y[k] - y[i]) * (x[j] - x[i]):
                hull.pop()                     # j lies on or above the chord i-k
            else:
                break
        hull.append(k)
    return np.asarray(hull, dtype=int)


class EnvelopeRow:
    """The split and its convex envelope over W at one speed (module docstring). ``speed_mps`` 0: the car at rest,
    whose wheel power is 0 and costs nothing (no fuel; the motor's losses at zero speed are not charged: a
    relaxation), any force up to the motor's allowed."""

    def __init__(self, p: HEVParams, speed_mps: float, price_l_per_c: float,
                 power_points: int = ENVELOPE_POWER_POINTS):
        self.speed_mps = v = float(speed_mps)
        self.params = p
        if v <= 0.0:
            self.w_lo = self.w_hi = 0.0
            self.hull_w, self.hull_cost = np.zeros(1), np.zeros(1)
            self.engine_w = self.motor_w = self.hull_fuel = self.hull_current = np.zeros(1)
            return
        lo, _ = motor_power_limits_w(p, v, _soc_middle(p))
        self.w_lo, self.w_hi = float(lo), max_wheel_power_w(p, v)
        w = np.linspace(self.w_lo, self.w_hi, power_points)
        c, pe, pm = split_costs(p, v, w, price_l_per_c)
        ok = np.isfinite(c)
        w, c, pe, pm = w[ok], c[ok], pe[ok], pm[ok]
        keep = lower_hull(w, c)
        first = int(np.argmin(c[keep]))            # below the cheapest point the brake holds its cost
        keep = keep[first:]
        self.hull_w, self.hull_cost = w[keep], c[keep]
        self.engine_w, self.motor_w = pe[keep], pm[keep]
        self.hull_fuel = np.asarray(model.fuel_rate_l_per_s(p, self.engine_w), dtype=float)
        self.hull_current = np.asarray(model.battery_current_a(p, model.battery_power_any_sign(p, v, self.motor_w)),
                                       dtype=float)

    def cost(self, wheel_w) -> np.ndarray:
        """The envelope's cost rate (l/s) at wheel powers W: inf above the largest, the brake's below the cheapest."""
        w = np.asarray(wheel_w, dtype=float)
        if self.speed_mps <= 0.0:
            return np.zeros_like(w)
        c = np.interp(w, self.hull_w, self.hull_cost)
        return np.where(w <= self.hull_w[-1] + 1e-9 * max(1.0, abs(self.hull_w[-1])), c, np.inf)

    def parts(self, wheel_w) -> tuple[np.ndarray, np.ndarray]:
        """The envelope's cost split into its fuel rate (l/s) and battery current (A) at wheel powers W (the chord's
        mix of its ends' splits; nan above the largest)."""
        w = np.asarray(wheel_w, dtype=float)
        if self.speed_mps <= 0.0:
            return np.zeros_like(w), np.zeros_like(w)
        over = w > self.hull_w[-1] + 1e-9 * max(1.0, abs(self.hull_w[-1]))
        fuel = np.interp(w, self.hull_w, self.hull_fuel)
        current = np.interp(w, self.hull_w, self.hull_current)
        return np.where(over, np.nan, fuel), np.where(over, np.nan, current)

    def chord(self, wheel_w: float) -> tuple[int, int, float]:
        """(left vertex, right vertex, the right one's share of the time) of the envelope at W."""
        w = float(wheel_w)
        hw = self.hull_w
        if w <= hw[0] or hw.size == 1:
            return 0, 0, 0.0
        if w >= hw[-1]:
            return hw.size - 1, hw.size - 1, 0.0
        j = int(np.searchsorted(hw, w, side='right'))
        i = j - 1
        return i, j, (w - hw[i]) / (hw[j] - hw[i])

    def command(self, vertex: int, wheel_w: float) -> tuple[float, float]:
        """(engine W, motor W) of one vertex's split; at the left end (the brake), W itself on the motor."""
        if vertex == 0 and wheel_w < self.hull_w[0]:
            return float(self.engine_w[0]), float(self.motor_w[0]) + (wheel_w - float(self.hull_w[0]))
        return float(self.engine_w[vertex]), float(self.motor_w[vertex])


def standstill_max_accel_mps2(p: HEVParams) -> float:
    """The largest acceleration from rest: the motor's torque as a force, less the rolling resistance, m/s^2."""
    return (max_traction_force_n(p) - float(model.road_load_force(p, 0.0))) / p.vehicle.mass


@lru_cache(maxsize=4096)
def envelope_row(p: HEVParams, speed_mps: float, price_l_per_c: float) -> EnvelopeRow:
    """:class:`EnvelopeRow`, memoised (the DP's half-grid speeds, the playback's rounded speeds)."""
    return EnvelopeRow(p, speed_mps, price_l_per_c)

