"""A job queue served by whichever thread calls :meth:`MainThreadJobs.serve` (ROS-free).

Measured on this machine (shipped model, 2 cores): the same reconstruction takes 1.8 s on the
process's main thread and 2.8–3.1 s on any other thread, with the main thread idle in
``join`` meanwhile (torch 2.13 CPU, bf16 autocast; not denormals, not the thread count, not
warm-up order — the cause is inside torch/OpenMP). So the node's console script runs the ROS
executor on a background thread and serves reconstructions on the main thread; nodes embedded
in someone else's process keep a worker thread (``ThreadPoolExecutor``), which this class
mirrors (``submit``, ``shutdown``).
"""

from __future__ import annotations

import queue
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any


class MainThreadJobs:
    """``submit(fn)`` from any thread; ``serve(stop)`` runs the jobs, one at a time, in order."""

    def __init__(self, poll_s: float = 0.1) -> None:
        self._queue: queue.SimpleQueue[tuple[Callable[[], Any], Future] | None] = (
            queue.SimpleQueue()
        )
        self._poll_s = poll_s
        self._closed = False

    def submit(self, fn: Callable[[], Any]) -> Future:
        """Queue ``fn``; its Future completes when the serving thread has run it."""
        future: Future = Future()
        if self._closed:
            future.cancel()
            future.set_running_or_notify_cancel()
            return future
        self._queue.put((fn, future))
        return future

    def serve(self, stop: Callable[[], bool]) -> None:
        """Run queued jobs on the calling thread until ``stop()`` is true or :meth:`shutdown`."""
        while not self._closed and not stop():
            try:
                job = self._queue.get(timeout=self._poll_s)
            except queue.Empty:
                continue
            if job is None:
                break
            fn, future = job
            if not future.set_running_or_notify_cancel():
                continue
            try:
                result = fn()
            except BaseException as exc:  # handed to the submitter, like ThreadPoolExecutor
                future.set_exception(exc)
                if isinstance(exc, KeyboardInterrupt):
                    raise  # SIGINT on the serving (main) thread: stop serving, as it asks
            else:
                # apart from the try: a SIGINT that lands while set_result runs the Future's
                # done-callbacks must leave as a KeyboardInterrupt, not as a second
                # set_exception on a finished Future (InvalidStateError: exit code 1)
                future.set_result(result)

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = True) -> None:
        """Stop serving and cancel the jobs not yet started (their submitters see a
        cancelled Future, never a hang). ``wait`` and ``cancel_futures`` mirror
        ``ThreadPoolExecutor.shutdown``; the serving thread finishes the job it is running."""
        self._closed = True
        while True:
            try:
                job = self._queue.get_nowait()
            except queue.Empty:
                break
            if job is not None:
                job[1].cancel()
        self._queue.put(None)  # wakes a serve() blocked in get()
