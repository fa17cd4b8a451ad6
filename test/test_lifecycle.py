"""The lifecycle variant in-process: configure builds, activate plans, deactivate refuses, cleanup releases.

Driven through the standard lifecycle service ``~/change_state`` over real DDS, as a launch system would.
"""

import pytest
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from ros_helpers import Driver, node_starter, wait_until
from test_node import KMH, check_sequences, solve_ok

from hev_cruise_planner.ros.lifecycle_node import CruisePlannerLifecycleNode

pytestmark = pytest.mark.wall_clock     # real nodes on the wall clock: runs alone (conftest)


def change(driver, transition_id: int) -> bool:
    client = driver.create_client(ChangeState, f'{driver.planner}/change_state')
    assert wait_until(client.service_is_ready, 10.0)
    future = client.call_async(ChangeState.Request(transition=Transition(id=transition_id)))
    assert wait_until(future.done, 30.0)
    return future.result().success


def state(driver) -> str:
    client = driver.create_client(GetState, f'{driver.planner}/get_state')
    assert wait_until(client.service_is_ready, 10.0)
    future = client.call_async(GetState.Request())
    assert wait_until(future.done, 10.0)
    return future.result().current_state.label


@pytest.fixture
def lifecycle():
    with node_starter(CruisePlannerLifecycleNode, Driver) as start:
        def start_lifecycle(**parameters):
            return start(parameters)
        yield start_lifecycle


def test_lifecycle_configure_activate_plan_deactivate_cleanup(lifecycle):
    node, driver = lifecycle()
    assert state(driver) == 'unconfigured' and not driver.solve_client.service_is_ready()
    assert change(driver, Transition.TRANSITION_CONFIGURE) and state(driver) == 'inactive'
    assert driver.wait_ready()
    success, reply = driver.solve()
    assert not success and reply['error_kind'] == 'inactive'
    assert change(driver, Transition.TRANSITION_ACTIVATE) and state(driver) == 'active'
    reply, received = solve_ok(driver, 30 * KMH, 0.5)
    check_sequences(received, reply, 0.1)
    assert change(driver, Transition.TRANSITION_DEACTIVATE) and state(driver) == 'inactive'
    assert driver.solve()[1]['error_kind'] == 'inactive'
    assert change(driver, Transition.TRANSITION_CLEANUP) and state(driver) == 'unconfigured'
    assert wait_until(lambda: not driver.solve_client.service_is_ready(), 10.0)
    assert node.planner is None
    # Configure again with other parameters: a fresh planner.
    assert all(r.successful for r in driver.set_parameters(mode='fixed'))
    assert change(driver, Transition.TRANSITION_CONFIGURE) and change(driver, Transition.TRANSITION_ACTIVATE)
    assert driver.wait_ready()
    reply, _ = solve_ok(driver, 20 * KMH, 0.5)
    assert reply['mode'] == 'fixed' and reply['strategy'] == 'soc_png'


def test_lifecycle_configure_fails_with_bad_parameters_and_can_be_retried(lifecycle):
    node, driver = lifecycle(vehicle_config='/nonexistent/vehicle.yaml')
    assert not change(driver, Transition.TRANSITION_CONFIGURE)
    assert state(driver) == 'unconfigured'
    assert all(r.successful for r in driver.set_parameters(vehicle_config=''))
    assert change(driver, Transition.TRANSITION_CONFIGURE) and state(driver) == 'inactive'
