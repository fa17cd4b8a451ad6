"""The plant of paper Section II with the corrections of docs/model.md, and the vehicle file."""

import os

import numpy as np
import pytest

from hev_cruise_planner.study.plotting import motor_map_grid
from hev_cruise_planner.vehicle import model
from hev_cruise_planner.vehicle.loader import load_params


def test_engine_fit_with_corrected_p0_sign(params):
    # docs/model.md: with P_e + P_0 the published coefficients give about 18.5 kW at 37.7 % and eta_e(0) ~ 6.4 %
    power, eta = model.best_efficiency_point(params)
    assert power == pytest.approx(18513, abs=5)
    assert eta == pytest.approx(0.37715, abs=5e-5)
    assert model.engine_efficiency(params, 0.0) == pytest.approx(0.0637, abs=5e-4)
    assert model.fuel_rate_w(params, 0.0) == 0.0          # fuel goes smoothly to zero with the engine


def test_constant_speed_figures(params):
    # The CS baseline follows from Table I and 33.35 MJ/l alone: 4.30 l/100 km at 20 km/h (paper: 4.30)
    power, fuel = model.constant_speed_fuel(params, 20 / 3.6)
    assert power == pytest.approx(1429.5, abs=0.5)         # "about 1.4 kW" (the paper's CS figures)
    assert fuel == pytest.approx(4.30, abs=0.005)          # the paper's rounding
    # 60 km/h: 6.27 kW from Table I road load (the paper prints 6.13 kW; see docs)
    assert model.constant_speed_fuel(params, 60 / 3.6)[0] == pytest.approx(6268, abs=1)


def test_battery_current_matches_eq_6(params):
    b = params.battery
    for pb in (-20e3, -1e3, 0.0, 5e3, 20e3):
        eq6 = (b.open_circuit_voltage - np.sqrt(b.open_circuit_voltage ** 2 - 4 * pb * b.internal_resistance)) / (
            2 * b.internal_resistance)
        assert model.battery_current_a(params, pb) == pytest.approx(eq6, rel=1e-12, abs=1e-12)
    # charge capacity: 1.35 kWh / 201.6 V in coulombs
    assert b.charge_capacity == pytest.approx(1.35e3 * 3600 / 201.6)


def test_battery_power_relations_eqs_7_8(params):
    v = 60 / 3.6
    w = model.motor_speed_radps(params, v)
    for pm in (2e3, 10e3):
        eta = model.motor_efficiency(params, w, pm / w)
        assert model.battery_power_w(params, v, pm, False) == pytest.approx(pm / eta)     # eq. (8)
        assert model.battery_power_w(params, v, -pm, True) == pytest.approx(-pm * eta)    # eq. (7)
    assert model.battery_power_w(params, v, 0.0, True) == 0.0    # battery unused -> SOC constant
    assert model.battery_power_w(params, v, 0.0, False) == 0.0


def test_motor_power_for_battery_power_inverts_eqs_7_8(params):
    """The closed-form inverse the plant's battery limits use: P_b(P_m(P_b)) = P_b to rounding, on both sides
    of zero, at every speed, with and without doubled losses; and no generator power beyond what it can give."""
    from scipy.optimize import brentq
    for p in (params, params.replace(motor={'loss_scale': 2.0})):
        for v in np.linspace(1.5, p.max_speed, 25):
            # charging: P_b = -y / (1 + a y + b / (y + F)) stays above -1 / a however hard the generator is driven
            ceiling = float(model.motor_speed_radps(p, v)) ** 2 / (p.motor.loss_scale * p.motor.copper_loss_coeff)
            for pb in (-60e3, -20e3, -500.0, -1.0, 1.0, 500.0, 20e3, 60e3):
                x = model.motor_power_for_battery_power(p, v, pb)
                if -pb >= ceiling:
                    assert np.isnan(x)
                    continue
                assert np.sign(x) == np.sign(pb)
                assert float(model.battery_power_w(p, v, x, x < 0)) == pytest.approx(pb, rel=1e-13)
                lo, hi = (0.0, 2 * x) if pb > 0 else (10 * x, 0.0)
                root = brentq(lambda y: float(model.battery_power_w(p, v, y, y < 0)) - pb, lo, hi, xtol=1e-9)
                assert x == pytest.approx(root, abs=1e-8)
    assert model.motor_power_for_battery_power(params, 20.0, 0.0) == 0.0


