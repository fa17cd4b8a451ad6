"""The node's inputs as received: the latest value of each topic, when it arrived, and what it is worth.

:class:`Inputs` keeps the latest ``target_speed``, ``soc``, measured ``vehicle_speed`` (with the
:class:`Odometer` it drives) and ``road_grade`` preview, each with its arrival time, behind one lock (the
executor thread writes; tests and the node's properties read from other threads). It checks values against
a planner's ranges and says, in one line, why an input cannot be planned for; :meth:`Inputs.take` is the
check that needs no solver (missing or stale inputs).
"""

from __future__ import annotations

import enum
import math
import threading
import time

from ..sim.drive import Measurement
from ..vehicle.road import GradeProfile
from .jobs import ErrorKind, Outcome, one_line
from .parameters import MEASUREMENT_MAX_AGE_PERIODS
from .wire import SOC_TOPIC, TARGET_SPEED_TOPIC, VEHICLE_SPEED_TOPIC, parse_grade

# what each input is, for the replies that name it
_WORDS = {TARGET_SPEED_TOPIC: 'target speed', SOC_TOPIC: 'SOC', VEHICLE_SPEED_TOPIC: 'measured vehicle speed'}
_UNITS = {TARGET_SPEED_TOPIC: 'm/s', SOC_TOPIC: 'fraction 0..1', VEHICLE_SPEED_TOPIC: 'm/s, the measured speed'}


def stale_measurement(age_s: float, max_age_s: float) -> str:
    """Why the closed loop publishes nothing: its measured speed is too old."""
    return (f'the latest vehicle_speed is {age_s:.2f} s old on the node clock, more than '
            f'{MEASUREMENT_MAX_AGE_PERIODS} re-plan periods ({max_age_s:g} s): the closed loop has lost its '
            'measurement and publishes no plan until a fresh one arrives')


class GradeSource(enum.StrEnum):
    """Where a closed-loop plan's grade came from: the reply's ``grade_source``."""

    PREVIEW = 'road_grade'                   # a fresh road_grade preview
    PARAMETER = 'road_grade_percent'         # the constant parameter


class Odometer:
    """Distance driven, m: the trapezoidal integral of the measured speed over the node clock."""

    def __init__(self):
        self.distance_m = 0.0
        self.speed_mps: float | None = None      # the latest measured speed
        self.stamp_ns: int | None = None          # node clock at its arrival

    def add(self, speed_mps: float, now_ns: int) -> bool:
        """Take a measured speed at ``now_ns``; False if the clock went backwards (a simulation restarted):
        the distance then starts again from 0."""
        restarted = self.stamp_ns is not None and now_ns < self.stamp_ns
        if restarted:
            self.distance_m = 0.0
        elif self.stamp_ns is not None:
            self.distance_m += 0.5 * (speed_mps + self.speed_mps) * (now_ns - self.stamp_ns) * 1e-9
        self.speed_mps, self.stamp_ns = speed_mps, now_ns
        return not restarted


