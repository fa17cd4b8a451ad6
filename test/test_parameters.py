"""The planner node's parameters are declared once (hev_cruise_planner.ros.parameters.PARAMETERS): the
parameter file, the docs' table and the node's ROS parameters all come from or agree with that declaration."""

import os
import re

import pytest
import yaml
from rcl_interfaces.msg import ParameterType
from ros_helpers import node_starter

from hev_cruise_planner.ros import parameters
from hev_cruise_planner.ros.node import CruisePlannerNode

pytestmark = pytest.mark.wall_clock     # real nodes on the wall clock: runs alone (conftest)

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def read(*path):
    with open(os.path.join(REPO, *path), encoding='utf-8') as f:
        return f.read()


def test_the_parameter_file_is_the_rendered_declaration():
    text = read('config', 'planner.yaml')
    regenerate = 'python -m hev_cruise_planner.ros.parameters > config/planner.yaml'
    assert text == parameters.planner_yaml(), regenerate
    values = yaml.safe_load(text)['hev_cruise_planner']['ros__parameters']
    assert values == parameters.defaults()
    for name, value in values.items():        # a double stays a double (ROS refuses 20 for a double)
        assert type(value) is type(parameters.PARAMETERS[name].default), name


def test_the_docs_table_lists_every_parameter_with_its_default():
    table = [line for line in read('docs', 'node.md').splitlines() if line.startswith('| `')]
    for name, d in parameters.PARAMETERS.items():
        rows = [row for row in table if row.startswith(f'| `{name}` |')]
        assert len(rows) == 1, name
        shown = '""' if d.default == '' else str(d.default)
        assert re.search(rf'\| `{re.escape(shown)}` \|', rows[0]), (name, rows[0])


class _Silent:
    def __init__(self, ctx, namespace):
        pass

    def close(self):
        pass


def test_the_node_declares_exactly_these_parameters_with_their_ranges():
    with node_starter(CruisePlannerNode, _Silent) as start:
        node, _ = start({})
        for name, d in parameters.PARAMETERS.items():
            descriptor = node.describe_parameter(name)
            assert node.get_parameter(name).value == d.default
            assert descriptor.description == d.description and descriptor.additional_constraints == d.constraint
            if d.value_range is None:
                assert not descriptor.floating_point_range and not descriptor.integer_range
            elif descriptor.type == ParameterType.PARAMETER_DOUBLE:
                (r,) = descriptor.floating_point_range
                assert (r.from_value, r.to_value) == d.value_range
            else:
                (r,) = descriptor.integer_range
                assert (r.from_value, r.to_value) == d.value_range
        own = set(node._parameters) - {'use_sim_time', 'start_type_description_service'}     # rclpy's own
        assert own == set(parameters.PARAMETERS)
