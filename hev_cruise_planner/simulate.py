"""Forward simulation of a plan: the check that a collocated solution is a real trajectory.

The controls of each phase are Lagrange-interpolated through their LGL values (eq. 18) and the plant
ODEs (eqs. 4, 6) plus the fuel integral are integrated with a tight-tolerance Runge-Kutta method (DOP853)
from the plan's initial state, phase after phase. The mismatch at the end of the horizon in speed, SOC and
fuel is what the plan's users are told.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp

from . import model
from .lgl import lagrange_interpolate, lgl_nodes, lgl_weights
from .params import HEVParams
from .transcription import PhaseTrajectory


@dataclass
class ForwardSimResult:
    fuel_l: float
    distance_m: float
    final_speed_mps: float
    final_soc: float
    fuel_rel_error: float            # (simulated - planned) / planned fuel
    terminal_speed_error_mps: float  # simulated - planned v(t_f)
    terminal_soc_error: float        # simulated - planned SOC(t_f)

    def to_dict(self) -> dict:
        return {'fuel_rel_error': self.fuel_rel_error,
                'terminal_speed_error_mps': self.terminal_speed_error_mps,
                'terminal_soc_error': self.terminal_soc_error}


def planned_fuel_l(p: HEVParams, phases: list[PhaseTrajectory]) -> float:
    """Fuel of a plan by LGL quadrature (eq. 21 numerator), l."""
    total = 0.0
    for ph in phases:
        n = ph.t_s.size
        half_dt = (ph.t_s[-1] - ph.t_s[0]) / 2.0
        total += half_dt * float(np.dot(lgl_weights(n), model.fuel_rate_l_per_s(p, ph.engine_power_w)))
    return total


def forward_simulate(p: HEVParams, phases: list[PhaseTrajectory], rtol: float = 1e-12, atol: float = 1e-12) -> ForwardSimResult:
    """Integrate the plant under the plan's interpolated controls; compare with the plan.

    The battery power takes the sign of the interpolated motor power (eqs. 7, 8), as the real plant does:
    between LGL points an interpolated P_m may cross zero by a few mW where the plan holds it at zero.
    Raises RuntimeError if the integration fails (e.g. the speed collapses under a bad plan).
    """
    y = np.array([phases[0].distance_m[0], phases[0].speed_mps[0], phases[0].soc[0], 0.0])
    # absolute tolerances per state: distance m, speed m/s, SOC, fuel l
    atol = rtol * np.array([10.0, 1.0, 1e-2, 1e-4])
    for ph in phases:
        t0, t1 = float(ph.t_s[0]), float(ph.t_s[-1])
        if t1 <= t0:
            continue
        tau_nodes = lgl_nodes(ph.t_s.size)
        controls = np.column_stack([ph.engine_power_w, ph.motor_power_w])

        def rhs(t, state, t0=t0, t1=t1, controls=controls, tau_nodes=tau_nodes):
            tau = 2.0 * (t - t0) / (t1 - t0) - 1.0                       # eq. (16)
            pe, pm = lagrange_interpolate(tau_nodes, controls, tau)[0]
            pe = max(pe, 0.0)      # an engine delivers no negative power (as in Plan.resample)
            v = state[1]
            if v <= 0:
                raise RuntimeError('forward simulation: the speed reached zero')
            pb = float(model.battery_power_any_sign(p, v, pm))
            return [v, model.acceleration(p, v, pe, pm), model.soc_rate(p, pb),
                    model.fuel_rate_l_per_s(p, pe)]

        sol = solve_ivp(rhs, (t0, t1), y, method='DOP853', rtol=rtol, atol=atol)
        if not sol.success:  # a kink of P_b at P_m = 0 can stall the explicit method; retry implicit
            sol = solve_ivp(rhs, (t0, t1), y, method='Radau', rtol=rtol, atol=atol)
        if not sol.success:
            raise RuntimeError(f'forward simulation failed: {sol.message}')
        y = sol.y[:, -1]
    planned = planned_fuel_l(p, phases)
    last = phases[-1]
    return ForwardSimResult(
        fuel_l=float(y[3]), distance_m=float(y[0]), final_speed_mps=float(y[1]), final_soc=float(y[2]),
        fuel_rel_error=float((y[3] - planned) / planned) if planned > 0 else float(y[3]),
        terminal_speed_error_mps=float(y[1] - last.speed_mps[-1]),
        terminal_soc_error=float(y[2] - last.soc[-1]))
