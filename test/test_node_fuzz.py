"""Property-based tests (hypothesis) of the node: any float on the input topics, random parameter sets and
mutated vehicle files. Real rclpy, real DDS, the real solver; one planner node for each test.

Properties: a bad input gives ``success=false`` with ``error_kind: invalid_request`` and a one-line
error, and publishes nothing; a good one gives a finite plan within its bounds, never worse than constant
speed; a parameter change is accepted or rejected with a reason, never fatal, and the node keeps answering.
"""

import math
import re

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from ros_helpers import Driver, Spinner, ros_context, unique_namespace
from test_node import KMH, PARAMS, publish_and_wait, solve_ok

from hev_cruise_planner.ros.node import CruisePlannerNode
from hev_cruise_planner.vehicle.loader import default_config_path

pytestmark = pytest.mark.wall_clock     # real nodes on the wall clock: runs alone (conftest)

FUZZ = settings(max_examples=15, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
ERROR_KINDS = {'invalid_request', 'planning_error', 'no_input', 'stale_input', 'busy', 'internal'}


@pytest.fixture(scope='module')
def planner():
    with ros_context() as ctx:
        ns = unique_namespace()
        node = CruisePlannerNode(context=ctx, namespace=ns)
        spinner = Spinner(ctx, node)
        driver = Driver(ctx, ns)
        assert driver.wait_ready()
        yield node, driver
        driver.close()
        spinner.stop()
        node.destroy_node()


ANY_FLOAT = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([5e-324, -0.0, 1e308, -1e308, 50.0, 80.0, 0.3, 0.8, 1.7, 39.7, 20 * KMH]),
    st.floats(min_value=0.0, max_value=50.0),           # around the admissible speeds (1.79..39.68 m/s)
)
ANY_SOC = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(min_value=0.2, max_value=0.9),
                    st.sampled_from([50.0, 30.0, 80.0, 0.3, 0.8, 0.29999999, 0.80000001]))


@FUZZ
@given(speed=ANY_FLOAT, soc=ANY_SOC)
def test_any_input_floats_give_a_clear_error_or_a_sound_plan(planner, speed, soc):
    node, driver = planner
    mark = driver.mark()
    last_plan = node._plan_id
    publish_and_wait(node, driver, speed, soc)
    success, reply = driver.solve()
    valid = (math.isfinite(speed) and node.planner.min_target_speed_mps <= speed <= node.planner.max_target_speed_mps
             and math.isfinite(soc) and PARAMS.battery.soc_min <= soc <= PARAMS.battery.soc_max)
    if not valid:
        assert not success and reply['error_kind'] == 'invalid_request', reply
        assert reply['error'] and '\n' not in reply['error'] and reply['strategy'] is None
        assert node._plan_id == last_plan
        return
    if not success:                                    # a valid request may still fail to plan: clearly
        assert reply['error_kind'] == 'planning_error', reply
        return
    received = driver.wait_for_plan(reply['plan_id'])
    assert reply['plan_id'] == last_plan + 1
    assert all(ids[-1:] == [reply['plan_id']] for ids in driver.since(mark).values())
    assert reply['fuel_l_per_100km'] <= reply['cs_fuel_l_per_100km'] * (1 + 1e-9)
    assert reply['fuel_l_per_100km'] > 0
    for key in ('engine_power_w', 'motor_power_w', 'speed_mps', 'soc', 'engine_speed_radps', 'cvt_ratio'):
        assert np.all(np.isfinite(received[key]['values']))
    s = received['soc']['values']
    assert np.all((s >= PARAMS.battery.soc_min) & (s <= PARAMS.battery.soc_max))
    pe = received['engine_power_w']['values']
    assert np.all((pe >= 0) & (pe <= PARAMS.engine.power_max))
    assert np.all(received['speed_mps']['values'] > 0)
    assert np.all(received['speed_mps']['values'] <= PARAMS.max_speed + 1e-9)


def mutated_vehicle(tmp_path_factory, index: int, value) -> str:
    """The bundled vehicle file with its ``index``-th numeric value replaced by ``value`` (text as given)."""
    text = open(default_config_path(), encoding='utf-8').read()
    matches = list(re.finditer(r'value: ([-0-9.e+]+)', text))
    m = matches[index % len(matches)]
    path = tmp_path_factory.mktemp('vehicle') / 'vehicle.yaml'
    path.write_text(text[:m.start(1)] + str(value) + text[m.end(1):], encoding='utf-8')
    return str(path)


PARAMETER_SETS = st.fixed_dictionaries({}, optional={
    'mode': st.sampled_from(['free', 'fixed', 'bogus', '']),
    'horizon_s': st.one_of(st.just(0.0), st.floats(min_value=-10.0, max_value=5000.0), st.just(1e-9)),
    'nodes_per_phase': st.integers(min_value=-1, max_value=70),
    'setpoint_period_s': st.floats(min_value=0.0, max_value=20.0),
    'max_iter': st.integers(min_value=-5, max_value=200000),
    'max_wall_time_s': st.floats(min_value=0.0, max_value=100.0),
    'max_input_age_s': st.floats(min_value=-1.0, max_value=100.0),
    'vehicle_config': st.tuples(st.integers(min_value=0, max_value=38),
                                st.sampled_from(['0', '-1.0', '1e-9', '1e9', 'nan', '.inf', '"x"', '[]'])),
})


@FUZZ
@given(values=PARAMETER_SETS)
def test_random_parameter_sets_are_rejected_with_a_reason_or_work(planner, tmp_path_factory, values):
    node, driver = planner
    if 'vehicle_config' in values:
        values['vehicle_config'] = mutated_vehicle(tmp_path_factory, *values['vehicle_config'])
    if values:
        before = driver.get_parameters(*values)
        result = driver.set_parameters_atomically(**values)       # one build, all or nothing
        if result.successful:
            assert driver.get_parameters(*values) == values
        else:
            assert result.reason and '\n' not in result.reason, (values, result.reason)
            assert driver.get_parameters(*values) == before
    # Still answering: a plan or a clear failure.
    success, reply = driver.solve(timeout_s=120.0)
    assert success or reply['error_kind'] in ERROR_KINDS, reply
    # Back to the defaults for the next example (must be accepted).
    defaults = {'mode': 'free', 'horizon_s': 0.0, 'nodes_per_phase': 15, 'setpoint_period_s': 0.1,
                'max_iter': 3000, 'max_wall_time_s': 30.0, 'max_input_age_s': 5.0, 'vehicle_config': ''}
    result = driver.set_parameters_atomically(**defaults)
    assert result.successful, result.reason
    solve_ok(driver, 30 * KMH, 0.5)
