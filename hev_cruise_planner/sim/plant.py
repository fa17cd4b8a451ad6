"""The vehicle as a plant: the project's model (:mod:`.model`) forward-simulated under commanded powers.

:class:`VehiclePlant` holds the state (distance m, speed m/s, SOC, fuel used l, time s) and steps it under
a commanded engine power P_e (W, at the crankshaft, before the CVT) and motor power P_m (W, mechanical, as
delivered to the wheels, eq. 4), each held constant over the step (zero-order hold, as a digital
powertrain controller applies them). It enforces the physical limits and reports what it actually applied
(:class:`Applied`):

- engine: 0 <= P_e <= min(P_max, the CVT-ratio cap i_C <= i_C,max at the current speed, eq. 5);
- motor: |P_m| <= min(T_max w_m, P_m,max) (eq. 12), zero above the motor's speed limit; the battery
  power P_b(P_m) (eqs. 7, 8) within +-:func:`model.battery_power_limit_w`; no discharge at SOC_min and no
  charge at SOC_max (the limit is applied so that one step cannot cross them);
- friction brake: negative motor power that the motor cannot absorb is taken by the friction brake
  (``brake_power_w`` <= 0, at the wheels), so a braking demand is always honoured; a positive demand the
  motor cannot meet is simply not delivered (the controller sees it in :class:`Applied`).

The plant may differ from the model the controllers use: ``mass_error_percent`` makes it heavier or
lighter (inertia, rolling resistance and grade force alike), and a :class:`~.road.GradeProfile` puts it on
a road (:func:`model.road_load_force` with the grade at the current distance).

Integration: classical RK4 on (s, v, SOC) with sub-steps of at most ``max_substep_s`` (default 0.05 s);
fuel is exact (the fuel rate depends on P_e only, which is constant over a step). Against SciPy's DOP853
at rtol 1e-12 (``test/test_plant.py``), after 20-60 s of constant commands: on a constant grade the
errors are below 2e-11 m/s in speed, 5e-9 m in distance and 1e-13 in SOC; on hills sampled every 10 m
(a piecewise-linear grade, whose kinks cost RK4 its order) below 1e-6 m/s, 1e-5 m and 1e-10. Pure
Python, no ROS.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

from ..vehicle import model
from ..vehicle.params import HEVParams
from ..vehicle.road import GradeProfile
from ..vehicle.scalar import FLOAT

MAX_MASS_ERROR_PERCENT = 50.0
DEFAULT_MAX_SUBSTEP_S = 0.05


class PlantError(RuntimeError):
    """The plant left the range the model describes (the speed fell to the model's minimum)."""


@dataclass
class PlantState:
    t_s: float
    distance_m: float
    speed_mps: float
    soc: float
    fuel_l: float = 0.0


@dataclass(frozen=True)
class Applied:
    """What the plant applied over one step (W; powers constant over the step)."""

    engine_power_w: float        # at the crankshaft
    motor_power_w: float         # mechanical, at the wheels (negative: generating)
    brake_power_w: float         # friction brake at the wheels, <= 0
    battery_power_w: float       # P_b at the start of the step (negative: charging)
    engine_limit_w: float        # the engine's upper limit at the step's start
    motor_min_w: float           # the motor's range at the step's start (battery and SOC included)
    motor_max_w: float
    grade_percent: float         # at the step's start
    wheel_power_w: float         # eta_C P_e + P_m + brake


def engine_power_limit_w(p: HEVParams, speed_mps, ops=FLOAT):
    """Largest engine power at this speed: min(P_max, CVT-ratio cap), >= 0, W."""
    return ops.max(0.0, ops.min(p.engine.power_max, ops.scalar(model.engine_power_cap_w(p, speed_mps))))


def _battery_power_for_current(p: HEVParams, current_a, ops=FLOAT):
    """P_b = V_oc I - R I^2, the inverse of :func:`model.battery_current_a`, W.

    Beyond the current of the pack's peak power (V_oc / 2R) no power limit follows from the current:
    returns inf there.
    """
    b = p.battery

    def power():
        return b.open_circuit_voltage * current_a - b.internal_resistance * (current_a * current_a)
    if b.internal_resistance > 0:
        return ops.where(current_a >= b.open_circuit_voltage / (2.0 * b.internal_resistance), ops.inf, power())
    return power()


def motor_power_limits_w(p: HEVParams, speed_mps: float, soc: float, dt_s: float = 0.0) -> tuple[float, float]:
    """(lowest, highest) motor power at the wheels the machine, battery and SOC allow now, W.

    Torque and power of the machine (zero above its speed limit); battery power within
    +-battery_power_limit_w; at or beyond SOC_min no discharge, at or beyond SOC_max no charge; with
    ``dt_s`` > 0 the current is also limited so that a step of that length cannot cross an SOC limit.

    Memoised for the last few states: a controller asks at the state the plant then steps from.
    """
    return _motor_power_limits_w(p, float(speed_mps), float(soc), float(dt_s))


@lru_cache(maxsize=8)
def _motor_power_limits_w(p: HEVParams, speed_mps: float, soc: float, dt_s: float) -> tuple[float, float]:
    lo, hi = motor_power_limits(p, speed_mps, soc, dt_s)
    return float(lo), float(hi)


def motor_power_limits(p: HEVParams, speed_mps, soc, dt_s: float, ops=FLOAT):
    """:func:`motor_power_limits_w` on floats, or with ``ops`` a :class:`~.scalar.SXOps` on CasADi SX
    (``dt_s`` a float in both), not memoised."""
    w = ops.scalar(model.motor_speed_radps(p, speed_mps))
    machine = ops.where(w > p.motor.speed_max, 0.0,
                        ops.min(ops.scalar(model.motor_power_limit_w(p, speed_mps)), p.motor.power_max))
    b = p.battery
    pb_max = pb_min = model.battery_power_limit_w(p)
    pb_min = -pb_min
    if dt_s > 0:
        # the current that empties the headroom in dt_s, as a quotient (soc_per_ampere: the SOC one ampere moves
        # in dt_s): CasADi folds a product into the next constant factor (V (x q) -> (V q) x, one unit in the
        # last place from the float path), not a quotient
        soc_per_ampere = dt_s / b.charge_capacity
        pb_max = ops.min(pb_max, _battery_power_for_current(p, ops.max(soc - b.soc_min, 0.0) / soc_per_ampere, ops))
        pb_min = ops.max(pb_min, _battery_power_for_current(p, -(ops.max(b.soc_max - soc, 0.0) / soc_per_ampere),
                                                            ops))
    hi = ops.where(soc > b.soc_min, machine, 0.0)
    lo = ops.where(soc < b.soc_max, -machine, 0.0)
    # P_b(P_m) is increasing in P_m: where the machine's limit asks more of the battery than it gives, the
    # limit is the motor power at the battery's limit (the exact inverse, within the machine's range)
    over = ops.both(hi > 0, model.battery_power_any_sign(p, speed_mps, hi, ops) > pb_max)
    hi = ops.select(over, lambda: ops.select(pb_max <= 0, lambda: 0.0, lambda: ops.min(
        model.motor_power_for_battery_power(p, speed_mps, pb_max, ops), hi)), lambda: hi)
    under = ops.both(lo < 0, model.battery_power_any_sign(p, speed_mps, lo, ops) < pb_min)
    lo = ops.select(under, lambda: ops.select(pb_min >= 0, lambda: 0.0, lambda: ops.max(
        model.motor_power_for_battery_power(p, speed_mps, pb_min, ops), lo)), lambda: lo)
    return lo, hi


def _finite_number(value, name: str) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f'{name} must be a number, got {value!r}') from None
    if not math.isfinite(x):
        raise ValueError(f'{name} must be finite, got {x}')
    return x


