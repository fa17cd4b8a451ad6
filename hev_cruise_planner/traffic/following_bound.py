"""The fuel-optimal follower with perfect preview: a lower bound on the corrected fuel of any follower of this plant.

What it bounds: the least corrected fuel (l/100 km over the ego's own distance, the SOC difference as fuel, as
:class:`~.following.FollowingResult` counts them) that any follower of the plant can reach behind a given lead
while keeping the gap in the band ``[d0 + h_min v, d0 + h_max v]`` (:class:`~.safety.GapBand`), from the harness's
start (:func:`~.following.follow`'s defaults: the lead's first speed, the gap ``d0 + h_mid v0``). Computed
globally, by dynamic programming over the lead's whole trace.

**Relaxations** (each only enlarges the set of drives or lowers their cost, so the bound stays below every real
follower's fuel, up to the discretisation error measured below):

- the SOC limits along the drive are not kept, and the SOC is not a state: its difference is priced exactly as the
  harness prices it (:mod:`.bound_split`: the SOC rate depends on the battery power alone, so the corrected fuel is
  the integral of ``fuel rate + k I(P_b)``, ``k`` at the drive's mean speed; the DP takes ``k`` at the lead's mean
  speed: a follower's own mean speed differs by its end gap over the duration, which moves ``k`` by under 0.1 %).
  Only the SOC at the end is kept (``soc_end``): within its limits (``limits``, the bound on the harness's measure)
  or back at the start (``sustaining``), by Lagrangian duality (:func:`dual_bound`: the DP at a price ``f k`` plus
  ``(1 - f) k Q_b``, ``Q_b`` the window's end of the charge drawn, bounds every drive whose end is in the window).
  Without it (``free``) the bound is worthless: the harness's price of charge is above what an engine that already
  runs pays for one more coulomb, and the DP charges far beyond the battery (148 % of it behind HWFET);
- no cost for an engine start (the plant charges none: :meth:`~hev_cruise_planner.sim.plant.VehiclePlant.step`
  burns ``fuel_rate(P_e) dt`` and nothing else), and commands may alternate as fast as the plant takes them: the
  cost at a speed is the convex envelope of the pointwise split over the wheel power (:mod:`.bound_split`);
- below 2 m/s the harness's stop-and-go law is not imposed (the car may do anything the physics allows: the
  motor's torque, no engine below its CVT cap), and the car at rest costs nothing (the motor's losses at zero
  speed are not charged);
- no safety filter, no prediction (the whole trace is known), and the band is kept at the DP's step boundaries
  only (every ``dt``, not every 0.1 s); below 2 m/s only ``gap >= d0``.

What it keeps: the plant's physics (:mod:`~hev_cruise_planner.vehicle.model`: road load, eq. 4, the fuel rate,
the engine's power cap from the CVT ratio, the motor's torque and power limits, the battery's power limit, the
battery power of either sign and its current, the friction brake as negative power beyond the motor's) and
braking no harder than the safety filter's ``b_ego`` (8 m/s^2, a car's full braking; the optimum brakes far less).

**The DP.** Time steps of ``dt`` over the lead's trace; state (ego distance ``s``, speed ``v``), the speed on a grid
of step ``dv`` (0 to the lead's top speed + SPEED_MARGIN_MPS), the control the next grid speed (constant
acceleration over the step). Then ``s`` moves by ``dt (v + v') / 2``, a multiple of ``dt dv / 2``: the distance
lives on a lattice of that step and **nothing is interpolated**; the gap ``X_k - s`` (``X_k`` the lead's rear
bumper, exact from :class:`~.lead.LeadVehicle`) is exact at every node. The stage cost is the envelope's cost rate
along the step's linear speed by Simpson's rule (nodes at ``v``, the mean, ``v'``) or the midpoint rule
(``quadrature``; both land on the half-grid of speeds, whose envelope rows are computed once). Forward DP from the
start: the least cost to arrive at every state; the end may be anywhere in the band, and since the distance of an
end state is known, the bound is the least of ``cost / distance`` over the end states, exactly (no bound on the
distance is needed). Vectorised NumPy over (speed, distance) with the distance lattice skewed so that every
control is a slice. The distance and gap steps are ``dt dv / 2`` (0.125 m at the defaults).

**Discretisation error** (:func:`refinement_ladder`): the bound is computed on a ladder of grids (``dv``, ``dt``,
the quadrature) and the figure reported is the finest run's, with the spread over the ladder as its error.
**Playback** (:class:`BoundPlayback`): the optimum replayed on the real plant under :func:`~.following.follow`
(through the safety filter), to check the DP's model against the plant. Pure Python with NumPy, no ROS.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..vehicle import model
from ..vehicle.params import HEVParams
from .bound_split import charge_price_l_per_coulomb, envelope_row, standstill_max_accel_mps2
from .cycles import SpeedTrace
from .lead import LeadVehicle
from .safety import DEFAULT_MAX_DECEL_MPS2, GapBand
from .stop_and_go import STOP_AND_GO_SPEED_MPS

DEFAULT_SPEED_STEP_MPS = 0.25
DEFAULT_BOUND_STEP_S = 1.0
SPEED_MARGIN_MPS = 3.0           # the speed grid's top above the lead's top speed
QUADRATURES = ('simpson', 'midpoint')
SOC_END_CONDITIONS = ('limits', 'sustaining', 'free')


@dataclass(frozen=True)
class BoundGrid:
    """The DP's discretisation: speed step (m/s), time step (s), the stage cost's quadrature."""

    speed_step_mps: float = DEFAULT_SPEED_STEP_MPS
    step_s: float = DEFAULT_BOUND_STEP_S
    quadrature: str = 'simpson'
    max_decel_mps2: float = DEFAULT_MAX_DECEL_MPS2

    def __post_init__(self):
        dv, dt = self.speed_step_mps, self.step_s
        if not (isinstance(dv, (int, float)) and math.isfinite(dv) and 0.01 <= dv <= 2.0):
            raise ValueError(f'speed step must be within [0.01, 2] m/s, got {dv!r}')
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and 0.05 <= dt <= 5.0):
            raise ValueError(f'time step must be within [0.05, 5] s, got {dt!r}')
        if self.quadrature not in QUADRATURES:
            raise ValueError(f'quadrature must be one of {QUADRATURES}, got {self.quadrature!r}')

    def label(self) -> str:
        return f'dv {self.speed_step_mps:g} m/s, dt {self.step_s:g} s, {self.quadrature}'


@dataclass
class BoundResult:
    """The bound behind one lead on one grid (SI units unless the name says otherwise)."""

    lead: str
    grid: BoundGrid
    duration_s: float
    bound_l_per_100km: float          # least corrected fuel / own distance over the end states
    fuel_l: float                     # the optimum's corrected fuel (the SOC difference as fuel), l
    distance_m: float
    end_gap_m: float
    price_l_per_coulomb: float
    price_speed_mps: float
    wall_time_s: float
    states: int                       # (speed, distance) nodes visited over the drive
    trajectory: dict = field(repr=False, default_factory=dict)
    price_factor: float = 1.0         # the DP's charge price over the harness's (the end condition's multiplier)
    soc_end: str = 'limits'
    soc_change: float = 0.0           # the optimum's SOC at the end less at the start
    fuel_burnt_l: float = 0.0

    @property
    def optimum_l_per_100km(self) -> float:
        """The optimum's own corrected fuel (the harness's measure, its SOC difference at the harness's price)."""
        return model.l_per_100km(self.fuel_l, self.distance_m)

    def to_dict(self, include_trajectory: bool = False) -> dict:
        d = {'lead': self.lead, 'grid': {'speed_step_mps': self.grid.speed_step_mps, 'step_s': self.grid.step_s,
                                         'quadrature': self.grid.quadrature},
             'duration_s': self.duration_s, 'bound_l_per_100km': self.bound_l_per_100km, 'fuel_l': self.fuel_l,
             'distance_m': self.distance_m, 'end_gap_m': self.end_gap_m,
             'price_l_per_coulomb': self.price_l_per_coulomb, 'price_speed_mps': self.price_speed_mps,
             'max_speed_mps': float(np.max(self.trajectory['speed_mps'])) if self.trajectory else None,
             'max_decel_mps2': self.max_decel_mps2, 'wall_time_s': self.wall_time_s, 'states': self.states,
             'price_factor': self.price_factor, 'soc_end': self.soc_end, 'soc_change': self.soc_change,
             'optimum_l_per_100km': self.optimum_l_per_100km}
        if include_trajectory:
            d['trajectory'] = {k: np.asarray(v).tolist() for k, v in self.trajectory.items()}
        return d

    @property
    def max_decel_mps2(self) -> float | None:
        if not self.trajectory:
            return None
        return float(-np.min(np.diff(self.trajectory['speed_mps'])) / self.grid.step_s)


