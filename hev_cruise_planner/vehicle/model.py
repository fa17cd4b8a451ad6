"""The parallel-HEV plant of paper Section II, as plain arithmetic.

Every function here works on floats, NumPy arrays and CasADi SX/MX expressions alike (only +, -, *, /,
** and :func:`sqrt` are used), so the same equations feed the NLP transcription, the forward simulation and
the plots. Squares and cubes of variables are written as products (x * x, x * (x * x)), which is what
CasADi makes of x ** 2 and x ** 3; Python's floats would compute pow(x, 2) and pow(x, 3), which differ from
them in the last bit, and the plant in Python would not give the numbers of its compiled copy (:mod:`.hold`).
Units: W, m, s, rad/s, N m; SOC is a fraction; road grade in per cent (rise over run x 100).

The vehicle relations take an optional road grade (``grade_percent``, default None = flat road, the
paper's case, computed exactly as without the argument). With a grade the road load is
F = M g (f cos(theta) + sin(theta)) + 0.5 C_D rho A v^2, theta = atan(grade / 100), with cos and sin of
the arctangent written as 1 / sqrt(1 + x^2) and x / sqrt(1 + x^2), so CasADi needs no atan.

The motor and battery relations depend on the sign of the motor power. In the knotted transcription each
phase has a known mode (``charging`` True: P_m <= 0, False: P_m >= 0), so the functions take that mode
as an argument and stay smooth inside a phase; the kink at P_m = 0 is exactly what the knots isolate.
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np

from .scalar import FLOAT

if TYPE_CHECKING:                     # annotations only: params imports this module for its checks
    from .params import HEVParams


def sqrt(x):
    """The square root of a float, a NumPy array or a CasADi expression, computed as the square root for all
    of them: CasADi and NumPy evaluate ``x ** 0.5`` as sqrt(x), Python's floats as pow(x, 0.5), which differs
    from it in the last bit for about 1 argument in 1200 (then the plant in Python and its compiled copy,
    :mod:`.hold`, would not give the same numbers). NaN for a negative float."""
    if isinstance(x, float):
        return math.sqrt(x) if x >= 0.0 else math.nan
    return x ** 0.5


# --- vehicle -------------------------------------------------------------------------------------------

def road_load_force(p: HEVParams, speed_mps, grade_percent=None):
    """F_r(v) = 0.5 C_D rho_a A_v v^2 + M g f, N  (eq. 4); on a grade M g (f cos theta + sin theta).

    ``grade_percent``: road grade in per cent (positive uphill), float, array or CasADi expression;
    None (default) is the flat road of the paper, computed exactly as eq. (4).
    """
    veh = p.vehicle
    if grade_percent is None:
        return (0.5 * veh.drag_coefficient * veh.air_density * veh.frontal_area * (speed_mps * speed_mps)
                + veh.mass * veh.gravity * veh.rolling_resistance)
    # f cos theta + sin theta as f / root + x / root (x = grade / 100, root = sqrt(1 + x^2)): what CasADi makes
    # of f (1 / root) + x / root, so that floats give its numbers
    x = grade_percent / 100.0
    root = sqrt(1.0 + x * x)
    return (0.5 * veh.drag_coefficient * veh.air_density * veh.frontal_area * (speed_mps * speed_mps)
            + veh.mass * veh.gravity * (veh.rolling_resistance / root + x / root))


def acceleration(p: HEVParams, speed_mps, engine_power_w, motor_power_w, grade_percent=None):
    """dv/dt = (eta_C P_e + P_m - F_r(v) v) / (M v), m/s^2  (eq. 4); F_r on the grade if one is given."""
    veh = p.vehicle
    wheel_power = veh.cvt_efficiency * engine_power_w + motor_power_w
    return (wheel_power - road_load_force(p, speed_mps, grade_percent) * speed_mps) / (veh.mass * speed_mps)


def cruise_wheel_power(p: HEVParams, speed_mps, grade_percent=None):
    """Power at the wheels that holds a constant speed, F_r(v) v, W (negative down a steep enough grade)."""
    return road_load_force(p, speed_mps, grade_percent) * speed_mps


# --- engine --------------------------------------------------------------------------------------------

def engine_efficiency(p: HEVParams, engine_power_w):
    """Best-BSFC-line efficiency, eq. (2) with P_e + P_0 (docs/model.md)."""
    e = p.engine
    x = engine_power_w + e.p0
    return e.eta_0 + e.k1 * sqrt(x) + e.k2 * x ** 0.25 + e.k3 * x ** (1.0 / 6.0)


def fuel_rate_w(p: HEVParams, engine_power_w):
    """Fuel chemical power P_e / eta_e(P_e), W (eq. 3 times c_g). Zero when the engine is off."""
    return engine_power_w / engine_efficiency(p, engine_power_w)


def fuel_rate_l_per_s(p: HEVParams, engine_power_w):
    """Volumetric fuel rate, l/s (eq. 3 divided by the density)."""
    return fuel_rate_w(p, engine_power_w) / p.fuel.energy_per_litre


def engine_speed_radps(p: HEVParams, engine_power_w):
    """Engine speed on the best-BSFC line (a documented choice, see config), rad/s."""
    e = p.engine
    return e.speed_at_zero_power + (e.speed_at_max_power - e.speed_at_zero_power) * (
        engine_power_w / e.power_max)


def cvt_ratio(p: HEVParams, speed_mps, engine_power_w):
    """i_C = w_e r_w / (i_0 v)  (eq. 5)."""
    veh = p.vehicle
    return engine_speed_radps(p, engine_power_w) * veh.wheel_radius / (veh.final_drive_ratio * speed_mps)


def engine_power_cap_w(p: HEVParams, speed_mps):
    """Largest engine power that keeps i_C <= i_C,max at this vehicle speed, W (may be negative)."""
    veh, e = p.vehicle, p.engine
    w_max = veh.cvt_ratio_max * veh.final_drive_ratio * speed_mps / veh.wheel_radius
    return (w_max - e.speed_at_zero_power) * e.power_max / (e.speed_at_max_power - e.speed_at_zero_power)


@lru_cache(maxsize=16)
def best_efficiency_point(p: HEVParams):
    """(power W, efficiency) of the sweet spot of the best-BSFC line, by a fine search and refinement."""
    grid = np.linspace(max(p.engine.power_min, 1.0), p.engine.power_max, 6001)
    i = int(np.argmax(engine_efficiency(p, grid)))
    lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]
    for _ in range(60):  # golden-section refinement of a unimodal peak
        a = hi - 0.618033988749895 * (hi - lo)
        b = lo + 0.618033988749895 * (hi - lo)
        if engine_efficiency(p, a) > engine_efficiency(p, b):
            hi = b
        else:
            lo = a
    power = 0.5 * (lo + hi)
    return float(power), float(engine_efficiency(p, power))


# --- motor / generator ---------------------------------------------------------------------------------

def motor_speed_radps(p: HEVParams, speed_mps):
    """w_m = i_m i_0 v / r_w  (eq. 9)."""
    veh = p.vehicle
    return veh.coupler_ratio * veh.final_drive_ratio * speed_mps / veh.wheel_radius


def motor_no_load_losses_w(p: HEVParams, motor_speed):
    """The machine's losses that do not depend on its torque (iron, windage, constant; config `motor`) at a
    motor speed (rad/s), before the fade-in at low torque and the loss scale, W."""
    m = p.motor
    cube = motor_speed * (motor_speed * motor_speed)
    return m.iron_loss_coeff * motor_speed + m.windage_loss_coeff * cube + m.constant_loss


def motor_losses_w(p: HEVParams, motor_speed, torque_abs):
    """Loss model of the machine (config `motor`), W, for a torque magnitude |T| >= 0."""
    m = p.motor
    no_load = motor_no_load_losses_w(p, motor_speed)
    return m.loss_scale * (m.copper_loss_coeff * (torque_abs * torque_abs)
                           + no_load * torque_abs / (torque_abs + m.loss_fade_torque))


def motor_loss_per_power(p: HEVParams, motor_speed, torque_abs):
    """The machine's losses over its power, losses / (|T| w), so that eta_m = 1 / (1 + this) (eq. 11)."""
    m = p.motor
    # written without dividing by |T|, so it stays finite at zero torque
    no_load = motor_no_load_losses_w(p, motor_speed)
    return m.loss_scale * (m.copper_loss_coeff * torque_abs / motor_speed
                           + no_load / ((torque_abs + m.loss_fade_torque) * motor_speed))


