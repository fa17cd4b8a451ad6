"""The fuel-saving mechanism of paper Section V (Fig. 9, eqs. 28-33), computed from the model.

All efficiencies are "engine-equivalent": useful power P_d (the engine power that would hold the speed,
i.e. the CS demand F_r(v) v / eta_C) over the fuel's chemical power. The CVT efficiency cancels.

* best-BSFC curve eta(P): eq. (2) (with P + P_0, docs/model.md).
* CS: the engine at the demanded power, E_CS = eta(P_d).
* Speed-PnG, line G-S: engine at the sweet spot S for a share P_d / P_S of the time, off otherwise, the
  kinetic energy buffered without loss: average efficiency eta_S for every P_d < P_S (a horizontal line
  from G = (0, eta_S) to S), ignoring the extra drag of the swing, as the paper does.
* SOC-PnG, line E-S, eq. (31): eta_SOC = eta_E + P_d / P_S (eta_S - eta_E), eta_E = eta_S beta_1.
* eqs. (32)-(33): with the engine at any power P, eta_SOC(P) = eta(P) (beta_1 + beta_2 P_d / P).

beta_1 = eta_m,chg eta_chg eta_dis eta_m,dis is the round trip through the machine and the battery.
With the real model it is evaluated at the operating points of the two-level cycle at speed v: the
generator absorbs eta_C (P - P_d) at the wheel side (eq. 7), the motor delivers F_r(v) v (eq. 8), and the
battery efficiencies follow from eq. (6): eta_chg = V_oc |I| / |P_b| while charging, eta_dis = P_b / (V_oc I)
while discharging (the SOC counts charge, so V_oc |I| dt is the stored energy). With these definitions eq.
(32) is *exactly* the fuel of the charge-balanced two-level cycle (``pulse_cycles.two_level_soc_cycle``) -
there is no further approximation. The paper's eqs. (31)-(33) take beta constant; ``constant beta`` below
shows what that simplification predicts.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import brentq, minimize_scalar

from ..vehicle import model, pulse_cycles
from ..vehicle.params import HEVParams


def demand_power_w(p: HEVParams, v_mps):
    """P_d: engine power of constant-speed cruising, W."""
    return model.cruise_wheel_power(p, v_mps) / p.vehicle.cvt_efficiency


def speed_for_demand(p: HEVParams, power_w: float) -> float:
    """Speed (m/s) at which the CS engine power equals ``power_w``."""
    return float(brentq(lambda v: demand_power_w(p, v) - power_w, 0.1, 200.0, xtol=1e-12))


def speed_png_break_even_kmh(p: HEVParams) -> float:
    """Mechanism prediction of Speed-PnG's break-even: the speed where P_d = P_S (line G-S meets E_CS)."""
    return speed_for_demand(p, model.best_efficiency_point(p)[0]) * 3.6


def round_trip(p: HEVParams, v_mps: float, pulse_power_w: float) -> dict:
    """Component efficiencies and beta_1 at the two-level operating points (engine at P, glide at P_d)."""
    wheel = model.cruise_wheel_power(p, v_mps)
    pm_charge = wheel - p.vehicle.cvt_efficiency * pulse_power_w          # < 0 while charging
    if pm_charge >= 0:
        return {k: math.nan for k in ('eta_gen', 'eta_chg', 'eta_dis', 'eta_mot', 'beta1')}
    voc = p.battery.open_circuit_voltage
    pb_c = float(model.battery_power_w(p, v_mps, pm_charge, True))
    i_c = float(model.battery_current_a(p, pb_c))
    pb_d = float(model.battery_power_w(p, v_mps, wheel, False))
    i_d = float(model.battery_current_a(p, pb_d))
    out = {'eta_gen': pb_c / pm_charge, 'eta_chg': voc * i_c / pb_c,
           'eta_dis': pb_d / (voc * i_d), 'eta_mot': wheel / pb_d}
    out['beta1'] = out['eta_gen'] * out['eta_chg'] * out['eta_dis'] * out['eta_mot']
    return out


def eta_soc(p: HEVParams, v_mps: float, pulse_power_w: float, beta1: float | None = None) -> float:
    """eq. (32): average efficiency of SOC-PnG with the engine at ``pulse_power_w``.

    ``beta1`` None: evaluated at the operating points, which is exactly the two-level cycle of
    :func:`~hev_cruise_planner.vehicle.pulse_cycles.two_level_soc_cycle`
    (its fuel converted to an efficiency, the cycle's
    limits not applied: this is the mechanism's curve); a number: held constant, the paper's reading.
    With ``pulse_power_w`` = P_S this is eq. (31), the line E-S.
    """
    pd = demand_power_w(p, v_mps)
    if beta1 is None:
        fuel_l_per_100km, _ = pulse_cycles.two_level_soc_cycle(p, v_mps, pulse_power_w, limit_w=math.inf)
        if not math.isfinite(fuel_l_per_100km):
            return math.nan
        return float(pd * 1.0e5 / (p.fuel.energy_per_litre * v_mps * fuel_l_per_100km))
    return float(model.engine_efficiency(p, pulse_power_w) * (beta1 + (1.0 - beta1) * pd / pulse_power_w))


