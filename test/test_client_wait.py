"""The client's wait for a service reply: ``ros.client.spin_until_done`` costs the same at every call.

Real rclpy and DDS in one process: a ``Trigger`` server on its own executor thread, a client node on a
``SingleThreadedExecutor`` that counts its spins. rclpy 7.1's ``spin_until_future_complete`` adds a done callback
to the future at every inner spin, and each becomes a task of the next wait: the spins per call grow with the
calls made before (the second test shows it on the pinned rclpy, the reason for the first).
"""

from __future__ import annotations

import threading
import time

import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from ros_helpers import IN_PROCESS_DOMAIN_ID, unique_namespace
from std_srvs.srv import Trigger

from hev_cruise_planner.ros.client import SPIN_SLICE_S, spin_until_done

pytestmark = pytest.mark.wall_clock     # real nodes on the wall clock: runs alone (conftest)

CALLS = 150


class CountingExecutor(SingleThreadedExecutor):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.spins = 0

    def _spin_once_impl(self, *args, **kwargs):
        self.spins += 1
        return super()._spin_once_impl(*args, **kwargs)


@pytest.fixture
def server_and_client():
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=IN_PROCESS_DOMAIN_ID)
    ns = unique_namespace()
    server = Node('trigger_server', namespace=ns, context=context)
    server.create_service(Trigger, 'solve', lambda req, resp: setattr(resp, 'success', True) or resp)
    server_exec = SingleThreadedExecutor(context=context)
    server_exec.add_node(server)
    thread = threading.Thread(target=server_exec.spin, daemon=True)
    thread.start()
    client_node = Node('waiting_client', namespace=ns, context=context)
    client = client_node.create_client(Trigger, 'solve')
    executor = CountingExecutor(context=context)
    executor.add_node(client_node)
    assert client.wait_for_service(timeout_sec=10.0)
    try:
        yield client, executor
    finally:
        executor.shutdown()
        server_exec.shutdown()
        thread.join(timeout=5.0)
        client_node.destroy_node()
        server.destroy_node()
        rclpy.try_shutdown(context=context)


def spins_per_call(client, executor, wait) -> tuple[list[int], list[float]]:
    """(spins, wall time s) of each call."""
    spins, walls = [], []
    for _ in range(CALLS):
        before, t0 = executor.spins, time.monotonic()
        future = client.call_async(Trigger.Request())
        wait(executor, future)
        assert future.done() and future.result().success
        spins.append(executor.spins - before)
        walls.append(time.monotonic() - t0)
    return spins, walls


def test_spin_until_done_costs_the_same_at_every_call(server_and_client):
    client, executor = server_and_client
    spins, walls = spins_per_call(client, executor, lambda ex, f: spin_until_done(ex, f, 10.0))
    # each spin either takes an event of this call (the reply; a few others at most) or waits out a slice of
    # SPIN_SLICE_S: so never more than a handful plus one per slice the call took, at the first call or the 150th
    # (however loaded the machine; rclpy's wait below needs hundreds by the 100th call)
    bound = [5 + int(w / SPIN_SLICE_S) for w in walls]
    assert all(n <= b for n, b in zip(spins, bound)), [(n, b) for n, b in zip(spins, bound) if n > b]


def test_rclpy_spin_until_future_complete_costs_more_at_every_call(server_and_client):
    """Why spin_until_done exists (rclpy 7.1.x, as pinned): if this fails, rclpy no longer accumulates done
    callbacks and ros.client's docstring and docs/performance.md ("Node") are out of date."""
    client, executor = server_and_client
    spins, _walls = spins_per_call(client, executor, lambda ex, f: ex.spin_until_future_complete(f, timeout_sec=10.0))
    assert sum(spins[-50:]) > 5 * sum(spins[:50]), spins