def stage_costs(p: HEVParams, speeds: np.ndarray, grid: BoundGrid, price: float, up: int, down: int):
    """(cost l, fuel l, charge drawn C) of a step from speed i to i + d, ``d`` in ``[-down, up]``, as arrays
    ``[i, d + down]``; the cost inf where the plant cannot, or the next speed is off the grid."""
    dv, dt = grid.speed_step_mps, grid.step_s
    n = speeds.size
    d = np.arange(-down, up + 1)
    i = np.arange(n)[:, None] + 0 * d[None, :]
    j = i + d[None, :]
    a = np.broadcast_to(d * dv / dt, i.shape)
    if grid.quadrature == 'simpson':
        nodes, weights = (2 * i, i + j, 2 * j), (1 / 6, 4 / 6, 1 / 6)
    else:
        nodes, weights = (i + j,), (1.0,)
    veh = p.vehicle
    total, fuel, charge = np.zeros(i.shape), np.zeros(i.shape), np.zeros(i.shape)
    a0 = standstill_max_accel_mps2(p)
    on_grid = (j >= 0) & (j < n)
    for half, weight in zip(nodes, weights):
        u = half * (0.5 * dv)
        wheel = (np.asarray(model.road_load_force(p, u)) + veh.mass * a) * u
        rate, f_rate, current = np.full(i.shape, np.inf), np.zeros(i.shape), np.zeros(i.shape)
        for h in np.unique(half[on_grid]):
            m = (half == h) & on_grid
            if h == 0:
                rate[m] = np.where(a[m] <= a0, 0.0, np.inf)
            else:
                row = envelope_row(p, float(h * 0.5 * dv), price)
                rate[m] = row.cost(wheel[m])
                f_rate[m], current[m] = row.parts(wheel[m])
        total += weight * rate
        fuel += weight * f_rate
        charge += weight * current
    bad = ~on_grid | ~np.isfinite(total)
    total[bad], fuel[bad], charge[bad] = np.inf, 0.0, 0.0
    return total * dt, fuel * dt, charge * dt