class Inputs:
    """The latest inputs and their arrival times (``time.monotonic()``); see the module docstring.

    ``generation`` counts the restarts of the closed loop that the inputs cause (the clock went backwards);
    the node adds its own (a new planner) through :meth:`new_generation`. ``taken`` counts every input
    message accepted (for tests and health)."""

    def __init__(self):
        self.lock = threading.Lock()
        self.target_speed_mps: float | None = None
        self.soc: float | None = None
        self.odometer = Odometer()
        self.grade: GradeProfile | None = None
        self.arrived: dict[str, float] = {}      # topic -> time.monotonic() of its latest accepted message
        self.generation = 0
        self.taken = 0

    def _arrived(self, topic: str) -> None:
        self.arrived[topic] = time.monotonic()
        self.taken += 1

    def latest(self) -> tuple[float | None, float | None]:
        """(target speed m/s, SOC) as last received, None if nothing yet; may be invalid values."""
        with self.lock:
            return self.target_speed_mps, self.soc

    def measured(self) -> tuple[float | None, float]:
        """(measured speed m/s as last accepted, None if nothing yet; odometer m)."""
        with self.lock:
            return self.odometer.speed_mps, self.odometer.distance_m

    def new_generation(self) -> None:
        with self.lock:
            self.generation += 1

    # --- what arrives ---------------------------------------------------------------------------------

    def set_target(self, value: float) -> None:
        """Kept even if bad: planning for an older target than the one asked for would be wrong (each solve
        then fails with the reason)."""
        with self.lock:
            self.target_speed_mps = value
            self._arrived(TARGET_SPEED_TOPIC)

    def set_soc(self, value: float) -> None:
        with self.lock:
            self.soc = value
            self._arrived(SOC_TOPIC)

    def set_vehicle_speed(self, value: float, now_ns: int, planner, max_age_s: float | None = None):
        """A measured speed at ``now_ns`` (node clock): taken, advancing the odometer, or refused (nothing
        changes). -> (the reason of a refusal for a warning, or None; the gap in s it ends if the previous
        measured speed was older than ``max_age_s``, else None). The odometer bridges a gap with the mean of
        the speeds on either side; after a gap (or when the clock went backwards) the closed loop starts
        afresh (``generation``)."""
        p = planner.params
        if not (math.isfinite(value) and p.vehicle.min_speed < value <= p.max_speed):
            return (f'vehicle_speed {value} m/s refused: outside ({p.vehicle.min_speed:g}, {p.max_speed:.3f}] m/s, '
                    "the vehicle's range; the last measured speed stays"), None
        with self.lock:
            age = self.measurement_age_s(now_ns)
            gap = age if max_age_s is not None and age is not None and age > max_age_s else None
            if not self.odometer.add(value, now_ns):
                self.grade = None
                self.generation += 1
            elif gap is not None:
                self.generation += 1
            self._arrived(VEHICLE_SPEED_TOPIC)
        return None, gap

    def measurement_age_s(self, now_ns: int) -> float | None:
        """How old the latest measured speed is on the node clock, s (None: none yet)."""
        stamp = self.odometer.stamp_ns
        return None if stamp is None else (now_ns - stamp) * 1e-9

    def measurement_fresh(self, now_ns: int, max_age_s: float) -> bool:
        age = self.measurement_age_s(now_ns)
        return age is not None and age <= max_age_s

    def set_grade(self, msg) -> str | None:
        """A ``road_grade`` array, placed on the odometer where the vehicle is now; refused (nothing changes)
        with the reason for a warning."""
        try:
            preview = parse_grade(msg)
            with self.lock:
                origin = self.odometer.distance_m
            profile = preview.to_profile(origin)
        except ValueError as exc:
            return f'road_grade refused, the grade in use is unchanged: {one_line(exc)}'
        with self.lock:
            self.grade = profile
            self.arrived['road_grade'] = time.monotonic()
            self.taken += 1
        return None

    # --- what they are worth --------------------------------------------------------------------------

    def target_problem(self, planner) -> str | None:
        """Why the latest target speed cannot be planned for (None: it can)."""
        v = self.target_speed_mps
        if v is not None and planner.min_target_speed_mps <= v <= planner.max_target_speed_mps:
            return None
        return (f'target_speed {v} m/s is outside [{planner.min_target_speed_mps:.3f}, '
                f'{planner.max_target_speed_mps:.3f}] m/s; solves fail until a valid one arrives')

    def soc_problem(self, planner) -> str | None:
        """Why the latest SOC cannot be planned for (None: it can)."""
        s, b = self.soc, planner.params.battery
        if s is not None and b.soc_min <= s <= b.soc_max:           # NaN compares False
            return None
        return (f'soc {s} is outside [{b.soc_min}, {b.soc_max}] (a fraction, not %); '
                'solves fail until a valid one arrives')

    def valid(self, planner) -> bool:
        """Target speed and SOC both in range."""
        return self.target_problem(planner) is None and self.soc_problem(planner) is None

    def take(self, closed_loop: bool, max_age_s: float, resolve, now_ns: int = 0,
             measurement_max_age_s: float | None = None) -> tuple[float | None, float | None, Outcome | None]:
        """(target, soc, a refusal or None): every input needed has arrived and none is older than
        ``max_age_s`` (steady clock; 0: any age), and in the closed loop the measured speed is at most
        ``measurement_max_age_s`` old at ``now_ns`` on the node clock. ``resolve(topic)`` is the topic's full
        name for the reply."""
        now = time.monotonic()
        needed = (TARGET_SPEED_TOPIC, SOC_TOPIC) + ((VEHICLE_SPEED_TOPIC,) if closed_loop else ())
        with self.lock:
            target, soc = self.target_speed_mps, self.soc
            ages = {name: (now - self.arrived[name] if name in self.arrived else None) for name in needed}
            measured = self.measurement_age_s(now_ns)
        for name, age in ages.items():
            if age is None:
                return target, soc, Outcome(ErrorKind.NO_INPUT, f'no {_WORDS[name]} received yet: publish '
                                                                f'std_msgs/Float64 ({_UNITS[name]}) on '
                                                                f'{resolve(name)} first', input=name)
        if closed_loop and measurement_max_age_s is not None and measured > measurement_max_age_s:
            return target, soc, Outcome(ErrorKind.STALE_INPUT, stale_measurement(measured, measurement_max_age_s),
                                        input=VEHICLE_SPEED_TOPIC)
        if max_age_s > 0:
            which = max(ages, key=ages.get)
            if ages[which] > max_age_s:
                return target, soc, Outcome(ErrorKind.STALE_INPUT,
                                            f'the latest {which} is {ages[which]:.2f} s old, more than '
                                            f'max_input_age_s = {max_age_s:g} s: publish fresh inputs', input=which)
        return target, soc, None

    def closed_loop_state(self, soc: float, max_age_s: float, constant_percent: float):
        """(measurement, its stamp ns, road, GradeSource, stale preview) for a closed-loop plan: the latest
        measured speed with its odometer reading, and the grade: a ``road_grade`` preview younger than
        ``max_age_s`` (any age for 0), else the constant ``road_grade_percent``."""
        with self.lock:
            odo = self.odometer
            measurement = Measurement(odo.stamp_ns * 1e-9, odo.distance_m, odo.speed_mps, soc)
            at = self.arrived.get('road_grade')
            fresh = self.grade is not None and (max_age_s == 0 or time.monotonic() - at <= max_age_s)
            if fresh:
                return measurement, odo.stamp_ns, self.grade, GradeSource.PREVIEW, False
            return (measurement, odo.stamp_ns, GradeProfile.constant(constant_percent), GradeSource.PARAMETER,
                    self.grade is not None)
