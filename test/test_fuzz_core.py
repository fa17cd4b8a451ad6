"""Property-based tests of the core (hypothesis): requests, vehicle files and plans, with real solves.

Any number as a request gives a plan within its bounds or a clear InvalidRequest that changes nothing; any
vehicle file gives a vehicle that plans or one ValueError with a reason (never a KeyError, TypeError or a
failure later, inside the planner); every plan is finite, within the limits of the vehicle, never worse
than constant speed and never below the physical lower bound, also after resampling.
"""

import copy
import math
import re
import time

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from hev_cruise_planner.errors import InvalidRequest, PlanningError
from hev_cruise_planner.ocp import guesses
from hev_cruise_planner.ocp.problem import pulse_glide_spec
from hev_cruise_planner.ocp.transcription import DEADLINE_STATUS, Transcription
from hev_cruise_planner.planning.periodic import CruisePlanner
from hev_cruise_planner.vehicle import pulse_cycles
from hev_cruise_planner.vehicle.loader import default_config_path, load_params
from hev_cruise_planner.vehicle.params import RANGES

SETTINGS = dict(deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                      HealthCheck.too_slow], derandomize=True)

ANY_FLOAT = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 5e-324, -5e-324, 1e308, -1e308, 50.0, 80.0, 30.0, 0.3, 0.8, 0.29999999, 0.8000001]),
    st.floats(min_value=-200.0, max_value=200.0))


@pytest.fixture(scope='module')
def raw_vehicle():
    with open(default_config_path(), encoding='utf-8') as stream:
        return yaml.safe_load(stream)


def write(tmp_path_factory, raw) -> str:
    path = tmp_path_factory.mktemp('vehicle') / 'vehicle.yaml'
    path.write_text(yaml.safe_dump(raw), encoding='utf-8')
    return str(path)


def assert_plan_sound(planner: CruisePlanner, plan, v: float, soc0: float) -> None:
    p = planner.params
    traj = plan.trajectory()
    for key, values in traj.items():
        assert np.all(np.isfinite(values)), key
    assert plan.fuel_l_per_100km <= plan.cs_fuel_l_per_100km * (1 + 1e-9)
    assert plan.fuel_l_per_100km >= pulse_cycles.fuel_lower_bound_l_per_100km(p, v) * (1 - 1e-6)
    tol = 1e-7
    assert np.all(traj['soc'] >= p.battery.soc_min - tol) and np.all(traj['soc'] <= p.battery.soc_max + tol)
    assert np.all(traj['engine_power_w'] >= -1e-3) and np.all(traj['engine_power_w'] <= p.engine.power_max + 1e-3)
    assert np.all(np.abs(traj['motor_power_w']) <= p.motor.power_max + 1e-3)
    assert np.all(traj['speed_mps'] >= p.vehicle.min_speed - tol) and np.all(traj['speed_mps'] <= p.max_speed + tol)
    samples = plan.resample(0.1)
    for key, values in samples.items():
        assert np.all(np.isfinite(values)), key
    assert np.all(samples['soc'] >= p.battery.soc_min) and np.all(samples['soc'] <= p.battery.soc_max)
    assert np.all(samples['engine_power_w'] >= 0.0) and np.all(samples['engine_power_w'] <= p.engine.power_max)
    assert np.all(samples['engine_speed_radps'] >= 0.0) and np.all(samples['cvt_ratio'] >= 0.0)


@settings(max_examples=60, **SETTINGS)
@given(target=ANY_FLOAT, soc=ANY_FLOAT)
def test_any_request_is_planned_within_bounds_or_refused_without_change(free_planner, target, soc):
    before = free_planner._last
    try:
        v, s = free_planner.validate(target, soc)
    except InvalidRequest as exc:
        assert str(exc) and '\n' not in str(exc)
        with pytest.raises(InvalidRequest):
            free_planner.solve(target, soc)
        assert free_planner._last is before
        return
    plan = free_planner.solve(v, s)
    assert_plan_sound(free_planner, plan, v, s)


@settings(max_examples=12, **SETTINGS)
@given(speed_kmh=st.floats(min_value=10.0, max_value=140.0), soc=st.floats(min_value=0.3, max_value=0.8))
def test_fixed_mode_plans_are_sound(fixed_planner, speed_kmh, soc):
    plan = fixed_planner.solve(speed_kmh / 3.6, soc)
    assert_plan_sound(fixed_planner, plan, speed_kmh / 3.6, soc)


@pytest.mark.parametrize('value', [1e-9, 1.0, 4.99, 3600.1, 1e8, 1e12, 1e308, math.inf, math.nan, -20.0, 'x'])
def test_horizon_outside_its_range_is_refused_at_once(params, value):
    start = time.perf_counter()
    with pytest.raises(InvalidRequest, match='horizon_s'):
        CruisePlanner(params, mode='fixed', horizon_s=value, seed_speeds_kmh=())
    assert time.perf_counter() - start < 5.0    # refused before anything is built, not after a solve


