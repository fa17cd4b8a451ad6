"""The node's threads besides the executor: the solve worker, and the input group that keeps a flood of
input messages from starving it.

Execution model: one executor thread (a SingleThreadedExecutor) runs every ROS callback; the solves run in
one worker thread (:class:`SolveWorker`), which computes plain Python/NumPy objects and never calls rcl.
An executor callback hands a job to the worker and awaits it (``await worker.submit(job)``).
"""

from __future__ import annotations

import math
import queue
import threading
import time

from rclpy.callback_groups import ReentrantCallbackGroup

from .jobs import internal_error

JOB_POLL_S = 0.01      # an executor callback awaiting a worker job sleeps this long at most between checks, s
INPUT_PERIOD_DURING_SOLVE_S = 0.1   # during a solve each input topic is taken at most this often


class PendingJob:
    """A job submitted to :class:`SolveWorker`, awaited by an executor callback (``await worker.submit(job)``).

    rclpy's executor (Jazzy) resumes every coroutine that awaits an unfinished future at each turn of its
    loop, and with such a task pending the loop does not block: in the node it turned 10,000 times a second,
    spent a whole core and took the GIL from the worker (a closed-loop build of 1.2 s took 4-9 s in the node, a
    re-plan 170-180 ms instead of a few). Each time the executor resumes this one, it first waits up to
    JOB_POLL_S for the job to finish, with the GIL released, so the executor thread sleeps while the worker
    runs; the other callbacks are served between these waits, at most JOB_POLL_S late."""

    def __init__(self):
        self._outcome = None
        self._finished = threading.Event()

    def finish(self, outcome) -> None:
        self._outcome = outcome
        self._finished.set()

    def __await__(self):
        while not self._finished.wait(JOB_POLL_S):
            yield
        return self._outcome


class SolveWorker:
    """One thread that runs jobs in order; ``submit`` returns a :class:`PendingJob`, finished by the thread,
    which then calls ``wake`` (a guard-condition trigger) so the executor resumes the awaiting callback.
    A job that raises finishes with an ``internal`` Outcome.

    :meth:`run` is how the node uses it: one job at a time, ``busy`` from the submission until the awaiting
    callback has its result back (on the executor thread, so nothing else starts before it has published)."""

    def __init__(self, wake):
        self._wake = wake
        self._jobs: queue.SimpleQueue = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._run, name='hev_cruise_planner_solver', daemon=True)
        self._thread.start()
        self.busy = False

    def submit(self, job) -> PendingJob:
        pending = PendingJob()
        self._jobs.put((job, pending))
        return pending

    async def run(self, job):
        """Await ``job()`` in the worker, ``busy`` meanwhile; its Outcome (or result)."""
        self.busy = True
        try:
            return await self.submit(job)
        finally:
            self.busy = False

    def _run(self) -> None:
        while True:
            item = self._jobs.get()
            if item is None:
                return
            job, pending = item
            try:
                outcome = job()
            except Exception as exc:  # noqa: BLE001 - a bug in a solve must not end the worker
                outcome = internal_error(exc)
            pending.finish(outcome)
            try:
                self._wake()
            except Exception:  # noqa: BLE001 - the node is being destroyed: nobody waits for the answer
                pass

    def stop(self, timeout_s: float = 1.0) -> None:
        self._jobs.put(None)
        self._thread.join(timeout=timeout_s)


class InputGroup(ReentrantCallbackGroup):
    """The input subscriptions' group: while a solve runs, each input is taken at most every
    INPUT_PERIOD_DURING_SOLVE_S (the executor leaves it out of the wait set in between, and the depth-1
    reader keeps only the latest sample), so a flood of messages cannot starve the solver of the GIL.
    Between solves every message is taken at once. The latest value always wins."""

    def __init__(self, solving):
        super().__init__()
        self._solving = solving
        self._last: dict[int, float] = {}

    def can_execute(self, entity) -> bool:
        return (not self._solving() or
                time.monotonic() - self._last.get(id(entity), -math.inf) >= INPUT_PERIOD_DURING_SOLVE_S)

    def beginning_execution(self, entity) -> bool:
        self._last[id(entity)] = time.monotonic()
        return super().beginning_execution(entity)