def _band_limits(speeds: np.ndarray, band: GapBand, top_gap: float):
    moving = speeds >= STOP_AND_GO_SPEED_MPS
    lo = np.where(moving, band.min_gap_m(speeds), band.standstill_gap_m)
    hi = np.where(moving, band.max_gap_m(speeds), top_gap)
    return lo, hi


def solve_bound(p: HEVParams, trace: SpeedTrace, *, duration_s: float | None = None,
                initial_gap_m: float | None = None, band: GapBand | None = None, grid: BoundGrid | None = None,
                price_speed_mps: float | None = None, price_factor: float = 1.0, soc_end: str = 'limits',
                soc0: float = 0.5) -> BoundResult:
    """The bound of the module docstring behind ``trace`` (its time 0 the drive's start) for ``duration_s``
    (default: the trace's) at one multiplier of the SOC's end condition (``price_factor``: the DP prices charge at
    ``price_factor x k``; :func:`dual_bound` takes the best); ``price_speed_mps`` the mean speed whose price ``k``
    is the harness's (default: the lead's). ValueError on bad arguments or where no drive keeps the band."""
    wall = time.perf_counter()
    band = band or GapBand()
    grid = grid or BoundGrid()
    dv, dt = grid.speed_step_mps, grid.step_s
    duration = float(trace.duration_s if duration_s is None else duration_s)
    if not (math.isfinite(duration) and dt <= duration <= 7200.0):
        raise ValueError(f'duration must be within [{dt:g}, 7200] s, got {duration_s!r}')
    n_steps = int(round(duration / dt))
    t0 = float(trace.t_s[0])
    v0 = float(np.interp(t0, trace.t_s, trace.speed_mps))
    g0 = band.initial_gap_m(v0, initial_gap_m)
    v_top = min(float(np.max(trace.speed_mps)) + SPEED_MARGIN_MPS, p.max_speed)
    nv = int(math.floor(v_top / dv)) + 1
    speeds = np.arange(nv) * dv
    i0 = int(round(v0 / dv))
    lead = LeadVehicle(trace, position_m=g0)
    x = np.array([lead.position_m(t0 + k * dt) for k in range(n_steps + 1)])
    lead_distance = x[-1] - x[0]
    v_price = lead_distance / (n_steps * dt) if price_speed_mps is None else float(price_speed_mps)
    true_price = charge_price_l_per_coulomb(p, max(v_price, STOP_AND_GO_SPEED_MPS))
    price = float(price_factor) * true_price
    if soc_end not in SOC_END_CONDITIONS or not (math.isfinite(price) and price >= 0.0):
        raise ValueError(f'soc_end must be one of {SOC_END_CONDITIONS} and price_factor >= 0, got {soc_end!r}, '
                         f'{price_factor!r}')
    qcap = p.battery.charge_capacity
    window = {'limits': ((soc0 - p.battery.soc_max) * qcap, (soc0 - p.battery.soc_min) * qcap),
              'sustaining': (0.0, 0.0), 'free': (0.0, 0.0)}[soc_end]
    # weak duality: for a drive whose charge drawn Q is within the window, F + k Q >= F + k' Q + (k - k') Q_b
    dual_term = (true_price - price) * (window[0] if price <= true_price else window[1])
    if soc_end == 'free' and price != true_price:
        raise ValueError("soc_end 'free' (the SOC's end not kept) needs price_factor 1")
    up = int(math.ceil(standstill_max_accel_mps2(p) * dt / dv))
    down = int(math.floor(grid.max_decel_mps2 * dt / dv))
    cost, step_fuel, step_charge = stage_costs(p, speeds, grid, price, up, down)
    ds = 0.5 * dt * dv
    top_gap = max(g0, band.max_gap_m(v_top)) + 2 * ds
    nq = int(math.ceil(top_gap / ds)) + 1
    cw = nq + nv + 1
    big_m = np.floor(x / ds).astype(np.int64)
    phi = x - big_m * ds
    gap_lo, gap_hi = _band_limits(speeds, band, top_gap)
    q0 = int(big_m[0])
    if not (0 <= q0 < nq):
        raise ValueError(f'initial gap {g0:g} m is beyond the grid')
    acc = np.full((nv, cw), np.inf)
    acc[i0, q0 - i0 + nv] = 0.0
    boxes, visited = [], 1
    for k in range(n_steps):
        dmk = int(big_m[k + 1] - big_m[k])
        sigma = nv - dmk
        finite = np.isfinite(acc)
        rows = np.flatnonzero(finite.any(axis=1))
        if rows.size == 0:
            raise ValueError(f'no drive keeps the gap band behind this lead beyond {k * dt:g} s')
        cols = np.flatnonzero(finite[rows[0]:rows[-1] + 1].any(axis=0))
        ra, rb, ca, cb = int(rows[0]), int(rows[-1]), int(cols[0]), int(cols[-1])
        jlo, jhi = max(0, ra - down), min(nv, rb + up + 1)
        clo, chi = max(0, ca - sigma), min(cw, cb + 1 - sigma)
        best = np.full((jhi - jlo, chi - clo), np.inf)
        arg = np.zeros(best.shape, dtype=np.int16)
        for di in range(up + down + 1):
            dj = di - down
            j0, j1 = max(jlo, ra + dj), min(jhi, rb + 1 + dj)
            if j0 >= j1:
                continue
            cand = acc[j0 - dj:j1 - dj, clo + sigma:chi + sigma] + cost[j0 - dj:j1 - dj, di][:, None]
            view = best[j0 - jlo:j1 - jlo]
            better = cand < view
            view[better] = cand[better]
            arg[j0 - jlo:j1 - jlo][better] = di
        jr = np.arange(jlo, jhi)
        qlo = np.maximum(np.ceil((gap_lo[jr] - phi[k + 1]) / ds - 1e-9), 0).astype(np.int64)
        qhi = np.minimum(np.floor((gap_hi[jr] - phi[k + 1]) / ds + 1e-9), nq - 1).astype(np.int64)
        q = np.arange(clo, chi)[None, :] - jr[:, None]
        best[(q < qlo[:, None]) | (q > qhi[:, None])] = np.inf
        acc = np.full((nv, cw), np.inf)
        for r, j in enumerate(jr):                      # back to source coordinates: column q - j + nv
            a, b = max(clo, int(qlo[r]) + j), min(chi, int(qhi[r]) + j + 1)
            if a < b:
                acc[j, a - 2 * j + nv:b - 2 * j + nv] = best[r, a - clo:b - clo]
        visited += int(np.count_nonzero(np.isfinite(best)))
        boxes.append((jlo, clo, arg, dmk))
    end = np.argwhere(np.isfinite(acc))
    if end.size == 0:
        raise ValueError('no drive keeps the gap band behind this lead to the end')
    j_end, r_end = end[:, 0], end[:, 1]
    q_end = r_end + j_end - nv
    distance = (big_m[-1] - q_end) * ds
    ratio = (acc[j_end, r_end] + dual_term) / distance
    pick = int(np.argmin(ratio))
    jv, q = int(j_end[pick]), int(q_end[pick])
    path_v, path_q = [jv], [q]
    for k in range(n_steps - 1, -1, -1):
        jlo, clo, arg, dmk = boxes[k]
        c = q + jv
        di = int(arg[jv - jlo, c - clo])
        iv = jv - (di - down)
        q = c - dmk + iv
        jv = iv
        path_v.append(jv)
        path_q.append(q)
    iv_path, q_path = np.array(path_v[::-1]), np.array(path_q[::-1])
    t = t0 + np.arange(n_steps + 1) * dt
    s = (big_m - q_path) * ds
    traj = {'t_s': t, 'speed_mps': iv_path * dv, 'distance_m': s, 'gap_m': phi + q_path * ds,
            'lead_speed_mps': np.array([lead.speed_mps(tk) for tk in t]),
            'step_cost_l': cost[iv_path[:-1], np.diff(iv_path) + down],
            'step_fuel_l': step_fuel[iv_path[:-1], np.diff(iv_path) + down],
            'step_charge_c': step_charge[iv_path[:-1], np.diff(iv_path) + down]}
    fuel_burnt, drawn = float(np.sum(traj['step_fuel_l'])), float(np.sum(traj['step_charge_c']))
    return BoundResult(lead=trace.name, grid=grid, duration_s=n_steps * dt,
                       bound_l_per_100km=model.l_per_100km(float(acc[j_end[pick], r_end[pick]]) + dual_term,
                                                           float(distance[pick])),
                       fuel_l=fuel_burnt + true_price * drawn, distance_m=float(distance[pick]),
                       end_gap_m=float(traj['gap_m'][-1]), price_l_per_coulomb=price, price_speed_mps=v_price,
                       wall_time_s=time.perf_counter() - wall, states=visited, trajectory=traj,
                       price_factor=float(price_factor), soc_end=soc_end, soc_change=-drawn / qcap,
                       fuel_burnt_l=fuel_burnt)


