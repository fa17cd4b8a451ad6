"""The process around a node: run it on a SingleThreadedExecutor until SIGINT or SIGTERM, with the process's
own signal handling (the planner's, the lifecycle node's and vehicle_sim's console scripts)."""

from __future__ import annotations

import os
import signal
import sys

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions

SPIN_SLICE_S = 0.1          # how often the spin loop looks at the stop flag (the exit latency on a signal)


def _one_line(exc: Exception) -> str:
    return ' '.join(str(exc).split())


def run(make_node, logger_name: str, args=None, start_errors=(ParameterException,)) -> int:
    """Run one node on a SingleThreadedExecutor until SIGINT or SIGTERM; the exit status.

    ``start_errors``: what ``make_node`` raises for a bad parameter or file (one line "cannot start: ...",
    status 1; any other exception is logged with its type, also status 1).

    The process's own handlers take the signals (rclpy's are not installed): during start-up the process
    exits at once (status 0, one line); afterwards they only set a flag that the spin loop checks every
    SPIN_SLICE_S, so the context is shut down by this function alone, after the executor has stopped (no
    RCLError race). A signal during a solve (``node.solving``) exits at once without waiting for the solver,
    whose plan nobody will receive.
    """
    state = {'spinning': False, 'stop': None}

    def on_signal(signum, _frame):
        state['stop'] = signal.Signals(signum).name
        if not state['spinning']:
            # Start-up (imports done, rclpy and the planner being built): nothing to hand over and no
            # safe point to unwind to inside rclpy or CasADi, so leave at once.
            sys.stderr.write(f"{state['stop']} during start-up: exiting\n")
            sys.stderr.flush()
            os._exit(0)

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    logger = rclpy.logging.get_logger(logger_name)
    node = executor = None
    status = 0
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
        try:
            node = make_node()
        except start_errors as exc:   # a bad --params-file / -p value: say which
            logger.fatal(f'cannot start: {_one_line(exc)}')
            status = 1
        except Exception as exc:  # noqa: BLE001 - e.g. malformed --ros-args: one line, no traceback
            logger.fatal(f'cannot start: {type(exc).__name__}: {_one_line(exc)}')
            status = 1
        if node is not None:
            executor = SingleThreadedExecutor()
            executor.add_node(node)
            state['spinning'] = True
            while state['stop'] is None:
                try:
                    executor.spin_once(timeout_sec=SPIN_SLICE_S)
                except ExternalShutdownException:
                    break
                except Exception as exc:  # noqa: BLE001 - a failing callback (e.g. in rclpy's parameter service)
                    if not rclpy.ok():
                        break
                    node.get_logger().error(f'callback failed, node keeps running: {type(exc).__name__}: '
                                            f'{_one_line(exc)}')
    finally:
        for sig in previous:                     # a second signal while cleaning up changes nothing
            signal.signal(sig, signal.SIG_IGN)
    abandoned = node is not None and getattr(node, 'solving', False)    # a planner in a solve
    if state['stop']:
        logger.info(f"{state['stop']}: exiting" + (' during a solve: its plan is discarded, nothing is published'
                                                   if abandoned else ''))
    try:
        if executor is not None:
            executor.shutdown(timeout_sec=0.0)
        if node is not None:
            node.destroy_node()
    finally:
        rclpy.try_shutdown()
    if abandoned:
        # The solver cannot be interrupted; don't make a Ctrl-C or SIGTERM wait up to max_wall_time_s for
        # a plan nobody will receive. Exit without joining the solver thread.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(0)
    return status
