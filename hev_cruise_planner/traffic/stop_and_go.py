"""Stopping and starting: the project's plant above a walking pace, a force model of the same car below it.

Traffic stops: a UDDS lead stands still 17 times and every cycle starts and ends at rest, and the emergency
test brakes to a stop. The project's plant (:class:`~hev_cruise_planner.sim.plant.VehiclePlant`) cannot go
there: eq. (4) is written in powers and divides by the speed, and the plant stops with a PlantError below the
model's minimum speed (1 m/s). :class:`StopAndGoPlant` wraps it:

- at or above STOP_AND_GO_SPEED_MPS (2 m/s, 7.2 km/h) at the start of a step, the step is the project's plant's
  own (:meth:`VehiclePlant.step`, powers held over the step), bit for bit;
- below it, and for a plant step that would end below the model's minimum speed (the plant raises and leaves
  its state unchanged; the step is then redone here with the command's acceleration at the step's start),
  the step is the same car as a force model: the wheel force ``F = M a + F_r(v, theta)`` for the demanded
  acceleration ``a`` (held over the step), traction by the motor alone within its torque (``F <= T_max i_m
  i_0 / r_w``, 6.05 kN for the paper's car, 4.2 m/s^2) and its battery and SOC limits at the step's end speed,
  braking by the friction brake (no regeneration: hybrids fade it out near standstill); the engine off (the
  model's CVT-ratio cap leaves it no power below about 6 km/h), so no fuel; the battery power
  ``P_b = P_m + losses(w_m, T)`` from the model's motor losses (:func:`~hev_cruise_planner.vehicle.model.
  motor_losses_w`), the SOC by eq. (6). The speed is integrated at constant acceleration and stops at 0
  (then the brake holds the car: at rest a demand that does not overcome the road load leaves it there).

Who demands ``a`` below 2 m/s is the harness's business (:mod:`.following`: the safe law). Pure Python, no ROS.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..sim.plant import PlantError, VehiclePlant, applied_powers, clamped_soc, motor_power_limits_w
from ..vehicle import model

STOP_AND_GO_SPEED_MPS = 2.0


@dataclass(frozen=True)
class StepApplied:
    """One step: what was applied (W, constant over the step; at low speed: mean powers) and how."""

    engine_power_w: float
    motor_power_w: float
    brake_power_w: float
    low_speed: bool


def max_traction_force_n(p) -> float:
    """The motor's torque limit as a force at the wheels, N."""
    veh = p.vehicle
    return p.motor.torque_max * veh.coupler_ratio * veh.final_drive_ratio / veh.wheel_radius


class StopAndGoPlant:
    """:class:`VehiclePlant` with stopping and starting (module docstring); ``speed_mps`` may be 0."""

    def __init__(self, params, speed_mps: float, soc: float, **plant_kwargs):
        v = float(speed_mps)
        if not (math.isfinite(v) and 0.0 <= v <= params.max_speed):
            raise ValueError(f'initial speed {speed_mps!r} m/s is outside [0, {params.max_speed:.3f}] m/s')
        # the plant checks its own range: build it at a valid speed, then put the car where it is
        self.plant = VehiclePlant(params, max(v, STOP_AND_GO_SPEED_MPS), soc, **plant_kwargs)
        self.plant.state.speed_mps = v

    @property
    def state(self):
        return self.plant.state

    @property
    def params(self):
        return self.plant.params

    def low_speed(self) -> bool:
        return self.state.speed_mps < STOP_AND_GO_SPEED_MPS

    def grade_percent(self) -> float:
        return self.plant.grade_percent()

    def step(self, engine_power_w: float, motor_power_w: float, dt_s: float,
             low_speed_accel_mps2: float | None = None) -> StepApplied:
        """One step: the plant's own under the powers, or (below 2 m/s) the force model under
        ``low_speed_accel_mps2`` (required there)."""
        if not self.low_speed():
            try:
                a = self.plant.step(engine_power_w, motor_power_w, dt_s)
                return StepApplied(a.engine_power_w, a.motor_power_w, a.brake_power_w, False)
            except PlantError:          # the step would end below the model's minimum speed: redo it here
                low_speed_accel_mps2 = self._command_acceleration(engine_power_w, motor_power_w, dt_s)
        if low_speed_accel_mps2 is None:
            raise ValueError('below the stop-and-go speed the step needs an acceleration demand')
        return self._force_step(float(low_speed_accel_mps2), float(dt_s))

    def _command_acceleration(self, engine_power_w: float, motor_power_w: float, dt_s: float) -> float:
        """The plant's acceleration under the command at the step's start (its limits applied), m/s^2."""
        p, v = self.plant.true_params, self.state.speed_mps
        pe_max, pm_min, pm_max = self.plant.limits(dt_s)
        pe, pm, brake = applied_powers(float(engine_power_w), float(motor_power_w), pe_max, pm_min, pm_max)
        grade = self.grade_percent()
        return float(model.acceleration(p, v, pe, pm + brake, grade if grade != 0.0 else None))

    def _force_step(self, accel_mps2: float, dt: float) -> StepApplied:
        p, st = self.plant.true_params, self.state
        if not (math.isfinite(accel_mps2) and dt > 0):
            raise ValueError(f'low-speed step: acceleration {accel_mps2!r} and dt {dt!r} must be finite, dt > 0')
        veh = p.vehicle
        v = st.speed_mps
        grade = self.grade_percent()
        road = float(model.road_load_force(p, v, grade or None))
        force = veh.mass * accel_mps2 + road
        motor_force = brake_force = 0.0
        if force > 0.0:
            # traction within the torque limit and the battery's at the speed the step would reach
            v_end = max(v + accel_mps2 * dt, 0.0)
            motor_force = min(force, max_traction_force_n(p))
            if v_end > 0.0:
                _, hi = motor_power_limits_w(p, v_end, st.soc, dt)
                motor_force = min(motor_force, max(hi, 0.0) / v_end)
            elif st.soc <= p.battery.soc_min:
                motor_force = 0.0
        else:
            brake_force = force
        net = (motor_force + brake_force - road) / veh.mass
        if v <= 0.0 and net <= 0.0:
            net, motor_force, brake_force = 0.0, 0.0, 0.0          # at rest: the brake holds it
        if v + net * dt < 0.0:
            t_move = v / -net
            ds, v_new = 0.5 * v * t_move, 0.0
        else:
            ds, v_new = v * dt + 0.5 * net * dt * dt, v + net * dt
        v_mean = ds / dt
        motor_power = motor_force * v_mean
        torque = motor_force * veh.wheel_radius / (veh.coupler_ratio * veh.final_drive_ratio)
        battery = (motor_power + float(model.motor_losses_w(p, model.motor_speed_radps(p, v_mean), abs(torque)))
                   if motor_force > 0.0 else 0.0)
        soc_new = st.soc + float(model.soc_rate(p, battery)) * dt if battery > 0.0 else st.soc
        st.distance_m += ds
        st.speed_mps = v_new
        st.soc = float(clamped_soc(p, soc_new))
        st.t_s += dt
        return StepApplied(0.0, motor_power, brake_force * v_mean, True)