# --- playback on the real plant --------------------------------------------------------------------------------

PLAYBACK_SPEED_GAIN_PER_S = 1.0        # the tracking law's gains: critically damped at 0.5 rad/s
PLAYBACK_DISTANCE_GAIN_PER_S2 = 0.25
PLAYBACK_SPEED_ROUNDING_MPS = 0.05     # the envelope rows of the playback: at the speed rounded to this


class BoundPlayback:
    """A following controller (:mod:`.following`) that drives the bound's optimum on the plant: the plan's
    acceleration plus a tracking law on its speed and distance (``a = a_plan + k_v (v_plan - v) + k_s (s_plan -
    s)``), as a wheel power at the step's mean speed, realised on the envelope (:mod:`.bound_split`): the two
    pointwise splits at the ends of its chord, alternated step by step so that the share of each follows the
    chord (a first-order sigma-delta). Every command still passes the harness's safety filter."""

    name = 'bound_playback'

    def __init__(self, p: HEVParams, result: BoundResult):
        tj = result.trajectory
        self.params = p
        self.t, self.v, self.s = (np.asarray(tj[k], dtype=float) for k in ('t_s', 'speed_mps', 'distance_m'))
        self.step_s = result.grid.step_s
        self.price = result.price_l_per_coulomb
        self.target_speed_mps = float(min(p.max_speed, np.max(self.v) + SPEED_MARGIN_MPS))
        self._share = 0.0

    def __call__(self, measurement, lead, grade_percent: float, dt_s: float) -> tuple[float, float]:
        p, h = self.params, self.step_s
        tau_all = measurement.t_s - self.t[0]
        k = min(max(int(math.floor(tau_all / h + 1e-9)), 0), self.t.size - 2)
        tau = tau_all - k * h
        a_plan = (self.v[k + 1] - self.v[k]) / h
        v_plan = self.v[k] + a_plan * tau
        s_plan = self.s[k] + self.v[k] * tau + 0.5 * a_plan * tau * tau
        v = measurement.speed_mps
        a = (a_plan + PLAYBACK_SPEED_GAIN_PER_S * (v_plan - v)
             + PLAYBACK_DISTANCE_GAIN_PER_S2 * (s_plan - measurement.distance_m))
        vm = max(v + 0.5 * a * dt_s, 0.5 * v)
        wheel = (float(model.road_load_force(p, vm)) + p.vehicle.mass * a) * vm
        speed = max(round(v / PLAYBACK_SPEED_ROUNDING_MPS) * PLAYBACK_SPEED_ROUNDING_MPS, PLAYBACK_SPEED_ROUNDING_MPS)
        row = envelope_row(p, speed, self.price)
        left, right, share = row.chord(wheel)
        self._share += share
        if self._share >= 0.5:
            self._share -= 1.0
            return row.command(right, wheel)
        return row.command(left, wheel)


