"""Vehicle files: read a YAML file whose every entry carries a value, a unit and a source, and check it.

The file format is ``group: {name: {value: ..., unit: ..., source: ...}}`` (see ``config/vehicle.yaml``);
nothing else is accepted (a typo must not silently keep a default): no key given twice, no unknown section,
entry or field, no bare number. Every entry's ``unit`` is checked against the unit :data:`~.params.UNITS`
expects and its value against its plausible range (:data:`~.params.RANGES`), and the loaded vehicle is
checked for physical sense (:func:`check_physics`), all before anything is built from it.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import os

import numpy as np
import yaml

from . import model, pulse_cycles
from .params import ENGINE_PEAK_EFFICIENCY_RANGE, GROUPS, RANGES, UNITS, HEVParams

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


# A vehicle file is parsed whole before its values are checked, and PyYAML's pure-Python parser reads at most a
# few hundred kB a second (a 50 MB file of small mappings took over two minutes): a file larger than this is
# refused unread. The bundled file is under 7 kB with all its comments; 64 KiB leaves room for nine times as
# much and parses in a fraction of a second.
MAX_FILE_BYTES = 64 * 1024
# Top-level sections that are not parameter groups: notes for the reader, not read (config/vehicle.yaml).
NOTE_SECTIONS = ('calibration',)
ENTRY_KEYS = ('value', 'unit', 'source')        # an entry: {value, unit} and an optional source


class _DuplicateKey(ValueError):
    pass


class _VehicleFileLoader(yaml.SafeLoader):
    """PyYAML's safe loader, refusing a key given twice in one mapping (PyYAML keeps the last silently)."""

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            seen = {}
            for key_node, _ in node.value:
                if key_node.tag == 'tag:yaml.org,2002:merge':
                    continue                # '<<: *defaults' may be overridden, as YAML means it
                key = self.construct_object(key_node, deep=True)
                line = key_node.start_mark.line + 1
                try:
                    first = seen.get(key)
                except TypeError:           # an unhashable key: PyYAML's own error below says so
                    continue
                if first is not None:
                    raise _DuplicateKey(f'key {_shown(key)} is given twice (lines {first} and {line})')
                seen[key] = line
        return super().construct_mapping(node, deep=deep)


def _read(path: str):
    """The file's YAML document; ValueError (one line) for a file too large, unreadable or not YAML."""
    try:
        with open(path, 'rb') as stream:
            data = stream.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise ValueError(f'{path}: cannot read the vehicle file: {exc.strerror or exc}') from None
    if len(data) > MAX_FILE_BYTES:
        raise ValueError(f'{path}: larger than {MAX_FILE_BYTES // 1024} KiB, not read (a vehicle file is a few kB)')
    try:
        return yaml.load(data.decode('utf-8'), Loader=_VehicleFileLoader)
    except UnicodeDecodeError as exc:
        raise ValueError(f'{path}: cannot read the vehicle file: {exc}') from None
    except _DuplicateKey as exc:
        raise ValueError(f'{path}: {exc}') from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, 'problem_mark', None)
        where = f' (line {mark.line + 1}, column {mark.column + 1})' if mark is not None else ''
        problem = getattr(exc, 'problem', None) or str(exc).splitlines()[0]
        raise ValueError(f'{path}: not valid YAML: {problem}{where}') from None


def load_params(path: str | None = None) -> HEVParams:
    """Load and check a vehicle file (default: the bundled one).

    Raises ``ValueError`` with a one-line reason naming the file and the offending key for anything that
    is wrong: a file too large (:data:`MAX_FILE_BYTES`), unreadable or not YAML, a key given twice, an unknown
    section, group entry or entry field, a missing group or entry, an entry that is not ``{value, unit}``, a
    value that is not a finite number, a unit other than :data:`UNITS` gives, a value outside its plausible
    range (:data:`~.params.RANGES`), or a vehicle without physical sense (:func:`check_physics`).
    """
    path = path or default_config_path()
    raw = _read(path)
    if not isinstance(raw, dict):
        raise ValueError(f'{path}: expected a mapping of parameter groups')
    unknown = [key for key in raw if key not in GROUPS and key not in NOTE_SECTIONS]
    if unknown:
        raise ValueError(f'{path}: unknown section {_shown(unknown[0])}{_did_you_mean(unknown[0], GROUPS)} (the '
                         f'sections are {", ".join(GROUPS)} and the notes {", ".join(NOTE_SECTIONS)})')
    groups = {name: cls(**_group_values(raw, name, cls, path)) for name, cls in GROUPS.items()}
    params = HEVParams(**groups, source_path=os.path.abspath(path))
    _check_relations(params, path)
    check_physics(params, path)
    return params


