"""A solved cruise plan (:class:`Plan`), what both planners return, and the strategy it follows (:func:`classify`).

A plan holds the LGL trajectories of its phases (SI units, times from the plan's start), the figures derived
from them (fuel, saving against constant speed, swings, the pulse's engine power), its setpoints on a uniform
grid (:meth:`Plan.resample`) and its JSON contract (:meth:`Plan.to_dict`). Pure Python, no ROS.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..kinds import Strategy
from ..ocp.forward_sim import ForwardSimResult
from ..ocp.lgl import lagrange_basis, lgl_nodes, lgl_weights
from ..ocp.problem import PhaseTrajectory
from ..vehicle import model
from ..vehicle.params import HEVParams

ENGINE_ON_THRESHOLD_W = 10.0          # P_e above this counts as "engine on" (off is ~1e-6 W after IPOPT)
MOTOR_OFF_THRESHOLD_W = 1.0           # resampled |P_m| below this is published as 0 (unused: ~1e-4 W)
SPEED_PNG_MIN_SWING_PERCENT = 0.5     # classification thresholds (see Plan.strategy)
SOC_PNG_MIN_SWING_PERCENT = 0.05


@dataclass
class Plan:
    """A solved cruise plan. SI units unless the name says otherwise; times from the plan's start."""

    mode: str
    target_speed_mps: float
    soc0: float
    horizon_s: float
    fuel_l_per_100km: float
    cs_fuel_l_per_100km: float
    cs_engine_power_w: float
    knot_times_s: list[float]
    converged: bool                  # the winner met IPOPT's full tolerance, or is exact (CS, two-level)
    solve_time_s: float
    phases: list[PhaseTrajectory]
    charging_modes: list[bool]
    start: str                       # name of the initial guess the winner came from
    iterations: int
    candidates: dict = field(default_factory=dict)   # start name -> l/100 km (None if not converged)
    forward_sim: ForwardSimResult | None = None
    rejected: dict = field(default_factory=dict)     # start name -> why its cheaper point was not used
    params: HEVParams | None = field(default=None, repr=False)    # the vehicle: limits, engine speed line

    # --- derived figures -------------------------------------------------------------------------------

    @property
    def strategy(self) -> Strategy:
        """Strategy.SPEED_PNG, SOC_PNG or CS, from the plan's swings (see :func:`classify`)."""
        return classify(self.speed_swing_percent, self.soc_swing_percent)

    @property
    def fuel_saving_percent(self) -> float:
        """eta_F = (J_CS - J) / J_CS x 100, eq. (26)."""
        return (self.cs_fuel_l_per_100km - self.fuel_l_per_100km) / self.cs_fuel_l_per_100km * 100.0

    def _concat(self, name: str) -> np.ndarray:
        return np.concatenate([getattr(ph, name) for ph in self.phases])

    @property
    def speed_swing_percent(self) -> float:
        """(v_max - v_min) / (2 v_mean) x 100, at the collocation points."""
        v = self._concat('speed_mps')
        return float((v.max() - v.min()) / (2.0 * self.target_speed_mps) * 100.0)

    @property
    def soc_swing_percent(self) -> float:
        """(SOC_max - SOC_min) x 100, percentage points."""
        soc = self._concat('soc')
        return float((soc.max() - soc.min()) * 100.0)

    @property
    def pulse_engine_power_kw(self) -> float:
        """Mean engine power while the engine is on (time-weighted by LGL quadrature), kW."""
        on_time = on_energy = 0.0
        for ph in self.phases:
            w = lgl_weights(ph.t_s.size) * (ph.t_s[-1] - ph.t_s[0]) / 2.0
            on = ph.engine_power_w > ENGINE_ON_THRESHOLD_W
            on_time += float(np.sum(w[on]))
            on_energy += float(np.sum(w[on] * ph.engine_power_w[on]))
        return on_energy / on_time / 1e3 if on_time > 0 else 0.0

    def trajectory(self) -> dict:
        """Plan values at the collocation points (knot points appear once per adjacent phase)."""
        return {'t_s': self._concat('t_s'), 'distance_m': self._concat('distance_m'),
                'speed_mps': self._concat('speed_mps'), 'soc': self._concat('soc'),
                'engine_power_w': self._concat('engine_power_w'),
                'motor_power_w': self._concat('motor_power_w')}

    def resample(self, period_s: float) -> dict:
        """The plan on a uniform time grid t_k = k * period_s, 0 <= t_k <= horizon.

        Each phase is Lagrange-interpolated through its LGL values (eq. 18); at a knot the later phase is
        used. Engine power is clipped to its physical range [0, P_max] (interpolation can dip a few mW
        below zero next to an engine-off node) and the SOC to its limits. Besides ``t_s``, ``speed_mps``,
        ``soc``, ``engine_power_w`` (at the crankshaft, before the CVT) and ``motor_power_w`` (mechanical, as
        delivered to the wheels, eq. 4), it gives ``engine_speed_radps`` (on the best-BSFC line) and
        ``cvt_ratio`` (i_C of eq. 5), both 0 where the engine is off (P_e <= ENGINE_ON_THRESHOLD_W).
        """
        if not (math.isfinite(period_s) and period_s > 0):
            raise ValueError('period_s must be a positive number of seconds')
        n = int(math.floor(self.horizon_s / period_s + 1e-9)) + 1
        t = np.arange(n) * period_s
        # phase q holds the samples from its start (the later phase at a knot) to the next one's: a slice
        bounds = np.fromiter((ph.t_s[0] for ph in self.phases[1:]), float, len(self.phases) - 1)
        edges = np.concatenate(([0], np.searchsorted(t, bounds, side='left'), [n]))
        tau = np.zeros(n)
        for q, ph in enumerate(self.phases):
            a, b = edges[q], edges[q + 1]
            dur = ph.t_s[-1] - ph.t_s[0]
            if b > a and dur > 0:
                tau[a:b] = np.clip(2.0 * (t[a:b] - ph.t_s[0]) / dur - 1.0, -1.0, 1.0)
        sizes = {ph.t_s.size for ph in self.phases}
        basis = lagrange_basis(lgl_nodes(sizes.pop()), tau) if len(sizes) == 1 else None   # one set of nodes
        values = np.empty((n, 4))      # speed, SOC, engine power, motor power
        for q, ph in enumerate(self.phases):
            a, b = edges[q], edges[q + 1]
            if b > a:
                rows = basis[a:b] if basis is not None else lagrange_basis(lgl_nodes(ph.t_s.size), tau[a:b])
                values[a:b] = rows @ np.column_stack([ph.speed_mps, ph.soc, ph.engine_power_w, ph.motor_power_w])
        out = {k: np.ascontiguousarray(values[:, j])
               for j, k in enumerate(('speed_mps', 'soc', 'engine_power_w', 'motor_power_w'))}
        out['engine_power_w'] = np.clip(out['engine_power_w'], 0.0, self.params.engine.power_max)
        out['soc'] = np.clip(out['soc'], self.params.battery.soc_min, self.params.battery.soc_max)
        # IPOPT leaves an unused motor at a few mW of either sign: a setpoint that means "off" says 0
        out['motor_power_w'] = np.where(np.abs(out['motor_power_w']) < MOTOR_OFF_THRESHOLD_W, 0.0,
                                        out['motor_power_w'])
        on = out['engine_power_w'] > ENGINE_ON_THRESHOLD_W
        out['engine_speed_radps'] = np.where(
            on, model.engine_speed_radps(self.params, out['engine_power_w']), 0.0)
        out['cvt_ratio'] = np.where(
            on, model.cvt_ratio(self.params, out['speed_mps'], out['engine_power_w']), 0.0)
        out['t_s'] = t
        return out

    def to_dict(self, include_trajectory: bool = True) -> dict:
        """The stable JSON contract (see README, "JSON output")."""
        d = {
            'mode': self.mode,
            'strategy': self.strategy,
            'target_speed_mps': self.target_speed_mps,
            'target_speed_kmh': self.target_speed_mps * 3.6,
            'soc0': self.soc0,
            'horizon_s': self.horizon_s,
            'fuel_l_per_100km': self.fuel_l_per_100km,
            'cs_fuel_l_per_100km': self.cs_fuel_l_per_100km,
            'fuel_saving_percent': self.fuel_saving_percent,
            'pulse_engine_power_kw': self.pulse_engine_power_kw,
            'cs_engine_power_kw': self.cs_engine_power_w / 1e3,
            'speed_swing_percent': self.speed_swing_percent,
            'soc_swing_percent': self.soc_swing_percent,
            'knot_times_s': [float(t) for t in self.knot_times_s],
            'converged': self.converged,
            'solve_time_s': self.solve_time_s,
            'iterations': self.iterations,
            'start': self.start,
            'forward_sim': self.forward_sim.to_dict() if self.forward_sim else None,
        }
        if include_trajectory:
            d['trajectory'] = {k: v.tolist() for k, v in self.trajectory().items()}
        return d


def classify(speed_swing_percent: float, soc_swing_percent: float) -> Strategy:
    """Strategy of a solution: speed swings -> SPEED_PNG; else SOC swings -> SOC_PNG; else CS."""
    if speed_swing_percent > SPEED_PNG_MIN_SWING_PERCENT:
        return Strategy.SPEED_PNG
    if soc_swing_percent > SOC_PNG_MIN_SWING_PERCENT:
        return Strategy.SOC_PNG
    return Strategy.CS
