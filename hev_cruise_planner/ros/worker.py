"""The node's threads besides the executor: the solve worker, and the pacing that keeps a flood of input
messages from starving it.

Execution model: one executor thread (a SingleThreadedExecutor) runs every ROS callback; the solves run in
one worker thread (:class:`SolveWorker`), which computes plain Python/NumPy objects and never calls rcl.
An executor callback hands a job to the worker and awaits its rclpy Future (``await worker.run(job)``);
the worker completes the future and wakes the executor (``Executor.wake``), whose next turn resumes the
awaiting callback first: it publishes and answers as soon as the job is done. While the worker solves, the executor
thread blocks in its wait set (nothing in it is ready), so it takes neither CPU nor the GIL from the worker.

That needs every subscription to stay in the wait set: rclpy's executor leaves out an entity whose callback
group refuses it, and with rmw_fastrtps a subscription left out while a message waits in its reader makes
the wait return at once with nothing ready, over and over (measured: a whole core, thousands of turns a
second, which is what a callback group that throttled the inputs did during a solve). So the inputs are
paced by :class:`InputPacer` inside their callbacks instead.
"""

from __future__ import annotations

import math
import queue
import threading
import time

from rclpy.task import Future

from .jobs import internal_error

INPUT_PERIOD_DURING_SOLVE_S = 0.1   # during a solve each input topic is taken at most this often


class SolveWorker:
    """One thread that runs jobs in order. ``submit(job)`` returns an rclpy Future that the thread completes
    with ``job()``'s result (a job that raises gives an ``internal`` Outcome), then it calls ``wake`` (the
    node's executor's ``wake``) so that the executor resumes the awaiting callback at once.

    :meth:`run` is how the node uses it: one job at a time, ``busy`` from the submission until the awaiting
    callback has its result back (on the executor thread, so nothing else starts before it has published)."""

    def __init__(self, wake):
        self._wake = wake
        self._jobs: queue.SimpleQueue = queue.SimpleQueue()
        self._idle = threading.Event()            # set while no job is queued or running
        self._idle.set()
        self.busy = False
        self._thread = threading.Thread(target=self._run, name='hev_cruise_planner_solver', daemon=True)
        self._thread.start()

    def submit(self, job) -> Future:
        future = Future()
        self._idle.clear()
        self._jobs.put((job, future))
        return future

    async def run(self, job):
        """Await ``job()`` in the worker, ``busy`` meanwhile; its result."""
        self.busy = True
        try:
            return await self.submit(job)
        finally:
            self.busy = False

    def wait_idle(self, timeout_s: float) -> None:
        """Block (the GIL released) until no job runs, at most ``timeout_s``."""
        if timeout_s > 0:
            self._idle.wait(timeout_s)

    def _run(self) -> None:
        while True:
            item = self._jobs.get()
            if item is None:
                return
            job, future = item
            try:
                outcome = job()
            except Exception as exc:  # noqa: BLE001 - a bug in a solve must not end the worker
                outcome = internal_error(exc)
            future.set_result(outcome)
            if self._jobs.empty():
                self._idle.set()
            try:
                self._wake()
            except Exception:  # noqa: BLE001 - the node is being destroyed: nobody waits for the answer
                pass

    def stop(self, timeout_s: float = 1.0) -> None:
        self._jobs.put(None)
        self._thread.join(timeout=timeout_s)


def call_in_thread(fn, wake) -> Future:
    """Run ``fn()`` in a thread of its own; an rclpy Future that gets its result (or the exception it
    raised), after which ``wake()`` is called (the executor's wake, as for :class:`SolveWorker`)."""
    future = Future()

    def target():
        try:
            result = fn()
        except Exception as exc:  # noqa: BLE001 - handed to the awaiting callback
            result = exc
        future.set_result(result)
        try:
            wake()
        except Exception:  # noqa: BLE001 - the node is being destroyed
            pass
    threading.Thread(target=target, name='hev_cruise_planner_build', daemon=True).start()
    return future


class InputPacer:
    """While the worker is busy, each input topic is taken at most every INPUT_PERIOD_DURING_SOLVE_S: an
    input callback that comes sooner (a flood) keeps the value it took and then holds the executor thread,
    waiting for the worker to finish, for the rest of the period (the depth-1 reader meanwhile keeps only the
    latest sample, which is taken next). So a flood cannot starve the solver of the GIL, and the end of the
    solve is not delayed. Between solves every message is taken at once. The latest value always wins."""

    def __init__(self, worker: SolveWorker):
        self._worker = worker
        self._last: dict[str, float] = {}

    def pace(self, topic: str) -> None:
        """Call at the end of ``topic``'s callback."""
        if self._worker.busy:
            self._worker.wait_idle(self._last.get(topic, -math.inf) + INPUT_PERIOD_DURING_SOLVE_S - time.monotonic())
        self._last[topic] = time.monotonic()
