"""The plant: RK4 against an independent tight integration, the physical limits, bad input."""

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from hev_cruise_planner.sim.plant import (
    PlantError,
    VehiclePlant,
    engine_power_limit_w,
    motor_power_limits,
    motor_power_limits_w,
)
from hev_cruise_planner.vehicle import model
from hev_cruise_planner.vehicle.road import GradeProfile, rolling_hills
from hev_cruise_planner.vehicle.scalar import SXOps

KMH = 1 / 3.6


def reference(params, road, y0, pe, pm, duration, mass_error_percent=0.0):
    """DOP853 at rtol 1e-13 and steps of at most 0.02 s with a pure-NumPy right-hand side (no code shared with
    the plant's RK4). On the sampled hills (a kink every 10 m) rtol 1e-12 with free steps erred by 4.5e-7 m
    after 30 s, half the margin of the tolerance below; with these settings it is within 1e-9 m of 0.005 s."""
    p = params.replace(vehicle={'mass': params.vehicle.mass * (1 + mass_error_percent / 100)})

    def rhs(t, y):
        s, v, _soc = y
        pb = model.battery_power_any_sign(p, v, pm)
        return [v, model.acceleration(p, v, pe, pm, road.grade_percent(s)), model.soc_rate(p, float(pb))]

    sol = solve_ivp(rhs, (0.0, duration), y0, method='DOP853', rtol=1e-13, atol=[1e-9, 1e-12, 1e-15],
                    max_step=0.02)
    assert sol.success
    return sol.y[:, -1]


CASES = [(25e3, 5e3, 5.0, 50 * KMH, 30.0), (0.0, -3e3, -5.0, 80 * KMH, 20.0), (9e3, 0.0, 0.0, 50 * KMH, 60.0)]
ROADS = {  # road -> tolerances (speed m/s, distance m, SOC): a sampled road has kinks every 10 m
    'constant 3 %': (GradeProfile.constant(3.0), (2e-11, 5e-9, 1e-13)),
    'hills +-4 % every 800 m': (rolling_hills(4.0, 800.0, 5000.0), (1e-6, 1e-5, 1e-10)),
}


@pytest.mark.parametrize('road_name', ROADS)
@pytest.mark.parametrize('pe, pm, mass_error, v0, duration', CASES)
def test_rk4_matches_a_tight_reference(params, road_name, pe, pm, mass_error, v0, duration):
    road, (tol_v, tol_s, tol_soc) = ROADS[road_name]
    soc0 = 0.55
    plant = VehiclePlant(params, v0, soc0, road=road, mass_error_percent=mass_error)
    for _ in range(int(round(duration / 0.1))):
        applied = plant.step(pe, pm, 0.1)
        assert applied.engine_power_w == pe and applied.motor_power_w == pm and applied.brake_power_w == 0.0
    s, v, soc = reference(params, road, [0.0, v0, soc0], pe, pm, duration, mass_error)
    st = plant.state
    assert abs(st.speed_mps - v) < tol_v and abs(st.distance_m - s) < tol_s and abs(st.soc - soc) < tol_soc
    assert st.t_s == pytest.approx(duration)
    assert st.fuel_l == pytest.approx(float(model.fuel_rate_l_per_s(params, pe)) * duration, rel=1e-12)


def test_engine_limits_cvt_cap_and_no_negative_power(params):
    v = 8 * KMH                                       # the CVT-ratio cap binds at low speed
    cap = float(model.engine_power_cap_w(params, v))
    assert 0 < cap < params.engine.power_max and engine_power_limit_w(params, v) == cap
    plant = VehiclePlant(params, v, 0.5)
    applied = plant.step(60e3, 0.0, 0.1)
    assert applied.engine_power_w == pytest.approx(cap) and applied.engine_limit_w == pytest.approx(cap)
    applied = VehiclePlant(params, 60 * KMH, 0.5).step(1e6, 0.0, 0.1)
    assert applied.engine_power_w == params.engine.power_max
    applied = VehiclePlant(params, 60 * KMH, 0.5).step(-5e3, 0.0, 0.1)
    assert applied.engine_power_w == 0.0
    fuel = VehiclePlant(params, 60 * KMH, 0.5)
    fuel.step(-5e3, 0.0, 0.1)
    assert fuel.state.fuel_l == 0.0


def test_motor_and_battery_limits_and_the_friction_brake(params):
    v = 60 * KMH
    lo, hi = motor_power_limits_w(params, v, 0.5)
    machine = min(float(model.motor_power_limit_w(params, v)), params.motor.power_max)
    assert -machine <= lo < 0 < hi <= machine
    # the battery power at the limits is within the pack's limit (the one that binds here)
    limit = model.battery_power_limit_w(params)
    assert abs(model.battery_power_w(params, v, hi, False)) <= limit * (1 + 1e-9)
    assert abs(model.battery_power_w(params, v, lo, True)) <= limit * (1 + 1e-9)
    assert hi < machine and model.battery_power_w(params, v, hi, False) == pytest.approx(limit, rel=1e-6)
    plant = VehiclePlant(params, v, 0.5)
    applied = plant.step(0.0, 1e6, 0.1)
    assert applied.motor_power_w == pytest.approx(hi) and applied.brake_power_w == 0.0   # no brake when driving
    applied = plant.step(0.0, -50e3, 0.1)
    assert applied.motor_power_w == pytest.approx(applied.motor_min_w)
    assert applied.brake_power_w == pytest.approx(-50e3 - applied.motor_min_w) and applied.brake_power_w < 0
    assert applied.wheel_power_w == pytest.approx(-50e3)                              # braking is honoured
    # above the motor's speed limit the machine gives nothing
    assert motor_power_limits_w(params, params.max_speed * 1.01, 0.5) == (0.0, 0.0)
    # memoised for the last few states, whatever kind of number the state comes as
    assert motor_power_limits_w(params, np.float64(v), np.array(0.5)) == (lo, hi)
    assert motor_power_limits_w(params, v, 0.5, 1.0) == motor_power_limits_w(params, np.array(v), 0.5, 1)


