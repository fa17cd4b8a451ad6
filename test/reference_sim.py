"""The tests' independent reference of the forward simulation: SciPy's DOP853 with a pure-Python right-hand side
(about 10 ms a plan), against which test_simulate checks the CVODES and Dormand-Prince paths of
:func:`~hev_cruise_planner.ocp.forward_sim.forward_simulate`, and with which test_horizon tells the collocation's
own error of a plan from the effect of an interpolated motor power that crosses zero."""

import numpy as np
from scipy.integrate import solve_ivp

from hev_cruise_planner.ocp import forward_sim
from hev_cruise_planner.ocp.lgl import lagrange_interpolate, lgl_nodes
from hev_cruise_planner.ocp.problem import PhaseTrajectory
from hev_cruise_planner.vehicle import model
from hev_cruise_planner.vehicle.params import HEVParams


def forward_simulate_scipy(p: HEVParams, phases: list[PhaseTrajectory], rtol: float = 1e-11,
                           charging_modes: list[bool] | None = None) -> forward_sim.ForwardSimResult:
    """Independent reference of :func:`~hev_cruise_planner.ocp.forward_sim.forward_simulate`: SciPy DOP853
    with a pure-Python right-hand side.

    The battery power takes the sign of the interpolated motor power (eqs. 7, 8), as the real plant does:
    between LGL points an interpolated P_m may cross zero by a few mW where the plan holds it at zero.
    With ``charging_modes`` (one bool per phase, as ``NLPSolution.charging_modes``), each phase's battery
    relation is instead the one its NLP states (eq. 7 where True, eq. 8 where False) whatever the sign of the
    interpolant: what remains of the mismatch is the collocation's own error, without the effect of an
    interpolated P_m that crosses zero. Raises RuntimeError if the integration fails (e.g. the speed
    collapses under a bad plan).
    """
    y = np.array([phases[0].distance_m[0], phases[0].speed_mps[0], phases[0].soc[0], 0.0])
    # absolute tolerances per state: distance m, speed m/s, SOC, fuel l
    atol = rtol * np.array([10.0, 1.0, 1e-2, 1e-4])
    for q, ph in enumerate(phases):
        t0, t1 = float(ph.t_s[0]), float(ph.t_s[-1])
        if t1 <= t0:
            continue
        tau_nodes = lgl_nodes(ph.t_s.size)
        controls = np.column_stack([ph.engine_power_w, ph.motor_power_w])
        charging = None if charging_modes is None else bool(charging_modes[q])

        def rhs(t, state, t0=t0, t1=t1, controls=controls, tau_nodes=tau_nodes, charging=charging):
            tau = 2.0 * (t - t0) / (t1 - t0) - 1.0                       # eq. (16)
            pe, pm = lagrange_interpolate(tau_nodes, controls, tau)[0]
            pe = max(pe, 0.0)      # an engine delivers no negative power (as in Plan.resample)
            v = state[1]
            if v <= 0:
                raise RuntimeError('forward simulation: the speed reached zero')
            pb = float(model.battery_power_any_sign(p, v, pm) if charging is None
                       else model.battery_power_w(p, v, pm, charging))
            return [v, model.acceleration(p, v, pe, pm), model.soc_rate(p, pb),
                    model.fuel_rate_l_per_s(p, pe)]

        sol = solve_ivp(rhs, (t0, t1), y, method='DOP853', rtol=rtol, atol=atol)
        if not sol.success:  # a kink of P_b at P_m = 0 can stall the explicit method; retry implicit
            sol = solve_ivp(rhs, (t0, t1), y, method='Radau', rtol=rtol, atol=atol)
        if not sol.success:
            raise RuntimeError(f'forward simulation failed: {sol.message}')
        y = sol.y[:, -1]
    return forward_sim.result_from_end_state(p, phases, y)