def optimal_pulse_power(p: HEVParams, v_mps: float, beta1: float | None = None):
    """Maximiser of eq. (32)/(33) over P in (P_d, limit]: (P W, eta_SOC). None if no room above P_d.

    The limit is the cycle's own (:func:`~hev_cruise_planner.vehicle.pulse_cycles.soc_cycle_pulse_limit_w`: engine, CVT
    ratio, motor and battery); with ``beta1`` None the maximiser is the planner's best two-level cycle.
    """
    if beta1 is None:
        best = pulse_cycles.best_two_level_soc_cycle(p, v_mps)
        return None if best is None else (best[0], eta_soc(p, v_mps, best[0]))
    pd = demand_power_w(p, v_mps)
    hi = pulse_cycles.soc_cycle_pulse_limit_w(p, v_mps)
    if hi <= pd * pulse_cycles.PULSE_MARGIN:
        return None
    res = minimize_scalar(lambda x: -eta_soc(p, v_mps, x, beta1), bounds=(pd * pulse_cycles.PULSE_MARGIN, hi),
                          method='bounded', options={'xatol': 0.5})
    return float(res.x), float(-res.fun)


def _crossing_kmh(f, lo_kmh: float, hi_kmh: float, step_kmh: float = 0.5) -> float:
    """First speed in [lo, hi] where f changes sign from > 0 to <= 0, refined by brentq (km/h)."""
    grid = np.arange(lo_kmh, hi_kmh + 1e-9, step_kmh)
    vals = [f(x / 3.6) for x in grid]
    for a, b, fa, fb in zip(grid[:-1], grid[1:], vals[:-1], vals[1:]):
        if fa > 0 >= fb:
            return float(brentq(lambda x: f(x / 3.6), a, b, xtol=1e-6))
    return math.nan


def soc_png_break_even_eq31_kmh(p: HEVParams, lo_kmh: float = 12.0, hi_kmh: float = 100.0) -> float:
    """Point T of Fig. 9: the line E-S (eq. 31, engine at P_S, beta at the operating points) meets E_CS."""
    ps = model.best_efficiency_point(p)[0]
    return _crossing_kmh(lambda v: eta_soc(p, v, ps) - model.engine_efficiency(p, demand_power_w(p, v))
                         if demand_power_w(p, v) < ps else -1.0, lo_kmh, hi_kmh)


def soc_png_break_even_eq32_kmh(p: HEVParams, lo_kmh: float = 12.0, hi_kmh: float = 100.0,
                                beta1: float | None = None) -> float:
    """Break-even of SOC-PnG with the pulse power chosen by eq. (32)/(33): max_P eta_SOC meets E_CS."""
    def margin(v):
        best = optimal_pulse_power(p, v, beta1)
        return -1.0 if best is None else best[1] - model.engine_efficiency(p, demand_power_w(p, v))
    return _crossing_kmh(margin, lo_kmh, hi_kmh)


def mechanism_table(p: HEVParams, speeds_kmh, ideal: HEVParams | None = None,
                    constant_beta_kmh: float = 20.0) -> dict:
    """Every curve of Fig. 9 over ``speeds_kmh`` (lists, JSON-ready). Efficiencies are fractions.

    ``constant_beta_kmh``: speed at which beta_1 is evaluated (engine at P_S) for the constant-beta
    reading of eqs. (31)-(33).
    """
    ps, eta_s = model.best_efficiency_point(p)
    beta_const = round_trip(p, constant_beta_kmh / 3.6, ps)['beta1']
    rows = {k: [] for k in ('speed_kmh', 'demand_power_kw', 'eta_cs', 'eta_speed_png', 'beta1_at_ps',
                            'eta_soc_eq31', 'eta_soc_eq31_const_beta', 'opt_pulse_power_kw',
                            'eta_soc_opt', 'opt_pulse_power_const_beta_kw', 'opt_pulse_power_ideal_kw',
                            'eta_soc_ideal_opt')}
    for kmh in speeds_kmh:
        v = kmh / 3.6
        pd = float(demand_power_w(p, v))
        rows['speed_kmh'].append(float(kmh))
        rows['demand_power_kw'].append(pd / 1e3)
        rows['eta_cs'].append(float(model.engine_efficiency(p, pd)))
        below = pd < ps
        rows['eta_speed_png'].append(eta_s if below else math.nan)
        rows['beta1_at_ps'].append(round_trip(p, v, ps)['beta1'] if below else math.nan)
        rows['eta_soc_eq31'].append(eta_soc(p, v, ps) if below else math.nan)
        rows['eta_soc_eq31_const_beta'].append(eta_soc(p, v, ps, beta_const) if below else math.nan)
        for key_p, key_e, params, beta in (('opt_pulse_power_kw', 'eta_soc_opt', p, None),
                                           ('opt_pulse_power_const_beta_kw', None, p, beta_const),
                                           ('opt_pulse_power_ideal_kw', 'eta_soc_ideal_opt', ideal, None)):
            if params is None:
                rows[key_p].append(math.nan)
                if key_e:
                    rows[key_e].append(math.nan)
                continue
            best = optimal_pulse_power(params, v, beta)
            rows[key_p].append(best[0] / 1e3 if best else math.nan)
            if key_e:
                rows[key_e].append(best[1] if best else math.nan)
    rows['sweet_spot_kw'] = ps / 1e3
    rows['sweet_spot_eta'] = eta_s
    rows['constant_beta1'] = beta_const
    rows['constant_beta_at_kmh'] = constant_beta_kmh
    return rows
