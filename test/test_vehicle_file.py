"""Vehicle files: only the documented format is read, every value within its plausible range (issue 29).

A key given twice, an unknown section, entry or field, a bare number without its unit and a file too large are
refused with one line; a value outside :data:`~hev_cruise_planner.vehicle.params.RANGES` is refused at once,
before anything is built from it. The bundled vehicle and every vehicle file of the repository load unchanged.
"""

import glob
import os
import time

import pytest
import yaml

from hev_cruise_planner.vehicle import params as params_module
from hev_cruise_planner.vehicle.loader import MAX_FILE_BYTES, default_config_path, load_params
from hev_cruise_planner.vehicle.params import RANGES, UNITS

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BUNDLED = open(default_config_path(), encoding='utf-8').read()


def load_text(tmp_path, text: str):
    path = tmp_path / 'vehicle.yaml'
    path.write_text(text, encoding='utf-8')
    return load_params(str(path))


def refused(tmp_path, text: str, *reasons) -> str:
    with pytest.raises(ValueError) as info:
        load_text(tmp_path, text)
    message = str(info.value)
    assert '\n' not in message and message.startswith(str(tmp_path)), message
    for reason in reasons:
        assert reason in message, message
    return message


def with_entry(group: str, name: str, value) -> str:
    """The bundled file with ``group.name``'s value replaced (text as given)."""
    raw = yaml.safe_load(BUNDLED)
    raw[group][name]['value'] = value
    return yaml.safe_dump(raw)


def test_every_vehicle_file_of_the_repository_loads():
    found = []
    for path in glob.glob(os.path.join(ROOT, '**', '*.yaml'), recursive=True):
        if any(part in path.split(os.sep) for part in ('.venv', 'build', 'install', 'log')):
            continue
        with open(path, encoding='utf-8') as stream:
            raw = yaml.safe_load(stream)
        if isinstance(raw, dict) and 'vehicle' in raw:
            load_params(path)
            found.append(os.path.relpath(path, ROOT))
    assert 'config/vehicle.yaml' in found


def test_every_entry_has_a_range_with_a_reason_and_the_bundled_vehicle_lies_inside():
    assert {g: set(entries) for g, entries in RANGES.items()} == {g: set(entries) for g, entries in UNITS.items()}
    p = load_params()
    for group, entries in RANGES.items():
        for name, (low, high, reason) in entries.items():
            assert low < high and reason, f'{group}.{name}'
            assert low <= getattr(getattr(p, group), name) <= high, f'{group}.{name}'
    low, high = params_module.ENGINE_PEAK_EFFICIENCY_RANGE
    assert low < 0.3771 < high                    # the bundled engine's sweet spot (docs/model.md)


# --- the format: nothing taken silently --------------------------------------------------------------------

@pytest.mark.parametrize('text, reasons', [
    # the issue's case: mass given twice, the second 1.0 kg, planned "successfully" at 0.619 l/100 km
    (BUNDLED.replace('vehicle:\n', 'vehicle:\n  mass:                  {value: 1.0, unit: kg}\n', 1),
     ["key 'mass' is given twice (lines 9 and 10)"]),
    (BUNDLED.replace('{value: 1450.0, unit: kg,', '{value: 1450.0, value: 1.0, unit: kg,', 1),
     ["key 'value' is given twice"]),
    (BUNDLED + '\nvehicle:\n  mass: {value: 1.0, unit: kg}\n', ["key 'vehicle' is given twice"]),
    (BUNDLED.replace('calibration:\n', 'calibration:\n  method: twice\n', 1), ["key 'method' is given twice"]),
])
def test_a_key_given_twice_anywhere_is_refused(tmp_path, text, reasons):
    refused(tmp_path, text, *reasons)


@pytest.mark.parametrize('text, reasons', [
    (BUNDLED.replace('  mass: ', '  masss: ', 1), ["unknown entry vehicle.masss (did you mean 'mass'?)"]),
    (BUNDLED.replace('vehicle:\n', 'vehicle:\n  turbo: {value: 1.0, unit: "-"}\n', 1), ['unknown entry vehicle.turbo']),
    (BUNDLED + '\nturbo:\n  boost: {value: 1.0, unit: "-"}\n', ["unknown section 'turbo'"]),
    (BUNDLED.replace('motor:\n', 'motors:\n', 1), ["unknown section 'motors' (did you mean 'motor'?)"]),
    (BUNDLED.replace('{value: 1450.0, unit: kg,', '{value: 1450.0, unit: kg, units: kg,', 1),
     ["vehicle.mass has an unknown field 'units'"]),
])
def test_an_unknown_section_entry_or_field_is_refused(tmp_path, text, reasons):
    refused(tmp_path, text, *reasons)