def test_motor_map_looks_like_a_real_machine(params):
    W, T, eta = motor_map_grid(params)
    peak = np.nanmax(eta)
    assert 0.90 <= peak <= 0.97                                       # peak in the 90s
    w_peak = W[np.nanargmax(eta) // W.shape[1], np.nanargmax(eta) % W.shape[1]]
    assert 300 < w_peak < 900                                         # at mid speed
    mid = model.motor_efficiency(params, 600.0, 40.0)
    assert model.motor_efficiency(params, 600.0, 2.0) < mid - 0.15    # lower at low torque
    assert model.motor_efficiency(params, 60.0, 40.0) < mid - 0.08    # lower at low speed
    # eq. (11): the generator map is the motor map
    w = model.motor_speed_radps(params, 10.0)
    assert model.battery_power_any_sign(params, 10.0, -3e3) == pytest.approx(
        -3e3 * model.motor_efficiency(params, w, 3e3 / w))


def test_ideal_conversion_is_lossless(params):
    ideal = params.ideal_conversion()
    v = 20 / 3.6
    assert model.battery_power_w(ideal, v, 5e3, False) == pytest.approx(5e3)
    assert model.battery_current_a(ideal, 5e3) == pytest.approx(5e3 / ideal.battery.open_circuit_voltage)


def test_dynamics_balance_at_cruise(params):
    v = 30 / 3.6
    power, _ = model.constant_speed_fuel(params, v)
    assert model.acceleration(params, v, power, 0.0) == pytest.approx(0.0, abs=1e-12)
    assert params.max_speed * 3.6 == pytest.approx(142.9, abs=0.05)    # w_m <= 1200 rad/s


def test_config_entries_all_have_unit_and_source():
    import yaml
    path = os.path.join(os.path.dirname(__file__), '..', 'config', 'vehicle.yaml')
    with open(path) as fh:
        raw = yaml.safe_load(fh)
    for group in ('vehicle', 'engine', 'fuel', 'battery', 'motor'):
        for name, entry in raw[group].items():
            assert {'value', 'unit', 'source'} <= set(entry), f'{group}.{name}'


@pytest.mark.parametrize('mutate, message', [
    (lambda raw: raw['vehicle'].pop('mass'), 'missing vehicle.mass'),
    (lambda raw: raw['battery']['soc_min'].update(value=0.9), 'soc_min'),
    (lambda raw: raw['engine']['power_max'].update(value='lots'), 'not a number'),
    (lambda raw: raw['motor']['torque_max'].update(value=-1), 'must be > 0'),
])
def test_bad_vehicle_file_is_rejected_with_the_key(tmp_path, mutate, message):
    import yaml
    src = os.path.join(os.path.dirname(__file__), '..', 'config', 'vehicle.yaml')
    with open(src) as fh:
        raw = yaml.safe_load(fh)
    mutate(raw)
    bad = tmp_path / 'bad.yaml'
    bad.write_text(yaml.safe_dump(raw))
    with pytest.raises(ValueError, match=message):
        load_params(str(bad))


def test_params_hash_is_kept_and_travels_safely(params):
    """HEVParams hashes once (it keys many caches); equal values hash equal, also after pickling (the
    cached hash is not carried to another process), and a changed value is another key."""
    import pickle
    h = hash(params)
    assert hash(params) == h
    copy = pickle.loads(pickle.dumps(params))
    assert '_hash' not in copy.__dict__ and copy == params and hash(copy) == h
    other = params.replace(battery={'internal_resistance': 0.0})
    assert other != params and hash(other) != h
    assert {params: 1}[copy] == 1
