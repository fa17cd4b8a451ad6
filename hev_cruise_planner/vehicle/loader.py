"""Vehicle files: read a YAML file whose every entry carries a value, a unit and a source, and check it.

The file format is ``group: {name: {value: ..., unit: ..., source: ...}}`` (see ``config/vehicle.yaml``).
Every entry's ``unit`` is checked against the unit :data:`~.params.UNITS` expects, and the loaded vehicle is
checked for physical sense before anything is built from it (:func:`check_physics`).
"""

from __future__ import annotations

import dataclasses
import math
import os

import numpy as np
import yaml

from . import model, pulse_cycles
from .params import GROUPS, UNITS, HEVParams

PACKAGE_DIR = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))   # hev_cruise_planner/


def default_config_path() -> str:
    """Path of the bundled vehicle file (source tree, wheel or colcon install)."""
    candidates = [
        os.path.join(PACKAGE_DIR, 'config', 'vehicle.yaml'),  # installed with package data
        os.path.join(os.path.dirname(PACKAGE_DIR), 'config', 'vehicle.yaml'),  # source tree
    ]
    try:  # colcon / ament install: share/hev_cruise_planner/config
        from ament_index_python.packages import get_package_share_directory
        candidates.append(os.path.join(get_package_share_directory('hev_cruise_planner'),
                                       'config', 'vehicle.yaml'))
    except (ImportError, LookupError, OSError):
        pass   # no ament_index_python, package not in the index, or AMENT_PREFIX_PATH unset: not a ROS install
    for path in candidates:
        if os.path.isfile(path):
            return path
    raise FileNotFoundError('vehicle.yaml not found; pass an explicit config path')


def load_params(path: str | None = None) -> HEVParams:
    """Load and check a vehicle file (default: the bundled one).

    Raises ``ValueError`` with a one-line reason naming the file and the offending key for anything that
    is wrong: an unreadable file, YAML syntax, a missing group or entry, a value that is not a finite number,
    a unit other than :data:`UNITS` gives, a value out of its range, or a vehicle without physical sense.
    """
    path = path or default_config_path()
    try:
        with open(path, encoding='utf-8') as stream:
            raw = yaml.safe_load(stream)
    except yaml.YAMLError as exc:
        raise ValueError(f'{path}: not valid YAML: {str(exc).splitlines()[0]}') from None
    except (OSError, UnicodeDecodeError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) else exc
        raise ValueError(f'{path}: cannot read the vehicle file: {reason}') from None
    if not isinstance(raw, dict):
        raise ValueError(f'{path}: expected a mapping of parameter groups')
    groups = {name: cls(**_group_values(raw, name, cls, path)) for name, cls in GROUPS.items()}
    params = HEVParams(**groups, source_path=os.path.abspath(path))
    _check_ranges(params, path)
    check_physics(params, path)
    return params


def _group_values(raw: dict, name: str, cls, path: str) -> dict:
    entries = raw.get(name)
    if not isinstance(entries, dict):
        raise ValueError(f'{path}: missing group {name!r} (a mapping of entries)')
    values = {}
    for fld in dataclasses.fields(cls):
        key = f'{name}.{fld.name}'
        entry = entries.get(fld.name)
        if entry is None:
            raise ValueError(f'{path}: missing {key}')
        if isinstance(entry, dict):
            value = entry.get('value')
            unit = entry.get('unit')
            expected = UNITS[name][fld.name]
            if unit is not None and str(unit).strip() != expected:
                raise ValueError(f'{path}: {key} is given in {unit!r}, but must be in {expected!r}')
        else:
            value = entry
        if isinstance(value, bool) or not isinstance(value, (int, float, str)):
            raise ValueError(f'{path}: {key} is not a number: {value!r}')
        try:
            value = float(value)
        except ValueError:
            raise ValueError(f'{path}: {key} is not a number: {value!r}') from None
        if not math.isfinite(value):
            raise ValueError(f'{path}: {key} is not finite')
        values[fld.name] = value
    return values