def _shown(x, quote: bool = True, limit: int = 40) -> str:
    """``x`` as it is named in an error line: repr (or str), cut to ``limit`` characters."""
    text = repr(x) if quote else str(x)
    return text if len(text) <= limit else text[:limit - 3] + '...'


def _did_you_mean(word, choices) -> str:
    close = difflib.get_close_matches(str(word), list(choices), n=1)
    return f' (did you mean {close[0]!r}?)' if close else ''


def _group_values(raw: dict, name: str, cls, path: str) -> dict:
    entries = raw.get(name)
    if not isinstance(entries, dict):
        raise ValueError(f'{path}: missing group {name!r} (a mapping of entries)')
    names = [fld.name for fld in dataclasses.fields(cls)]
    unknown = [key for key in entries if key not in names]
    if unknown:
        raise ValueError(f'{path}: unknown entry {name}.{_shown(unknown[0], quote=False)}'
                         f'{_did_you_mean(unknown[0], names)}')
    values = {}
    for entry_name in names:
        key = f'{name}.{entry_name}'
        expected = UNITS[name][entry_name]
        entry = entries.get(entry_name)
        if entry is None:
            raise ValueError(f'{path}: missing {key}')
        if not isinstance(entry, dict):
            raise ValueError(f'{path}: {key} must be written as {{value: ..., unit: {expected!r}}}, '
                             f'not as a bare {_shown(entry)}')
        extra = [k for k in entry if k not in ENTRY_KEYS]
        if extra:
            raise ValueError(f'{path}: {key} has an unknown field {_shown(extra[0])}'
                             f'{_did_you_mean(extra[0], ENTRY_KEYS)} (an entry is {{value, unit, source}})')
        for needed in ('value', 'unit'):
            if needed not in entry:
                raise ValueError(f'{path}: {key} has no {needed} (an entry is {{value, unit, source}})')
        value, unit = entry['value'], entry['unit']
        if not isinstance(unit, str) or unit.strip() != expected:
            raise ValueError(f'{path}: {key} is given in {_shown(unit)}, but must be in {expected!r}')
        if isinstance(value, bool) or not isinstance(value, (int, float, str)):
            raise ValueError(f'{path}: {key} is not a number: {_shown(value)}')
        try:
            value = float(value)
        except (ValueError, OverflowError):
            raise ValueError(f'{path}: {key} is not a number: {_shown(value)}') from None
        if not math.isfinite(value):
            raise ValueError(f'{path}: {key} is not finite')
        _check_range(key, value, RANGES[name][entry_name], expected, path)
        values[entry_name] = value
    return values


def _check_range(key: str, value: float, limits: tuple, unit: str, path: str) -> None:
    """ValueError unless ``value`` lies in its plausible range (:data:`~.params.RANGES`)."""
    low, high, reason = limits
    if low > 0.0 and value <= 0.0:
        raise ValueError(f'{path}: {key} must be > 0, got {value:.6g}')
    if low == 0.0 and value < 0.0:
        raise ValueError(f'{path}: {key} must be >= 0, got {value:.6g}')
    if not low <= value <= high:
        units = '' if unit == '-' else f' {unit}'
        raise ValueError(f'{path}: {key} = {value:.6g}{units} is outside its plausible range '
                         f'[{low:g}, {high:g}]{units}: {reason}')


def _check_relations(p: HEVParams, path: str) -> None:
    if not p.battery.soc_min < p.battery.soc_max:
        raise ValueError(f'{path}: need battery.soc_min < battery.soc_max')
    if not p.vehicle.cvt_ratio_min < p.vehicle.cvt_ratio_max:
        raise ValueError(f'{path}: need vehicle.cvt_ratio_min < vehicle.cvt_ratio_max')
    if not p.engine.power_min < p.engine.power_max:
        raise ValueError(f'{path}: need engine.power_min < engine.power_max')
    if not p.engine.speed_at_zero_power < p.engine.speed_at_max_power:
        raise ValueError(f'{path}: need engine.speed_at_zero_power < engine.speed_at_max_power '
                         '(the engine speed rises along the best-BSFC line)')


def check_physics(p: HEVParams, path: str = '') -> None:
    """ValueError unless the vehicle makes physical sense, so that nothing built from it can fail later.

    The engine efficiency of eq. (2) is a real number in (0, 1] on the whole power range and peaks within
    :data:`~.params.ENGINE_PEAK_EFFICIENCY_RANGE`; the motor map is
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
    low, high = ENGINE_PEAK_EFFICIENCY_RANGE
    if not low <= float(np.max(eta_e)) <= high:
        raise ValueError(f'{where}the engine efficiency (eq. 2) peaks at {np.max(eta_e) * 100:.1f} %, outside '
                         f'[{low * 100:g}, {high * 100:g}] % (no car engine converts more than about 45 % of the '
                         'fuel\'s heat); check the engine coefficients')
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