@pytest.mark.parametrize('value', [2, 61, 2.5, True, math.nan, math.inf, '15'])
def test_nodes_per_phase_outside_its_range_is_refused(params, value):
    with pytest.raises(InvalidRequest, match='nodes_per_phase'):
        CruisePlanner(params, mode='free', nodes_per_phase=value, seed_speeds_kmh=())


def test_a_deadline_in_the_past_stops_ipopt_before_it_iterates(params):
    tr = Transcription(params, pulse_glide_spec('free', 20.0, 8))
    v = 40 / 3.6
    start = guesses.all_guesses(params, tr.spec, v, 0.5)[0][1]
    stopped = tr.solve(v, 0.5, start, deadline=time.perf_counter() - 1.0)
    assert stopped.status == DEADLINE_STATUS and not stopped.success and stopped.iterations == 0
    solved = tr.solve(v, 0.5, start)          # the deadline is per call: the next call runs normally
    assert solved.success


def test_a_solve_that_runs_out_of_budget_fails_with_the_reason(params):
    planner = CruisePlanner(params, mode='free', nodes_per_phase=40, max_wall_time_s=0.01, seed_speeds_kmh=())
    with pytest.raises(PlanningError, match='max_wall_time_s'):
        planner.solve(10 / 3.6, 0.5)


# --- vehicle files ------------------------------------------------------------------------------------

DEGENERATE = [
    (('engine', 'power_max'), 1000.0, 'engine.power_max = 1000 W is outside'),  # a tiny engine
    (('motor', 'speed_max'), 10.0, 'speed'),                       # a tiny motor speed limit
    (('engine', 'eta_0'), 0.0, 'engine efficiency'),
    (('engine', 'k1'), 0.0, 'engine efficiency'),
    (('vehicle', 'drag_coefficient'), -0.3, 'drag_coefficient'),
    (('engine', 'speed_at_zero_power'), 0.0, 'speed_at_zero_power'),
    (('engine', 'p0'), -5000.0, 'p0'),
    (('motor', 'constant_loss'), -100.0, 'constant_loss'),
    (('vehicle', 'mass'), -1450.0, 'mass'),
    (('battery', 'soc_max'), 80.0, 'soc'),
    (('vehicle', 'cvt_efficiency'), 0.0, 'cvt_efficiency'),
]


@pytest.mark.parametrize('key, value, reason', DEGENERATE)
def test_vehicle_without_physical_sense_is_one_clear_value_error(tmp_path_factory, raw_vehicle, key, value,
                                                                 reason):
    raw = copy.deepcopy(raw_vehicle)
    raw[key[0]][key[1]]['value'] = value
    with pytest.raises(ValueError, match=reason) as info:
        load_params(write(tmp_path_factory, raw))
    assert '\n' not in str(info.value) and str(info.value).startswith(str(tmp_path_factory.getbasetemp()))


def test_a_unit_other_than_the_expected_one_is_refused(tmp_path_factory, raw_vehicle):
    raw = copy.deepcopy(raw_vehicle)
    raw['vehicle']['mass']['unit'] = 'lb'
    with pytest.raises(ValueError, match="vehicle.mass is given in 'lb', but must be in 'kg'"):
        load_params(write(tmp_path_factory, raw))


@pytest.mark.parametrize('text', ['', 'just a string', '[1, 2]', 'vehicle: {mass: {value: [1]}}', ':::', '\x00'])
def test_malformed_vehicle_file_is_one_value_error(tmp_path_factory, text):
    path = tmp_path_factory.mktemp('bad') / 'vehicle.yaml'
    path.write_text(text, encoding='utf-8')
    with pytest.raises(ValueError):
        load_params(str(path))


def test_missing_or_unreadable_vehicle_file_is_a_value_error(tmp_path):
    with pytest.raises(ValueError, match='cannot read'):
        load_params(str(tmp_path / 'missing.yaml'))
    with pytest.raises(ValueError, match='cannot read'):
        load_params(str(tmp_path))                 # a folder


MUTATIONS = st.sampled_from(['delete', 'none', 'string', 'list', 'bool', 'dict', 'negative', 'scale', 'zero'])