def motor_efficiency(p: HEVParams, motor_speed, torque_abs):
    """eta_m(w_m, |T_m|) in (0, 1], symmetric in torque (eq. 11)."""
    return 1.0 / (1.0 + motor_loss_per_power(p, motor_speed, torque_abs))


def battery_power_w(p: HEVParams, speed_mps, motor_power_w, charging: bool):
    """P_b from P_m: P_m eta_m when charging (eq. 7), P_m / eta_m when discharging (eq. 8), W; with
    eta_m = 1 / (1 + L), as P_m / (1 + L) and P_m (1 + L) (what CasADi makes of the products with eta_m).

    ``charging`` selects the phase's mode: True for P_m <= 0, False for P_m >= 0.
    """
    w = motor_speed_radps(p, speed_mps)
    torque_abs = (-motor_power_w if charging else motor_power_w) / w   # eq. (10)
    losses = 1.0 + motor_loss_per_power(p, w, torque_abs)
    return motor_power_w / losses if charging else motor_power_w * losses


def motor_power_for_battery_power(p: HEVParams, speed_mps, battery_power_w_, ops=FLOAT):
    """The inverse of :func:`battery_power_w` for one state: the motor power P_m at the wheels whose battery
    power is P_b (> 0 discharging, eq. 8; < 0 charging, eq. 7), W. Floats, or with ``ops`` a
    :class:`~.scalar.SXOps`, CasADi SX (the branches selected, the iteration unrolled).

    With a = s_l k_cu / w^2, b = s_l P_0(w) (the no-load losses) and F = T_fade w, eq. (11) gives
    P_b = x + a x^2 + b x / (x + F) for P_m = x >= 0, and P_b = -y / (1 + a y + b / (y + F)) for P_m = -y <= 0.
    Discharging, (P_b(x) - P_b) (x + F) is a cubic in x, increasing and convex for x >= 0: Newton's method from
    x = P_b (where it is >= 0) descends monotonically onto its one root. Charging, it is the quadratic
    (1 - a C) y^2 + (F - C - a C F) y - C (F + b) = 0 with C = -P_b; NaN if no finite generator power gives
    P_b (C >= 1 / a).
    """
    pb = ops.scalar(battery_power_w_)
    m = p.motor

    def inverse():
        w = ops.scalar(motor_speed_radps(p, speed_mps))
        a = m.loss_scale * m.copper_loss_coeff / (w * w)
        b = m.loss_scale * motor_no_load_losses_w(p, w)
        f = m.loss_fade_torque * w

        def generating():
            c = -pb
            qa, qb, qc = 1.0 - a * c, f - c - a * c * f, -c * (f + b)
            # the positive root, written without cancellation (qc < 0 < qa)
            return ops.select(qa <= 0.0, lambda: ops.nan, lambda: ops.select(
                qb >= 0.0, lambda: -(2.0 * -qc / (qb + ops.sqrt(qb * qb - 4.0 * qa * qc))),
                lambda: -((-qb + ops.sqrt(qb * qb - 4.0 * qa * qc)) / (2.0 * qa))))

        def newton_step(x):
            cubic = ((a * x + 1.0) * x - pb) * (x + f) + b * x
            slope = (2.0 * a * x + 1.0) * (x + f) + (a * x + 1.0) * x - pb + b
            step = cubic / slope
            x = x - step
            return x, ops.abs(step) <= 1e-13 * x

        return ops.select(pb < 0.0, generating, lambda: ops.iterate(pb, newton_step, 60))

    return ops.select(pb == 0.0, lambda: 0.0, inverse)