def _check_ranges(p: HEVParams, path: str) -> None:
    positive = {
        'vehicle.mass': p.vehicle.mass, 'vehicle.frontal_area': p.vehicle.frontal_area,
        'vehicle.air_density': p.vehicle.air_density, 'vehicle.gravity': p.vehicle.gravity,
        'vehicle.wheel_radius': p.vehicle.wheel_radius, 'vehicle.final_drive_ratio': p.vehicle.final_drive_ratio,
        'vehicle.coupler_ratio': p.vehicle.coupler_ratio, 'vehicle.min_speed': p.vehicle.min_speed,
        'vehicle.cvt_ratio_min': p.vehicle.cvt_ratio_min,
        'engine.power_max': p.engine.power_max, 'engine.speed_at_zero_power': p.engine.speed_at_zero_power,
        'fuel.lower_heating_value': p.fuel.lower_heating_value,
        'fuel.density': p.fuel.density, 'battery.open_circuit_voltage': p.battery.open_circuit_voltage,
        'battery.energy_capacity': p.battery.energy_capacity, 'battery.power_max': p.battery.power_max,
        'motor.speed_max': p.motor.speed_max, 'motor.torque_max': p.motor.torque_max,
        'motor.power_max': p.motor.power_max, 'motor.loss_fade_torque': p.motor.loss_fade_torque,
    }
    for key, value in positive.items():
        if value <= 0:
            raise ValueError(f'{path}: {key} must be > 0, got {value}')
    non_negative = {
        'vehicle.drag_coefficient': p.vehicle.drag_coefficient,
        'vehicle.rolling_resistance': p.vehicle.rolling_resistance, 'engine.p0': p.engine.p0,
        'engine.power_min': p.engine.power_min, 'battery.internal_resistance': p.battery.internal_resistance,
        'motor.copper_loss_coeff': p.motor.copper_loss_coeff, 'motor.iron_loss_coeff': p.motor.iron_loss_coeff,
        'motor.windage_loss_coeff': p.motor.windage_loss_coeff, 'motor.constant_loss': p.motor.constant_loss,
        'motor.loss_scale': p.motor.loss_scale,
    }
    for key, value in non_negative.items():
        if value < 0:
            raise ValueError(f'{path}: {key} must be >= 0, got {value}')
    if not 0 < p.vehicle.cvt_efficiency <= 1:
        raise ValueError(f'{path}: vehicle.cvt_efficiency must be in (0, 1], got {p.vehicle.cvt_efficiency}')
    if not 0 <= p.battery.soc_min < p.battery.soc_max <= 1:
        raise ValueError(f'{path}: need 0 <= battery.soc_min < battery.soc_max <= 1 (fractions, not per cent)')
    if not p.vehicle.cvt_ratio_min < p.vehicle.cvt_ratio_max:
        raise ValueError(f'{path}: need vehicle.cvt_ratio_min < vehicle.cvt_ratio_max')
    if not p.engine.power_min < p.engine.power_max:
        raise ValueError(f'{path}: need engine.power_min < engine.power_max')
    if not p.engine.speed_at_zero_power < p.engine.speed_at_max_power:
        raise ValueError(f'{path}: need engine.speed_at_zero_power < engine.speed_at_max_power '
                         '(the engine speed rises along the best-BSFC line)')


def check_physics(p: HEVParams, path: str = '') -> None:
    """ValueError unless the vehicle makes physical sense, so that nothing built from it can fail later.

    The engine efficiency of eq. (2) is a real number in (0, 1] on the whole power range; the motor map is
    an efficiency in (0, 1] wherever the machine can run; the vehicle can hold some speed with the engine
    alone (:func:`~hev_cruise_planner.vehicle.pulse_cycles.cruise_speed_range_mps`).
    """
    where = f'{path}: ' if path else ''
    power = np.linspace(p.engine.power_min, p.engine.power_max, 601)
    with np.errstate(all='ignore'):
        eta_e = model.engine_efficiency(p, power)
    if not (np.all(np.isfinite(eta_e)) and np.all(eta_e > 0) and np.all(eta_e <= 1)):
        bad = power[~(np.isfinite(eta_e) & (eta_e > 0) & (eta_e <= 1))][0]
        raise ValueError(f'{where}the engine efficiency (eq. 2: eta_0, k1..k3, p0) is not in (0, 1] at '
                         f'{bad:.0f} W; check the engine coefficients')
    w = np.linspace(p.motor.speed_max / 200.0, p.motor.speed_max, 60)[:, None]
    torque = np.linspace(p.motor.torque_max / 200.0, p.motor.torque_max, 60)[None, :]
    with np.errstate(all='ignore'):
        eta_m = model.motor_efficiency(p, w, torque)
    if not (np.all(np.isfinite(eta_m)) and np.all(eta_m > 0) and np.all(eta_m <= 1)):
        raise ValueError(f'{where}the motor efficiency map is not in (0, 1] over the machine\'s speed and torque '
                         'range; check the motor loss coefficients')
    try:
        pulse_cycles.cruise_speed_range_mps(p)
    except ValueError as exc:
        raise ValueError(f'{where}{exc}') from None
