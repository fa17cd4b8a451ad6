"""The baseline cruise control (:class:`BaselineCruiseController`), the yardstick of every drive.

What a conventional hybrid cruise control does: hold the target speed with the engine, regenerate with the
motor wherever it would otherwise brake, keep the battery charge-sustaining. Its law, every step, from the
measured speed v, SOC and the grade under the vehicle (theta), with the model's (nominal) vehicle:

- wheel power demand ``P_w = F_r(v, theta) v + M v (K_p e + K_i int e dt)``, ``e = v_target - v``:
  feed-forward of the road load on the current grade plus a PI on speed written as an acceleration
  demand (so the gains do not depend on the vehicle). ``K_p = 0.5 1/s`` (a 2 s speed time constant,
  quick against the road-load dynamics, slow against the 0.1 s step) and ``K_i = K_p^2 / 4 = 0.0625 1/s^2``
  (critically damped error dynamics e'' + K_p e' + K_i e = 0 when the feed-forward is exact); the integral
  removes what the feed-forward misses (a mass error, the grade changing under the car). The acceleration
  demand is capped at +-BASELINE_MAX_ACCEL_MPS2 = 1 m/s^2 (a comfortable cruise-control acceleration), and
  the integral only runs while the demand is not capped, the error is within BASELINE_INTEGRAL_BAND_MPS =
  1 m/s and the powertrain is not saturated (integral separation and anti-windup: the critically damped
  loop overshoots by e^-2 = 13.5 % of the error it starts from, so a large speed change is left to the
  capped P part; from 40 to 60 km/h the overshoot is then below 1 %).
- ``P_w >= 0``: the engine supplies it, except a charge-sustaining motor share
  ``P_m = K_soc (SOC - SOC_ref)`` with ``K_soc = 100 kW per unit SOC`` (1 kW per SOC point; SOC_ref = the
  initial SOC): above the reference the motor assists, below it the engine also charges the battery.
  The battery then returns to SOC_ref with a time constant of about V_oc Q / K_soc = 49 s, slow enough
  to leave the speed loop alone and to spend the energy regenerated on one downhill on the next rise.
  ``P_e = (P_w - P_m) / eta_C``, within [0, engine limit] (the CVT-ratio cap included); if the engine is
  at its limit the motor assists with what is missing, within its limits.
- ``P_w < 0``: engine off, ``P_m = P_w``: the motor regenerates up to its torque, power, battery and SOC
  limits; the plant's friction brake takes the rest.

On a flat road at the target speed and SOC_ref this is exactly constant-speed cruising (P_m = 0,
P_e = F_r v / eta_C): its fuel equals :func:`model.constant_speed_fuel` (``test/test_drive.py``).
:func:`baseline_command` is the law for floats and for CasADi SX alike (the compiled hold candidate of
:mod:`hev_cruise_planner.planning.hold` traces it).

Pure Python, no ROS.
"""

from __future__ import annotations

import math

from ..vehicle import model
from ..vehicle.params import HEVParams
from ..vehicle.scalar import FLOAT
from .drive import FeedbackController, Measurement
from .plant import engine_power_limit_w, motor_power_limits_w

# Baseline gains (see the module docstring)
BASELINE_KP_PER_S = 0.5
BASELINE_KI_PER_S2 = BASELINE_KP_PER_S ** 2 / 4.0
BASELINE_K_SOC_W = 100e3             # W per unit SOC (1 kW per SOC point)
BASELINE_MAX_ACCEL_MPS2 = 1.0
BASELINE_INTEGRAL_BAND_MPS = 1.0


class BaselineCruiseController(FeedbackController):
    """The baseline cruise control of the module docstring (engine, regeneration, charge-sustaining)."""

    name = 'baseline'

    def __init__(self, params: HEVParams, target_speed_mps: float, soc_reference: float | None = None, *,
                 kp_per_s: float = BASELINE_KP_PER_S, ki_per_s2: float = BASELINE_KI_PER_S2,
                 k_soc_w: float = BASELINE_K_SOC_W):
        v = float(target_speed_mps)
        if not (math.isfinite(v) and params.vehicle.min_speed < v <= params.max_speed):
            raise ValueError(f'target speed {target_speed_mps!r} m/s is outside ({params.vehicle.min_speed:g}, '
                             f'{params.max_speed:.3f}] m/s')
        self.params = params
        self.target_speed_mps = v
        self.soc_reference = soc_reference      # None: the SOC at the first command
        self.kp, self.ki, self.k_soc = float(kp_per_s), float(ki_per_s2), float(k_soc_w)
        self.integral_m = 0.0                   # int (v_target - v) dt, m

    def command(self, measurement: Measurement, grade_percent: float, dt_s: float) -> tuple[float, float]:
        p = self.params
        v, soc = measurement.speed_mps, measurement.soc
        if self.soc_reference is None:
            self.soc_reference = soc
        pe_max = engine_power_limit_w(p, v)
        pm_min, pm_max = motor_power_limits_w(p, v, soc, dt_s)
        pe, pm, self.integral_m = baseline_command(
            p, (self.kp, self.ki, self.k_soc), self.target_speed_mps, self.soc_reference, v, soc, self.integral_m,
            grade_percent if grade_percent != 0.0 else None, dt_s, (pe_max, pm_min, pm_max))
        return pe, pm


def baseline_command(p: HEVParams, gains, target_speed_mps, soc_reference, speed_mps, soc, integral_m, grade_percent,
                     dt_s, limits, ops=FLOAT):
    """:class:`BaselineCruiseController`'s command, for floats and (with ops a :class:`~.scalar.SXOps`) CasADi
    SX alike: (engine power W, motor power W, the integral after this step, m). ``gains``: (kp, ki, k_soc);
    ``limits``: (engine max, motor min, motor max) at this state, W; ``grade_percent``: None on a flat road."""
    kp, ki, k_soc = gains
    pe_max, pm_min, pm_max = limits
    v = speed_mps
    error = target_speed_mps - v
    demand = kp * error + ki * integral_m
    capped = ops.abs(demand) > BASELINE_MAX_ACCEL_MPS2
    demand = ops.min(ops.max(demand, -BASELINE_MAX_ACCEL_MPS2), BASELINE_MAX_ACCEL_MPS2)
    wheel = ops.scalar(model.cruise_wheel_power(p, v, grade_percent) + p.vehicle.mass * v * demand)
    eta_c = p.vehicle.cvt_efficiency

    def traction():
        pm = ops.min(ops.min(ops.max(k_soc * (soc - soc_reference), pm_min), pm_max), wheel)
        pe = (wheel - pm) / eta_c
        # engine at its limit: the motor assists with the rest
        return ops.select(pe > pe_max, lambda: (pe_max, ops.min(wheel - eta_c * pe_max, pm_max)), lambda: (pe, pm))

    # regenerate; the plant's friction brake takes the rest
    pe, pm = ops.select(wheel >= 0.0, traction, lambda: (0.0, wheel))
    # integral separation and anti-windup: not for large errors, not while the demand is capped, not
    # while engine and motor are both at their upper limits and the car is still too slow (braking
    # never saturates: the friction brake takes any excess)
    held = ops.either(ops.either(capped, ops.abs(error) > BASELINE_INTEGRAL_BAND_MPS),
                      ops.both(ops.both(pe >= pe_max, pm >= pm_max), error > 0))
    return pe, pm, ops.select(held, lambda: integral_m, lambda: integral_m + error * dt_s)