def test_the_limits_on_casadi_sx_are_the_floats_to_the_last_bit(params):
    """motor_power_limits traced into CasADi SX (what the compiled hold runs) gives the float path's limits to the
    last bit, also within a step's reach of an SOC limit, where the current limit binds (CasADi folds a product
    into the next constant factor: the headroom's current is a quotient so that the two agree)."""
    b = params.battery
    ops = SXOps()
    v, soc = ca.SX.sym('v'), ca.SX.sym('soc')
    rng = np.random.default_rng(5)
    for dt in (0.1, 0.25, 1.0):
        limits = ca.Function('limits', [v, soc], list(motor_power_limits(params, v, soc, dt, ops)))
        for _ in range(100):
            speed = rng.uniform(5, 40)
            state = float(rng.choice([rng.uniform(b.soc_min, b.soc_max), b.soc_max - rng.uniform(0, 2e-3),
                                      b.soc_min + rng.uniform(0, 2e-3)]))
            traced = [float(x) for x in limits(speed, state)]
            assert traced == list(motor_power_limits(params, speed, state, dt)), (dt, speed, state)


def test_soc_limits_are_never_crossed(params):
    b = params.battery
    v = 60 * KMH
    assert motor_power_limits_w(params, v, b.soc_min)[1] == 0.0
    assert motor_power_limits_w(params, v, b.soc_max)[0] == 0.0
    low = VehiclePlant(params, v, b.soc_min + 0.002)
    for _ in range(100):                              # full discharge for 10 s: would take 2 points
        low.step(10e3, 30e3, 0.1)
        assert low.state.soc >= b.soc_min
    assert low.state.soc == pytest.approx(b.soc_min, abs=1e-6)
    high = VehiclePlant(params, v, b.soc_max - 0.001, road=GradeProfile.constant(-8.0))
    braked = []
    for _ in range(200):                              # 20 s of regeneration down an 8 % slope
        braked.append(high.step(0.0, -10e3, 0.1).brake_power_w)
        assert high.state.soc <= b.soc_max
    assert high.state.soc == pytest.approx(b.soc_max, abs=1e-6)
    assert braked[0] == 0.0 and braked[-1] == -10e3   # the brake takes over once the battery is full


def test_heavier_plant_coasts_longer_as_the_model_says(params):
    v = 80 * KMH
    nominal, heavy = VehiclePlant(params, v, 0.5), VehiclePlant(params, v, 0.5, mass_error_percent=10.0)
    nominal.step(0.0, 0.0, 0.01)
    heavy.step(0.0, 0.0, 0.01)
    heavier = params.replace(vehicle={'mass': params.vehicle.mass * 1.1})
    assert (heavy.state.speed_mps - v) / 0.01 == pytest.approx(model.acceleration(heavier, v, 0.0, 0.0), rel=1e-3)
    assert heavy.state.speed_mps > nominal.state.speed_mps        # less aero deceleration per kg
    assert heavy.true_params.vehicle.mass == pytest.approx(1.1 * params.vehicle.mass)


def test_uphill_slows_and_downhill_speeds_up(params):
    v = 60 * KMH
    power = model.constant_speed_fuel(params, v)[0]
    up = VehiclePlant(params, v, 0.5, road=GradeProfile.constant(3.0))
    down = VehiclePlant(params, v, 0.5, road=GradeProfile.constant(-3.0))
    flat = VehiclePlant(params, v, 0.5)
    for plant in (up, down, flat):
        plant.step(power, 0.0, 1.0)
    assert up.state.speed_mps < v < down.state.speed_mps and flat.state.speed_mps == pytest.approx(v, abs=1e-12)


def test_bad_commands_change_nothing_and_a_stall_is_a_plant_error(params):
    plant = VehiclePlant(params, 30 * KMH, 0.5)
    before = vars(plant.state).copy()
    for args in ((float('nan'), 0.0, 0.1), (0.0, float('inf'), 0.1), (0.0, 0.0, 0.0), (0.0, 0.0, -1.0),
                 ('x', 0.0, 0.1)):
        with pytest.raises(ValueError):
            plant.step(*args)
        assert vars(plant.state) == before
    for kwargs in (dict(speed_mps=0.5, soc=0.5), dict(speed_mps=10.0, soc=0.9), dict(speed_mps=float('nan'), soc=0.5),
                   dict(speed_mps=10.0, soc=0.5, mass_error_percent=80.0)):
        with pytest.raises(ValueError):
            VehiclePlant(params, **kwargs)
    steep = VehiclePlant(params, 5 * KMH, 0.5, road=GradeProfile.constant(30.0))
    with pytest.raises(PlantError, match='minimum'):
        for _ in range(100):
            steep.step(0.0, 0.0, 0.1)
