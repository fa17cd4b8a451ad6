"""Between accelerations and powertrain commands, for the followers and the safety filter.

A command is a pair of powers, as everywhere in the project: engine power at the crankshaft and motor power at
the wheels (W), held over a step; a negative motor power beyond what the motor can absorb is taken by the
plant's friction brake (:mod:`hev_cruise_planner.sim.plant`). Two directions:

- :func:`command_acceleration_mps2`: the acceleration a command gives at the current state, by the model's
  eq. (4) after the limits the plant applies (:func:`~hev_cruise_planner.sim.plant.applied_powers`), with the
  model's (nominal) vehicle. Over a step the plant's acceleration under held powers moves away from this
  value only slowly (below 1e-3 m/s^2 over a 0.1 s step when coasting at 100 km/h, the road load falling with
  the speed);
  under traction or braking it moves towards smaller positions, which is the safe side.
- :func:`powers_for_acceleration`: the cruise-control baseline's powertrain rule
  (:func:`hev_cruise_planner.sim.drive.baseline_command`, imported, not copied) for an acceleration demand
  ``a``: the wheel power ``F_r(v, theta) v + M v a``; traction by the engine with the charge-sustaining motor
  share ``K_soc (SOC - SOC_ref)`` (the motor assisting where the engine is at its limit), braking by the motor
  (regeneration) with the friction brake for the rest. The baseline's rule takes a speed error with its
  acceleration cap of +-1 m/s^2 (BASELINE_MAX_ACCEL_MPS2); a demand within the cap is given to it as a P-only
  speed loop of unit gain (``kp = 1/s``, ``ki = 0``, target ``v + a``), which is exactly the demand ``a``;
  a demand above +1 m/s^2 is delivered at +1 m/s^2 (less acceleration: the safe side); below -1 m/s^2 the
  wheel power is given to the motor with the engine off, the baseline's braking branch (the friction brake
  takes what the motor cannot regenerate).

Pure Python, no ROS.
"""

from __future__ import annotations

from ..sim.baseline import BASELINE_K_SOC_W, BASELINE_MAX_ACCEL_MPS2, baseline_command
from ..sim.plant import applied_powers, engine_power_limit_w, motor_power_limits_w
from ..vehicle import model
from ..vehicle.params import HEVParams


def limits_w(p: HEVParams, speed_mps: float, soc: float, dt_s: float) -> tuple[float, float, float]:
    """(engine max, motor min, motor max) at this state, W (the model's vehicle; what the plant applies)."""
    lo, hi = motor_power_limits_w(p, speed_mps, soc, dt_s)
    return engine_power_limit_w(p, speed_mps), lo, hi


def command_acceleration_mps2(p: HEVParams, speed_mps: float, soc: float, engine_power_w: float,
                              motor_power_w: float, grade_percent: float, dt_s: float) -> float:
    """dv/dt at the step's start under the command after the plant's limits (eq. 4), m/s^2."""
    pe, pm, brake = applied_powers(float(engine_power_w), float(motor_power_w), *limits_w(p, speed_mps, soc, dt_s))
    return float(model.acceleration(p, speed_mps, pe, pm + brake, grade_percent if grade_percent != 0.0 else None))


def powers_for_acceleration(p: HEVParams, accel_mps2: float, speed_mps: float, soc: float, soc_reference: float,
                            grade_percent: float, dt_s: float,
                            k_soc_w: float = BASELINE_K_SOC_W) -> tuple[float, float]:
    """(engine W, motor W) for an acceleration demand by the baseline's rule (module docstring)."""
    a = float(accel_mps2)
    v = float(speed_mps)
    grade = grade_percent if grade_percent != 0.0 else None
    if a < -BASELINE_MAX_ACCEL_MPS2:
        wheel = float(model.cruise_wheel_power(p, v, grade)) + p.vehicle.mass * v * a
        return 0.0, wheel
    a = min(a, BASELINE_MAX_ACCEL_MPS2)
    pe, pm, _ = baseline_command(p, (1.0, 0.0, k_soc_w), v + a, soc_reference, v, soc, 0.0, grade, dt_s,
                                 limits_w(p, v, soc, dt_s))
    return float(pe), float(pm)
