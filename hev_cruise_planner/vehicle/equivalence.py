"""Fuel equivalents of the energy a drive or a plan leaves in the battery and in the vehicle's speed.

Two drives, or a plan and the alternative of holding the target, end in different states; each difference is
counted as the fuel that would make it good, so that they can be compared in litres:

* **The SOC** (:func:`soc_fuel_equivalent_l`). A drive that ends with less charge than it started has
  borrowed from the battery: the open-circuit (chemical) energy Delta SOC x Q x V_oc divided by the engine's
  sweet-spot efficiency and by the charging-path efficiency at the drive's mean speed for a reference
  charging power of CHARGE_REFERENCE_W at the wheels (:func:`charging_path_efficiency`: eta_C x
  eta_m(generator) x V_oc I / P_m, from the model), i.e. the fuel an engine at its best point would burn to
  put the charge back; negative (a credit) if the battery ended fuller.
  ``DriveResult.corrected_fuel_l_per_100km`` (:mod:`~hev_cruise_planner.sim.drive`) adds it to the fuel burnt.
* **The speed** (:func:`kinetic_fuel_equivalent_l`): 1/2 M (v_e^2 - v_end^2) at the sweet-spot efficiency
  through the CVT, the fuel that brings the vehicle back to the target (a credit if it ends faster).
* **The distance at equal time** (:func:`distance_fuel_equivalent_l`): a drive that ends ``deficit_m`` behind a
  vehicle that drove at the target all along would have needed a mean speed higher by deficit / T over its
  time T; on a flat road at constant speed that costs d(fuel rate)/dv x deficit / T x T = F'(v_e) x deficit
  (first order, the marginal fuel of speed at the target, not the mean fuel per metre: at equal time a few
  metres more are driven faster, not for longer). With the SOC and the speed this brings a drive to the
  virtual vehicle's end state (distance v_e T, speed v_e, the start's SOC), so that two drives of the same
  time are compared at equal distance and equal time.
* :func:`corrected_fuel_l`: fuel burnt, engine-start penalties and both equivalents; the one measure by which
  the closed-loop planner compares a plan with holding the target.

Plain arithmetic on floats; no ROS.
"""

from __future__ import annotations

from . import model
from .params import HEVParams

CHARGE_REFERENCE_W = 5000.0          # wheel power of the reference charging point of the SOC conversion


def charging_path_efficiency(p: HEVParams, speed_mps: float, wheel_power_w: float = CHARGE_REFERENCE_W) -> float:
    """Crankshaft-to-chemical efficiency of charging: eta_C x (V_oc I / P_m) at P_m = -wheel_power_w."""
    pm = -float(wheel_power_w)
    pb = float(model.battery_power_w(p, speed_mps, pm, True))
    chemical = p.battery.open_circuit_voltage * float(model.battery_current_a(p, pb))
    return p.vehicle.cvt_efficiency * chemical / pm


def soc_fuel_equivalent_l(p: HEVParams, soc_initial: float, soc_final: float, speed_mps: float) -> float:
    """Fuel (l) that puts the battery back from soc_final to soc_initial (negative: a credit), see above."""
    energy_j = (soc_initial - soc_final) * p.battery.charge_capacity * p.battery.open_circuit_voltage
    eta = model.best_efficiency_point(p)[1] * charging_path_efficiency(p, speed_mps)
    return energy_j / eta / p.fuel.energy_per_litre


def kinetic_fuel_equivalent_l(p: HEVParams, v_end_mps: float, target_speed_mps: float) -> float:
    """Fuel (l) that brings the vehicle from v_end back to the target: 1/2 M (v_e^2 - v_end^2) at the
    sweet-spot efficiency through the CVT (negative, a credit, if it ends faster)."""
    eta = model.best_efficiency_point(p)[1] * p.vehicle.cvt_efficiency
    return 0.5 * p.vehicle.mass * (target_speed_mps ** 2 - v_end_mps ** 2) / eta / p.fuel.energy_per_litre


def distance_fuel_equivalent_l(p: HEVParams, deficit_m: float, target_speed_mps: float) -> float:
    """Fuel (l) of covering ``deficit_m`` more metres in the same time at about the target speed (negative if
    the drive is ahead): F'(v_e) x deficit, F the constant-speed fuel rate on a flat road (l/s), by a central
    difference over +-0.1 % of the target (see above)."""
    v = float(target_speed_mps)
    h = 1e-3 * v

    def rate(x):
        return float(model.constant_speed_fuel(p, x)[1]) * x / 1e5
    return (rate(v + h) - rate(v - h)) / (2.0 * h) * float(deficit_m)


def corrected_fuel_l(p: HEVParams, fuel_l: float, starts: int, start_penalty_l: float, soc_from: float,
                     soc_to: float, v_end_mps: float, target_speed_mps: float) -> float:
    """The one measure by which a plan and the hold candidate are compared: fuel burnt, start penalties,
    and the fuel equivalents of the SOC (:func:`soc_fuel_equivalent_l`) and of the speed left at the end
    (:func:`kinetic_fuel_equivalent_l`), l."""
    return (fuel_l + starts * start_penalty_l + soc_fuel_equivalent_l(p, soc_from, soc_to, target_speed_mps)
            + kinetic_fuel_equivalent_l(p, v_end_mps, target_speed_mps))