@pytest.mark.parametrize('text, reasons', [
    (BUNDLED.replace('{value: 1450.0, unit: kg, source: "Table I (M)"}', '1450.0', 1),
     ["vehicle.mass must be written as {value: ..., unit: 'kg'}, not as a bare 1450.0"]),
    (BUNDLED.replace('{value: 1450.0, unit: kg, source: "Table I (M)"}', '{value: 1450.0}', 1),
     ['vehicle.mass has no unit']),
    (BUNDLED.replace('{value: 1450.0, unit: kg, source: "Table I (M)"}', '{value: 1450.0, unit: null}', 1),
     ["vehicle.mass is given in None, but must be in 'kg'"]),
    (BUNDLED.replace('{value: 1450.0, unit: kg, source: "Table I (M)"}', '{unit: kg}', 1),
     ['vehicle.mass has no value']),
])
def test_a_value_without_its_unit_is_refused(tmp_path, text, reasons):
    refused(tmp_path, text, *reasons)


def test_the_source_is_optional_and_the_bundled_file_loads_as_written(tmp_path):
    p = load_text(tmp_path, BUNDLED.replace(', source: "Table I (M)"}', '}', 1))
    assert p == load_params() and p.vehicle.mass == 1450.0


def test_a_file_over_the_size_limit_is_refused_unread(tmp_path):
    padding = MAX_FILE_BYTES - len(BUNDLED.encode('utf-8')) - 10
    assert load_text(tmp_path, BUNDLED + '#' * padding + '\n') == load_params()      # just under: read
    start = time.perf_counter()
    refused(tmp_path, BUNDLED + '#' * (padding + 100) + '\n', f'larger than {MAX_FILE_BYTES // 1024} KiB')
    # the issue's 50 MB file of small mappings hung the loader for minutes; now it is not even parsed
    big = tmp_path / 'big.yaml'
    with open(big, 'w', encoding='utf-8') as stream:
        for i in range(2_000_000):
            stream.write(f'k{i}: {{a: 1}}\n')
    with pytest.raises(ValueError, match='larger than'):
        load_params(str(big))
    assert time.perf_counter() - start < 10.0       # writing the file is most of it


# --- plausible ranges: refused at once, with the reason --------------------------------------------------------

def outside(low: float, high: float):
    below = low - max(abs(low) * 0.5, 1e-3)
    above = high + max(abs(high) * 0.5, 1e-3)
    return below, above


@pytest.mark.parametrize('group, name', [(g, n) for g, entries in RANGES.items() for n in entries])
def test_a_value_outside_its_plausible_range_is_refused_with_its_key(tmp_path, group, name):
    low, high, reason = RANGES[group][name]
    for value in outside(low, high):
        message = refused(tmp_path, with_entry(group, name, value), f'{group}.{name}')
        assert 'must be >' in message or (f'[{low:g}, {high:g}]' in message and reason in message), message


@pytest.mark.parametrize('group, name, value, reason', [
    ('vehicle', 'mass', 1e-9, 'vehicle.mass = 1e-09 kg is outside its plausible range [500, 5000] kg'),
    ('battery', 'energy_capacity', 1e9, 'battery.energy_capacity = 1e+09 kWh is outside'),
    ('battery', 'internal_resistance', 1000.0, 'battery.internal_resistance = 1000 ohm is outside'),
    ('vehicle', 'drag_coefficient', 0.0, 'vehicle.drag_coefficient must be > 0'),
    ('vehicle', 'mass', 1e300, 'vehicle.mass = 1e+300 kg'),
])
def test_the_issues_implausible_vehicles_are_refused_in_milliseconds(tmp_path, group, name, value, reason):
    text = with_entry(group, name, value)
    start = time.perf_counter()
    message = refused(tmp_path, text, reason)
    assert time.perf_counter() - start < 2.0         # was 30 s to minutes of building and solving
    assert len(message) < len(str(tmp_path)) + 250


def test_an_engine_curve_better_than_any_car_engine_is_refused(tmp_path):
    # eta_0 -9.9 instead of -10.06: every coefficient within its range, but a peak of 53.7 %
    refused(tmp_path, with_entry('engine', 'eta_0', -9.9), 'the engine efficiency (eq. 2) peaks at 53.7 %')