def battery_power_any_sign(p: HEVParams, speed_mps, motor_power_w, ops=FLOAT):
    """P_b for a motor power of either sign (eq. 7 where P_m < 0, eq. 8 elsewhere): for a float only the
    relation that applies is evaluated; NumPy inputs elementwise; with ``ops`` a :class:`~.scalar.SXOps`,
    CasADi expressions, both relations built and one selected (not for the NLP, whose phases know the sign)."""
    if ops.symbolic:
        return ops.where(motor_power_w < 0.0, battery_power_w(p, speed_mps, motor_power_w, True),
                         battery_power_w(p, speed_mps, motor_power_w, False))
    if isinstance(motor_power_w, float):            # the plant's hot path
        return float(battery_power_w(p, speed_mps, motor_power_w, motor_power_w < 0.0))
    motor_power_w = np.asarray(motor_power_w, dtype=float)
    charge = battery_power_w(p, speed_mps, np.minimum(motor_power_w, 0.0), True)
    discharge = battery_power_w(p, speed_mps, np.maximum(motor_power_w, 0.0), False)
    return np.where(motor_power_w < 0.0, charge, discharge)


# --- battery -------------------------------------------------------------------------------------------

def battery_current_a(p: HEVParams, battery_power_w_):
    """I = (V_oc - sqrt(V_oc^2 - 4 P_b R)) / (2 R), A, in the form 2 P_b / (V_oc + sqrt(...)).

    The rewritten form is exact, has no cancellation at small P_b and holds for R = 0 (ideal battery).
    """
    b = p.battery
    voc = b.open_circuit_voltage
    return 2.0 * battery_power_w_ / (voc + sqrt(voc ** 2 - 4.0 * battery_power_w_ * b.internal_resistance))


def soc_rate(p: HEVParams, battery_power_w_):
    """dSOC/dt = -I / Q, 1/s  (eq. 6 / eq. 20; eq. 15 drops the 2)."""
    return -battery_current_a(p, battery_power_w_) / p.battery.charge_capacity


def battery_power_limit_w(p: HEVParams) -> float:
    """Discharge power limit: the pack's rating, kept inside the sqrt domain of eq. (6)."""
    b = p.battery
    if b.internal_resistance > 0:
        return min(b.power_max, 0.95 * b.open_circuit_voltage ** 2 / (4.0 * b.internal_resistance))
    return b.power_max


def motor_power_limit_w(p: HEVParams, speed_mps):
    """Magnitude limit of P_m from the torque limit (|T_m| <= T_max, eq. 12): T_max w_m, W."""
    return p.motor.torque_max * motor_speed_radps(p, speed_mps)


# --- fuel per distance -----------------------------------------------------------------------------------

def l_per_100km(fuel_l, distance_m):
    """Fuel volume over a distance, in l/100 km (eq. 1)."""
    return fuel_l / distance_m * 1.0e5


def constant_speed_fuel(p: HEVParams, speed_mps):
    """Constant-speed baseline (CS), engine only: (engine power W, l/100 km)."""
    engine_power = cruise_wheel_power(p, speed_mps) / p.vehicle.cvt_efficiency
    return engine_power, l_per_100km(fuel_rate_l_per_s(p, engine_power), speed_mps)
