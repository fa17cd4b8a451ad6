"""Console-script entry points of the nodes: take SIGINT and SIGTERM before the heavy imports.

Importing rclpy, CasADi and the planner takes about a second; a signal in that time would otherwise end in
a ``KeyboardInterrupt`` traceback. Until :func:`hev_cruise_planner.ros.runner.run` installs its own handlers, a
signal exits at once with status 0 and one line. (The interpreter's own start-up, before this module runs,
about 0.2 s including the ROS wheels' re-exec, still has Python's default handling.)
"""

import os
import signal
import sys


def _exit_during_start_up(signum, _frame):
    sys.stderr.write(f'{signal.Signals(signum).name} during start-up: exiting\n')
    sys.stderr.flush()
    os._exit(0)


def _install():
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _exit_during_start_up)


def planner(args=None) -> int:
    """``planner``: the plain node."""
    _install()
    from .node import main
    return main(args)


def planner_lifecycle(args=None) -> int:
    """``planner_lifecycle``: the lifecycle node."""
    _install()
    from .lifecycle_node import main
    return main(args)


def vehicle_sim(args=None) -> int:
    """``vehicle_sim``: the simulated vehicle."""
    _install()
    from .vehicle_sim import main
    return main(args)
