"""Vehicle parameters: the groups of a vehicle file as frozen dataclasses, in SI units.

Values are stored in SI units (W, m, s, kg, V, ohm, C); the battery energy capacity is given in kWh in
the file and converted to a charge capacity in coulombs (``Q = C / V_oc``, docs/model.md). :data:`UNITS`
names the unit each file entry must carry and :data:`RANGES` its plausible range (with the reason).
Reading and checking a file: :mod:`.loader`.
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

# The plausible range of every entry for a passenger-car HEV, in the units of UNITS: (low, high, reason).
# A value outside is refused when the file is loaded (loader.load_params), before anything is built from it,
# so that a typo (a mass of 1e-9 kg, a battery of 1e9 kWh, a resistance of 1000 ohm) is named at once instead
# of running the solver for minutes or into NaN. The ranges are wide: they hold every car this model is meant
# for (a microcar to a large SUV, a 48-V mild hybrid to an 800-V plug-in) and only refuse; the bundled vehicle
# lies well inside every one. Relations between entries (soc_min < soc_max, the engine efficiency curve, a
# speed the engine can hold) are checked after the ranges (loader.check_physics).
RANGES = {
    'vehicle': {
        'mass': (500.0, 5000.0, 'a microcar to a large SUV or van'),
        'drag_coefficient': (0.1, 1.5, 'the most streamlined car (about 0.2) to a boxy van; 0 has no air drag'),
        'frontal_area': (1.0, 6.0, 'a microcar (about 1.5) to a large van'),
        'air_density': (0.6, 1.5, 'air from 5000 m altitude to cold air at sea level (1.2 at 20 C)'),
        'rolling_resistance': (0.003, 0.05, 'low-resistance tyres on asphalt (0.006) to gravel or snow'),
        'gravity': (9.7, 9.9, 'on the Earth\'s surface 9.76 to 9.83'),
        'wheel_radius': (0.2, 0.5, 'the dynamic radius of car tyres, 13 to 22-inch rims'),
        'final_drive_ratio': (1.5, 10.0, 'car final drives are 2.5 to 5'),
        'coupler_ratio': (0.5, 10.0, 'the gear between motor and final drive; electric motors run 1 to 10 '
                                     'times faster than the wheels'),
        'cvt_efficiency': (0.5, 1.0, 'a transmission passes 80 to 97 % of the power; 1 is lossless'),
        'cvt_ratio_min': (0.1, 2.0, 'the overdrive end of a CVT (0.4 to 0.5 in cars)'),
        'cvt_ratio_max': (1.0, 10.0, 'the low end of a CVT (2.5 to 4.2 in cars)'),
        'min_speed': (0.1, 5.0, 'eq. (4) divides by v; a cruise plan stays well above walking speed'),
    },
    'engine': {
        # eq. (2)'s terms nearly cancel (at 60 kW Table I's give about -10, +6, -47, +51), so the coefficients
        # are bounded in magnitude only (about 100 times Table I's) and judged together by the efficiency
        # curve they give (loader.check_physics: in (0, 1] everywhere, a peak of a real engine).
        'eta_0': (-1000.0, 1000.0, 'a coefficient of eq. (2) (Table I: -10.06); the curve is checked as a whole'),
        'k1': (-10.0, 10.0, 'a coefficient of eq. (2) (Table I: 0.0253); the curve is checked as a whole'),
        'k2': (-1000.0, 1000.0, 'a coefficient of eq. (2) (Table I: -2.95); the curve is checked as a whole'),
        'k3': (-1000.0, 1000.0, 'a coefficient of eq. (2) (Table I: 8.05); the curve is checked as a whole'),
        'p0': (0.0, 20000.0, 'the power offset of eq. (2) (Table I: 3 kW), friction of the running engine'),
        'power_min': (0.0, 20000.0, 'the lowest power of an engaged engine (Table I: 0)'),
        'power_max': (10000.0, 300000.0, 'car engines deliver 10 kW (a microcar) to 300 kW'),
        'speed_at_zero_power': (50.0, 200.0, 'about 480 to 1900 rpm, an idling engine'),
        'speed_at_max_power': (150.0, 1000.0, 'about 1400 to 9500 rpm'),
    },
    'fuel': {
        'lower_heating_value': (15e6, 55e6, 'methanol (20 MJ/kg) to methane (50 MJ/kg); gasoline 43 to 44'),
        'density': (0.4, 1.1, 'liquid fuels: LPG (0.51 kg/l) to diesel (0.84); gasoline 0.72 to 0.78'),
    },
    'battery': {
        'open_circuit_voltage': (40.0, 1000.0, 'a 48-V mild hybrid to an 800-V pack'),
        'internal_resistance': (0.0, 1.0, 'traction packs have tens to hundreds of milliohm; 0 is the ideal '
                                          'battery of Section IV-C'),
        'energy_capacity': (0.1, 100.0, 'a hybrid\'s pack holds 0.5 to 2 kWh, a large plug-in\'s up to 100'),
        'power_max': (1000.0, 300000.0, 'a mild hybrid\'s few kW to a plug-in\'s 300 kW'),
        'soc_min': (0.0, 0.9, 'a fraction of the charge, not per cent'),
        'soc_max': (0.1, 1.0, 'a fraction of the charge, not per cent'),
    },
    'motor': {
        'speed_max': (300.0, 2500.0, 'about 2900 to 24000 rpm, the top speeds of traction motors'),
        'torque_max': (20.0, 1000.0, 'a starter-generator to a large traction motor'),
        'power_max': (2000.0, 300000.0, 'a mild hybrid\'s starter-generator to a large traction motor'),
        # the loss coefficients: at most the power of a large motor lost at its own limits (bundled, a
        # 30 kW machine: 6 kW copper loss at 200 N m, 2.6 kW iron and 1.9 kW windage loss at 1200 rad/s)
        'copper_loss_coeff': (0.0, 2.0, 'at 2, 100 N m would lose 20 kW'),
        'iron_loss_coeff': (0.0, 50.0, 'at 50, 1200 rad/s would lose 60 kW'),
        'windage_loss_coeff': (0.0, 1e-5, 'at 1e-5, 1200 rad/s would lose 17 kW'),
        'constant_loss': (0.0, 5000.0, 'inverter and auxiliaries: a few hundred W'),
        'loss_fade_torque': (0.1, 100.0, 'the torque over which the no-load losses fade in, a few N m'),
        'loss_scale': (0.0, 10.0, 'the factor on all motor losses; 0 is the ideal machine of Section IV-C'),
    },
}
# The best efficiency of the engine curve (eq. 2) on its power range: no car engine converts more than about
# 45 % of the fuel's heat (the best production engines reach 41 %) or peaks below 20 %.
ENGINE_PEAK_EFFICIENCY_RANGE = (0.2, 0.5)