class VehiclePlant:
    """The vehicle, forward-simulated; see the module docstring.

    Parameters
    ----------
    params : HEVParams
        The model's vehicle (what the controllers know).
    speed_mps, soc : float
        Initial speed (m/s, within [vehicle.min_speed, max_speed]) and SOC (within its limits).
    road : GradeProfile, optional
        Road grade over distance; default flat.
    mass_error_percent : float
        The plant's mass is ``(1 + x / 100)`` times the model's, |x| <= 50.
    distance_m, t_s : float
        Initial distance along the road (m) and time (s).
    max_substep_s : float
        Longest RK4 sub-step, s.
    """

    def __init__(self, params: HEVParams, speed_mps: float, soc: float, *, road: GradeProfile | None = None,
                 mass_error_percent: float = 0.0, distance_m: float = 0.0, t_s: float = 0.0,
                 max_substep_s: float = DEFAULT_MAX_SUBSTEP_S):
        v = _finite_number(speed_mps, 'initial speed (m/s)')
        s = _finite_number(soc, 'initial SOC')
        err = _finite_number(mass_error_percent, 'mass error (%)')
        if not params.vehicle.min_speed < v <= params.max_speed:
            raise ValueError(f'initial speed {v:g} m/s is outside ({params.vehicle.min_speed:g}, '
                             f'{params.max_speed:.3f}] m/s')
        b = params.battery
        if not b.soc_min <= s <= b.soc_max:
            raise ValueError(f'initial SOC {s:g} is outside its limits [{b.soc_min:g}, {b.soc_max:g}] (a fraction)')
        if abs(err) > MAX_MASS_ERROR_PERCENT:
            raise ValueError(f'mass error {err:g} % is beyond +-{MAX_MASS_ERROR_PERCENT:g} %')
        h = _finite_number(max_substep_s, 'max_substep_s')
        if h <= 0:
            raise ValueError('max_substep_s must be > 0')
        self.params = params
        self.true_params = (params if err == 0.0 else
                            params.replace(vehicle={'mass': params.vehicle.mass * (1.0 + err / 100.0)}))
        self.mass_error_percent = err
        self.road = road or GradeProfile.flat()
        self.max_substep_s = h
        self.state = PlantState(t_s=_finite_number(t_s, 't_s'), distance_m=_finite_number(distance_m, 'distance_m'),
                                speed_mps=v, soc=s, fuel_l=0.0)

    # --- limits -------------------------------------------------------------------------------------

    def limits(self, dt_s: float = 0.0) -> tuple[float, float, float]:
        """(engine max, motor min, motor max) in W at the current state (the plant's true vehicle)."""
        p, st = self.true_params, self.state
        lo, hi = motor_power_limits_w(p, st.speed_mps, st.soc, dt_s)
        return engine_power_limit_w(p, st.speed_mps), lo, hi

    def grade_percent(self) -> float:
        return float(self.road.grade_percent(self.state.distance_m))

    # --- stepping -----------------------------------------------------------------------------------

    def _rhs(self, y, engine_power_w: float, motor_power_w: float, brake_power_w: float):
        p = self.true_params
        if not y[1] > p.vehicle.min_speed:
            raise PlantError(f'the speed fell to {y[1]:.3f} m/s, below the model\'s minimum '
                             f'{p.vehicle.min_speed:g} m/s (the controller could not hold the vehicle)')
        grade = self.road.grade_percent(y[0])
        return derivatives(p, y, engine_power_w, motor_power_w, brake_power_w, grade if grade != 0.0 else None)

    def step(self, engine_power_w: float, motor_power_w: float, dt_s: float) -> Applied:
        """Advance by ``dt_s`` seconds under the commanded powers (W); returns what was applied.

        Raises ValueError (non-finite command, dt <= 0; the state is unchanged) or PlantError.
        """
        pe_cmd = _finite_number(engine_power_w, 'engine power command (W)')
        pm_cmd = _finite_number(motor_power_w, 'motor power command (W)')
        dt = _finite_number(dt_s, 'dt_s')
        if dt <= 0:
            raise ValueError(f'dt_s must be > 0, got {dt}')
        p, st = self.true_params, self.state
        pe_max, pm_min, pm_max = self.limits(dt)
        pe, pm, brake = applied_powers(pe_cmd, pm_cmd, pe_max, pm_min, pm_max)
        applied = Applied(engine_power_w=pe, motor_power_w=pm, brake_power_w=brake,
                          battery_power_w=model.battery_power_any_sign(p, st.speed_mps, pm), engine_limit_w=pe_max,
                          motor_min_w=pm_min, motor_max_w=pm_max, grade_percent=self.grade_percent(),
                          wheel_power_w=p.vehicle.cvt_efficiency * pe + pm + brake)
        n = substeps(dt, self.max_substep_s)
        y = rk4(lambda y: self._rhs(y, pe, pm, brake), (st.distance_m, st.speed_mps, st.soc), dt / n, n)
        if not y[1] > p.vehicle.min_speed:
            raise PlantError(f'the speed fell to {y[1]:.3f} m/s, below the model\'s minimum '
                             f'{p.vehicle.min_speed:g} m/s (the controller could not hold the vehicle)')
        st.distance_m, st.speed_mps = float(y[0]), float(y[1])
        st.soc = float(clamped_soc(p, y[2]))       # the step's current limit keeps it inside
        st.fuel_l += float(model.fuel_rate_l_per_s(p, pe)) * dt
        st.t_s += dt
        return applied


