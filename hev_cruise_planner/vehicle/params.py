"""Vehicle parameters: the groups of a vehicle file as frozen dataclasses, in SI units.

Values are stored in SI units (W, m, s, kg, V, ohm, C); the battery energy capacity is given in kWh in
the file and converted to a charge capacity in coulombs (``Q = C / V_oc``, docs/model.md). :data:`UNITS`
names the unit each file entry must carry. Reading and checking a file: :mod:`.loader`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field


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

    def __hash__(self) -> int:
        # the key of many caches (the mechanism's cycles, the simulation's functions); hashing the five
        # groups at every lookup was 5 % of a warm re-plan, so the immutable value is hashed once
        h = self.__dict__.get('_hash')
        if h is None:
            h = hash((self.vehicle, self.engine, self.fuel, self.battery, self.motor))
            object.__setattr__(self, '_hash', h)
        return h

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state.pop('_hash', None)        # recomputed where it is unpickled
        return state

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


GROUPS = {'vehicle': Vehicle, 'engine': Engine, 'fuel': Fuel, 'battery': Battery, 'motor': Motor}

# The unit each entry must be written in (as in config/vehicle.yaml); nothing is converted.
UNITS = {
    'vehicle': {'mass': 'kg', 'drag_coefficient': '-', 'frontal_area': 'm^2', 'air_density': 'kg/m^3',
                'rolling_resistance': '-', 'gravity': 'm/s^2', 'wheel_radius': 'm', 'final_drive_ratio': '-',
                'coupler_ratio': '-', 'cvt_efficiency': '-', 'cvt_ratio_min': '-', 'cvt_ratio_max': '-',
                'min_speed': 'm/s'},
    'engine': {'eta_0': '-', 'k1': 'W^-1/2', 'k2': 'W^-1/4', 'k3': 'W^-1/6', 'p0': 'W', 'power_min': 'W',
               'power_max': 'W', 'speed_at_zero_power': 'rad/s', 'speed_at_max_power': 'rad/s'},
    'fuel': {'lower_heating_value': 'J/kg', 'density': 'kg/l'},
    'battery': {'open_circuit_voltage': 'V', 'internal_resistance': 'ohm', 'energy_capacity': 'kWh',
                'power_max': 'W', 'soc_min': '-', 'soc_max': '-'},
    'motor': {'speed_max': 'rad/s', 'torque_max': 'N m', 'power_max': 'W', 'copper_loss_coeff': 'W/(N m)^2',
              'iron_loss_coeff': 'W s/rad', 'windage_loss_coeff': 'W s^3/rad^3', 'constant_loss': 'W',
              'loss_fade_torque': 'N m', 'loss_scale': '-'},
}
