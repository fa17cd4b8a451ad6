"""Vehicle parameters: loaded from a YAML file whose every entry carries a value, a unit and a source.

The file format is ``group: {name: {value: ..., unit: ..., source: ...}}`` (see ``config/vehicle.yaml``).
Values are stored here in SI units (W, m, s, kg, V, ohm, C); the battery energy capacity is given in kWh in
the file and converted to a charge capacity in coulombs (``Q = C / V_oc``, MODEL.md).
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass, field

import yaml

PACKAGE_DIR = os.path.dirname(os.path.abspath(__file__))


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
    except Exception:  # noqa: BLE001 - no ament index outside a ROS environment
        pass
    for path in candidates:
        if os.path.isfile(path):
            return path
    raise FileNotFoundError('vehicle.yaml not found; pass an explicit config path')


@dataclass(frozen=True)
class Vehicle:
    mass: float                  # kg
    drag_coefficient: float      # -
    frontal_area: float          # m^2
    air_density: float           # kg/m^3
    rolling_resistance: float    # -
    gravity: float               # m/s^2
    wheel_radius: float          # m
    final_drive_ratio: float     # -
    coupler_ratio: float         # -
    cvt_efficiency: float        # -
    cvt_ratio_min: float         # -
    cvt_ratio_max: float         # -
    min_speed: float             # m/s


@dataclass(frozen=True)
class Engine:
    eta_0: float
    k1: float
    k2: float
    k3: float
    p0: float                    # W
    power_min: float             # W
    power_max: float             # W
    speed_at_zero_power: float   # rad/s, best-BSFC line
    speed_at_max_power: float    # rad/s, best-BSFC line


@dataclass(frozen=True)
class Fuel:
    lower_heating_value: float   # J/kg
    density: float               # kg/l

    @property
    def energy_per_litre(self) -> float:
        """Volumetric heating value c_g * rho, J/l."""
        return self.lower_heating_value * self.density


@dataclass(frozen=True)
class Battery:
    open_circuit_voltage: float  # V
    internal_resistance: float   # ohm
    energy_capacity: float       # kWh
    power_max: float             # W
    soc_min: float               # -
    soc_max: float               # -

    @property
    def charge_capacity(self) -> float:
        """Q in coulombs: energy capacity (kWh) / V_oc."""
        return self.energy_capacity * 3.6e6 / self.open_circuit_voltage


@dataclass(frozen=True)
class Motor:
    speed_max: float             # rad/s
    torque_max: float            # N m
    power_max: float             # W
    copper_loss_coeff: float     # W/(N m)^2
    iron_loss_coeff: float       # W s/rad
    windage_loss_coeff: float    # W s^3/rad^3
    constant_loss: float         # W
    loss_fade_torque: float      # N m
    loss_scale: float            # -


@dataclass(frozen=True)
class HEVParams:
    """All plant parameters, SI units. Immutable; use :meth:`replace` for variants."""

    vehicle: Vehicle
    engine: Engine
    fuel: Fuel
    battery: Battery
    motor: Motor
    source_path: str = field(default='', compare=False)

    @property
    def max_speed(self) -> float:
        """Highest vehicle speed allowed by the motor-speed limit (eq. 9), m/s."""
        v = self.vehicle
        return self.motor.speed_max * v.wheel_radius / (v.coupler_ratio * v.final_drive_ratio)

    def replace(self, **groups) -> 'HEVParams':
        """Copy with some fields changed: ``replace(battery={'internal_resistance': 0.0})``."""
        changes = {}
        for name, updates in groups.items():
            changes[name] = dataclasses.replace(getattr(self, name), **updates)
        return dataclasses.replace(self, **changes)

    def ideal_conversion(self) -> 'HEVParams':
        """The 'ideal' battery and motor of paper Section IV-C: 100 % efficient (no losses, R_int = 0)."""
        return self.replace(battery={'internal_resistance': 0.0}, motor={'loss_scale': 0.0})


_GROUPS = {'vehicle': Vehicle, 'engine': Engine, 'fuel': Fuel, 'battery': Battery, 'motor': Motor}


def load_params(path: str | None = None) -> HEVParams:
    """Load and validate a vehicle file.

    Raises ``ValueError`` naming the offending key on bad content (including YAML syntax errors), and
    ``OSError`` if the file cannot be read.
    """
    path = path or default_config_path()
    with open(path, encoding='utf-8') as stream:
        try:
            raw = yaml.safe_load(stream)
        except yaml.YAMLError as exc:
            raise ValueError(f'{path}: not valid YAML: {str(exc).splitlines()[0]}') from None
    if not isinstance(raw, dict):
        raise ValueError(f'{path}: expected a mapping of parameter groups')
    groups = {}
    for name, cls in _GROUPS.items():
        entries = raw.get(name)
        if not isinstance(entries, dict):
            raise ValueError(f'{path}: missing group {name!r}')
        values = {}
        for fld in dataclasses.fields(cls):
            entry = entries.get(fld.name)
            if entry is None:
                raise ValueError(f'{path}: missing {name}.{fld.name}')
            value = entry.get('value') if isinstance(entry, dict) else entry
            try:
                value = float(value)
            except (TypeError, ValueError):
                raise ValueError(f'{path}: {name}.{fld.name} is not a number: {value!r}') from None
            if not math.isfinite(value):
                raise ValueError(f'{path}: {name}.{fld.name} is not finite')
            values[fld.name] = value
        groups[name] = cls(**values)
    params = HEVParams(**groups, source_path=os.path.abspath(path))
    _validate(params, path)
    return params


def _validate(p: HEVParams, path: str) -> None:
    positive = {
        'vehicle.mass': p.vehicle.mass, 'vehicle.wheel_radius': p.vehicle.wheel_radius,
        'vehicle.final_drive_ratio': p.vehicle.final_drive_ratio,
        'vehicle.coupler_ratio': p.vehicle.coupler_ratio, 'vehicle.min_speed': p.vehicle.min_speed,
        'engine.power_max': p.engine.power_max, 'fuel.lower_heating_value': p.fuel.lower_heating_value,
        'fuel.density': p.fuel.density, 'battery.open_circuit_voltage': p.battery.open_circuit_voltage,
        'battery.energy_capacity': p.battery.energy_capacity, 'battery.power_max': p.battery.power_max,
        'motor.speed_max': p.motor.speed_max, 'motor.torque_max': p.motor.torque_max,
        'motor.power_max': p.motor.power_max, 'motor.loss_fade_torque': p.motor.loss_fade_torque,
    }
    for key, value in positive.items():
        if value <= 0:
            raise ValueError(f'{path}: {key} must be > 0, got {value}')
    if not 0 < p.vehicle.cvt_efficiency <= 1:
        raise ValueError(f'{path}: vehicle.cvt_efficiency must be in (0, 1]')
    if not 0 <= p.battery.soc_min < p.battery.soc_max <= 1:
        raise ValueError(f'{path}: need 0 <= battery.soc_min < battery.soc_max <= 1')
    if p.battery.internal_resistance < 0 or p.motor.loss_scale < 0:
        raise ValueError(f'{path}: battery.internal_resistance and motor.loss_scale must be >= 0')
    if not p.vehicle.cvt_ratio_min < p.vehicle.cvt_ratio_max:
        raise ValueError(f'{path}: need vehicle.cvt_ratio_min < vehicle.cvt_ratio_max')