# --- the step's arithmetic, for floats and (with ops = scalar.SXOps) CasADi SX alike ----------------------

def applied_powers(pe_cmd, pm_cmd, pe_max, pm_min, pm_max, ops=FLOAT):
    """(engine, motor, friction brake) powers applied for the commands within the limits, W."""
    pe = ops.min(ops.max(pe_cmd, 0.0), pe_max)
    pm = ops.min(ops.max(pm_cmd, pm_min), pm_max)
    return pe, pm, ops.min(pm_cmd - pm, 0.0)               # braking the motor cannot absorb


def derivatives(p: HEVParams, y, engine_power_w, motor_power_w, brake_power_w, grade_percent=None, ops=FLOAT):
    """d(distance, speed, SOC)/dt at y = (distance, speed, SOC) under the applied powers."""
    v = y[1]
    acc = model.acceleration(p, v, engine_power_w, motor_power_w + brake_power_w, grade_percent)
    return (v, acc, ops.scalar(model.soc_rate(p, model.battery_power_any_sign(p, v, motor_power_w, ops))))


def substeps(dt_s: float, max_substep_s: float) -> int:
    return max(1, int(math.ceil(dt_s / max_substep_s - 1e-9)))


def rk4(rhs, y, h, n: int):
    """n classical RK4 steps of length h from the tuple y."""
    for _ in range(n):
        k1 = rhs(y)
        k2 = rhs(tuple(a + 0.5 * h * b for a, b in zip(y, k1)))
        k3 = rhs(tuple(a + 0.5 * h * b for a, b in zip(y, k2)))
        k4 = rhs(tuple(a + h * b for a, b in zip(y, k3)))
        y = tuple(a + h / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4) for a, b1, b2, b3, b4 in zip(y, k1, k2, k3, k4))
    return y


def clamped_soc(p: HEVParams, soc, ops=FLOAT):
    b = p.battery
    return ops.min(ops.max(soc, b.soc_min), b.soc_max)
