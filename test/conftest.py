"""Shared fixtures of the core tests: the bundled vehicle and one planner per mode (built once)."""

import os
import sys

import pytest

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from hev_cruise_planner.planning.periodic import CruisePlanner  # noqa: E402
from hev_cruise_planner.vehicle.loader import load_params  # noqa: E402


def pytest_configure(config):
    # scripts/test.sh runs the suite in two passes: the tests without this mark on a pool of worker processes
    # (pytest-xdist, one per CPU), then these alone. A test is marked when its outcome depends on the wall clock
    # (real ROS nodes, their timers and discovery; a deadline in seconds), which a busy neighbour would move.
    config.addinivalue_line('markers', 'wall_clock: outcome depends on the wall clock; runs alone, after the rest')


@pytest.fixture(scope='session')
def params():
    return load_params()


@pytest.fixture(scope='session')
def free_planner(params):
    return CruisePlanner(params, mode='free')


@pytest.fixture(scope='session')
def fixed_planner(params):
    return CruisePlanner(params, mode='fixed')


@pytest.fixture(scope='session')
def solved(free_planner, fixed_planner):
    """Memoised solves: solved('free', 20) -> Plan at 20 km/h, SOC 0.5."""
    cache = {}

    def get(mode, speed_kmh, soc0=0.5):
        key = (mode, speed_kmh, soc0)
        if key not in cache:
            planner = free_planner if mode == 'free' else fixed_planner
            cache[key] = planner.solve(speed_kmh / 3.6, soc0)
        return cache[key]
    return get