@settings(max_examples=40, **SETTINGS)
@given(data=st.data())
def test_any_mutated_vehicle_file_loads_and_plans_or_is_refused_with_a_reason(tmp_path_factory, raw_vehicle,
                                                                             data):
    raw = copy.deepcopy(raw_vehicle)
    group = data.draw(st.sampled_from(['vehicle', 'engine', 'fuel', 'battery', 'motor']))
    name = data.draw(st.sampled_from(sorted(raw[group])))
    mutation = data.draw(MUTATIONS)
    entry = raw[group][name]
    if mutation == 'delete':
        del raw[group][name]
    elif mutation == 'none':
        entry['value'] = None
    elif mutation == 'string':
        entry['value'] = 'twelve'
    elif mutation == 'list':
        entry['value'] = [1.0, 2.0]
    elif mutation == 'bool':
        entry['value'] = True
    elif mutation == 'dict':
        entry['value'] = {'a': 1}
    elif mutation == 'negative':
        entry['value'] = -abs(float(entry['value'])) - 1.0
    elif mutation == 'zero':
        entry['value'] = 0.0
    else:
        entry['value'] = float(entry['value']) * data.draw(st.sampled_from([1e-3, 0.1, 0.5, 2.0, 10.0, 1e3]))
    try:
        params = load_params(write(tmp_path_factory, raw))
    except ValueError as exc:
        assert str(exc) and '\n' not in str(exc)
        return
    planner = CruisePlanner(params, mode='free', nodes_per_phase=10, seed_speeds_kmh=())
    v = 0.5 * (planner.min_target_speed_mps + planner.max_target_speed_mps)
    try:
        plan = planner.solve(v, 0.5 * (params.battery.soc_min + params.battery.soc_max))
    except PlanningError as exc:
        assert str(exc)
        return
    assert_plan_sound(planner, plan, v, plan.soc0)


ENTRIES = [(group, name) for group, entries in RANGES.items() for name in entries]
FAULTS = st.sampled_from(['duplicate', 'misspelt', 'bare', 'no_unit', 'extra_field', 'unknown_section'])


def entry_line(lines: list[str], group: str, name: str) -> int:
    """Index of ``group.name``'s line in the bundled file's lines."""
    start = lines.index(f'{group}:')
    return next(i for i in range(start + 1, len(lines)) if lines[i].startswith(f'  {name}:'))


@settings(max_examples=80, **SETTINGS)
@given(data=st.data())
def test_any_entry_given_twice_misspelt_bare_or_without_its_unit_is_refused(tmp_path_factory, data):
    """Issue 29: each of these was taken silently (the last of two keys, a default for a misspelt one, no unit
    check for a bare number); every one is refused with one line naming what is wrong."""
    lines = open(default_config_path(), encoding='utf-8').read().splitlines()
    group, name = data.draw(st.sampled_from(ENTRIES))
    fault = data.draw(FAULTS)
    i = entry_line(lines, group, name)
    line = lines[i]
    low, high, _ = RANGES[group][name]
    if fault == 'duplicate':        # the second one within range: the only fault is the repetition
        other = data.draw(st.floats(min_value=low, max_value=high))
        lines.insert(data.draw(st.sampled_from([i, i + 1])), f'  {name}: {{value: {other!r}, unit: x}}')
        reason = f'key {name!r} is given twice'
    elif fault == 'misspelt':
        typo = data.draw(st.sampled_from([name + 's', name[:-1], name.upper(), '_' + name, name.replace('_', '')]))
        assume(typo not in RANGES[group])
        lines[i] = line.replace(f'  {name}:', f'  {typo}:', 1)
        reason = f'unknown entry {group}.{typo}'
    elif fault == 'bare':
        value = re.search(r'{value: ([^,]+),', line).group(1)
        lines[i] = f'  {name}: {value}'
        reason = f'{group}.{name} must be written as {{value: ..., unit:'
    elif fault == 'no_unit':
        lines[i] = re.sub(r'unit: ("[^"]*"|[^,]+), ', '', line)
        reason = f'{group}.{name} has no unit'
    elif fault == 'extra_field':
        field = data.draw(st.sampled_from(['units', 'vaule', 'min', 'comment', 'Value']))
        lines[i] = line.replace('{value:', f'{{{field}: 1, value:', 1)
        reason = f'{group}.{name} has an unknown field {field!r}'
    else:
        section = data.draw(st.sampled_from(['turbo', 'vehicles', 'Motor', 'tyres', 'notes']))
        lines.append(f'{section}:\n  {name}: {{value: 1, unit: x}}')
        reason = f'unknown section {section!r}'
    path = tmp_path_factory.mktemp('vehicle') / 'vehicle.yaml'
    path.write_text('\n'.join(lines) + '\n', encoding='utf-8')
    with pytest.raises(ValueError) as info:
        load_params(str(path))
    assert reason in str(info.value) and '\n' not in str(info.value), (fault, str(info.value))


@settings(max_examples=80, **SETTINGS)
@given(data=st.data())
def test_any_value_outside_its_plausible_range_is_refused_at_once(tmp_path_factory, raw_vehicle, data):
    group, name = data.draw(st.sampled_from(ENTRIES))
    low, high, _ = RANGES[group][name]
    value = data.draw(st.one_of(
        st.floats(max_value=low, exclude_max=True, allow_nan=False, allow_infinity=False),
        st.floats(min_value=high, exclude_min=True, allow_nan=False, allow_infinity=False)))
    assume(value < low or value > high)                  # -0.0 is not below 0
    raw = copy.deepcopy(raw_vehicle)
    raw[group][name]['value'] = value
    path = write(tmp_path_factory, raw)
    start = time.perf_counter()
    with pytest.raises(ValueError, match=re.escape(f'{group}.{name}')) as info:
        load_params(path)
    assert time.perf_counter() - start < 2.0 and '\n' not in str(info.value)