def engine_starts(engine_power_w) -> int:
    """Off-to-on switches of the engine over a drive's steps (its first step counts if on)."""
    on = np.asarray(engine_power_w, dtype=float) > 0.0
    return int(on[0]) + int(np.sum(on[1:] & ~on[:-1])) if on.size else 0


def playback(p: HEVParams, result: BoundResult, trace: SpeedTrace, *, initial_gap_m: float | None = None,
             band: GapBand | None = None):
    """The optimum replayed on the plant under :func:`~.following.follow` (:class:`BoundPlayback`), as a
    :class:`~.following.FollowingResult`."""
    from .following import follow
    return follow(p, BoundPlayback(p, result), LeadVehicle(trace), duration_s=result.duration_s,
                  initial_gap_m=initial_gap_m, band=band)


DUAL_ITERATIONS = 12                   # golden-section steps on the price factor (to 0.5 % of its range)
DUAL_FACTOR_RANGE = (0.0, 2.0)


def dual_bound(p: HEVParams, trace: SpeedTrace, *, soc_end: str = 'limits', factor: float | None = None,
               iterations: int = DUAL_ITERATIONS, factor_range: tuple[float, float] = DUAL_FACTOR_RANGE,
               **kwargs) -> tuple[BoundResult, list[tuple[float, float]]]:
    """The bound with the SOC's end condition kept by Lagrangian duality: every price factor gives a valid bound
    (:func:`solve_bound`), the best is the largest; the bound is concave in the factor, searched by golden section
    over ``factor_range`` (or, with ``factor``, that one only). Returns (the best result, [(factor, bound)])."""
    if factor is not None:
        r = solve_bound(p, trace, price_factor=factor, soc_end=soc_end, **kwargs)
        return r, [(float(factor), r.bound_l_per_100km)]
    seen: dict[float, BoundResult] = {}

    def value(f: float) -> float:
        if f not in seen:
            seen[f] = solve_bound(p, trace, price_factor=f, soc_end=soc_end, **kwargs)
        return seen[f].bound_l_per_100km
    a, b = (float(x) for x in factor_range)
    x1, x2 = b - 0.618033988749895 * (b - a), a + 0.618033988749895 * (b - a)
    for _ in range(iterations):
        if value(x1) >= value(x2):
            b, x2 = x2, x1
            x1 = b - 0.618033988749895 * (b - a)
        else:
            a, x1 = x1, x2
            x2 = a + 0.618033988749895 * (b - a)
    best = max(seen.values(), key=lambda r: r.bound_l_per_100km)
    return best, sorted((f, r.bound_l_per_100km) for f, r in seen.items())


# the ladder of grids: the first searched over the whole factor range, the others near its best factor
LADDER = (BoundGrid(0.5, 1.0), BoundGrid(0.25, 1.0), BoundGrid(0.25, 1.0, 'midpoint'), BoundGrid(0.25, 0.5))
LADDER_FACTOR_HALF_WIDTH = 0.04
LADDER_ITERATIONS = 6


def refinement_ladder(p: HEVParams, trace: SpeedTrace, *, grids=LADDER, soc_end: str = 'limits',
                      **kwargs) -> dict:
    """The bound on each grid of ``grids`` (module docstring): {'bound_l_per_100km': the last (finest) grid's,
    'spread_l_per_100km': max - min over the grids, 'runs': [result dicts]}."""
    runs, factor = [], None
    for k, grid in enumerate(grids):
        if k == 0:
            r, _ = dual_bound(p, trace, grid=grid, soc_end=soc_end, **kwargs)
            factor = r.price_factor
        else:
            lo, hi = max(0.0, factor - LADDER_FACTOR_HALF_WIDTH), factor + LADDER_FACTOR_HALF_WIDTH
            r, _ = dual_bound(p, trace, grid=grid, soc_end=soc_end, factor_range=(lo, hi),
                              iterations=LADDER_ITERATIONS, **kwargs)
        runs.append(r)
    bounds = [r.bound_l_per_100km for r in runs]
    return {'bound_l_per_100km': bounds[-1], 'spread_l_per_100km': max(bounds) - min(bounds), 'runs': runs}


def priced_l_per_100km(fuel_l: float, soc_change: float, distance_m: float, price_l_per_c: float,
                       charge_capacity_c: float) -> float:
    """Fuel burnt with the SOC difference at a given price of charge, l/100 km: what the DP minimised at its
    price factor, for comparing a playback with the DP's optimum on the same terms."""
    return model.l_per_100km(fuel_l - price_l_per_c * soc_change * charge_capacity_c, distance_m)


def playback_agreement(p: HEVParams, result: BoundResult, replay) -> dict:
    """The playback (a :class:`~.following.FollowingResult`) against the DP's optimum, both priced at the DP's
    price of charge: {'dp_l_per_100km', 'playback_l_per_100km', 'difference_percent'} and the playback's own
    corrected fuel, SOC and safety overrides."""
    q = p.battery.charge_capacity
    dp = priced_l_per_100km(result.fuel_burnt_l, result.soc_change, result.distance_m, result.price_l_per_coulomb, q)
    pb = priced_l_per_100km(replay.fuel_l, replay.soc_final - replay.soc_initial, replay.distance_m,
                            result.price_l_per_coulomb, q)
    return {'dp_l_per_100km': dp, 'playback_l_per_100km': pb, 'difference_percent': 100.0 * (pb / dp - 1.0),
            'playback_corrected_l_per_100km': replay.corrected_fuel_l_per_100km, 'playback_soc_final': replay.soc_final,
            'dp_soc_change': result.soc_change, 'safety_override_fraction': replay.safety_override_fraction,
            'collisions': replay.collisions, 'min_gap_m': replay.min_gap_m,
            'engine_starts': engine_starts(replay.traces['engine_power_w'])}
