"""A job queue served by whichever thread calls :meth:`MainThreadJobs.serve` (ROS-free).

Why one thread runs all of the node's torch work (measured on the shipped model, 2
cores, torch 2.13 CPU): torch's intra-op parallelism is libgomp, and libgomp keeps one thread
pool per thread that ever ran a parallel region. Once the process has more pool threads than
CPUs (two threads that ran torch ops, each with a pool of two), libgomp stops spinning at its
barriers and sleeps at once ("throttled" waits): every parallel region then waits for a
sleeping thread to be woken, and on this VM each wake costs host scheduling (steal time). The
same reconstruction took 1.2 s in a process where only the main thread had run torch and
1.8-2.1 s while a second, idle thread that had run one matmul was alive; during it the CPUs
sat 35 % idle instead of 1 %. The node hit exactly this: its ``/diagnostics`` timer resolved
``precision: auto`` on the executor thread (a matmul/conv probe), and every request after
that sampled 1.6-2.2× slower than offline (long taken for a "node overhead").

So every torch call of the node goes to one thread: reconstructions through :meth:`submit`,
the configure step's model load and precision probe through :meth:`call` (inline on the
owning thread, queued from any other, e.g. a lifecycle service on the executor thread). The
console script serves the jobs on the main thread; nodes embedded in someone else's process
keep a worker thread (``ThreadPoolExecutor``), which this class mirrors (``submit``,
``shutdown``).
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any


class MainThreadJobs:
    """``submit(fn)`` from any thread; ``serve(stop)`` runs the jobs, one at a time, in order.

    :meth:`call` runs inline on the thread that serves (or, before any serves, on the thread
    that created it: the one expected to serve).
    """

    def __init__(self, poll_s: float = 0.1) -> None:
        self._owner = threading.get_ident()  # the serving thread until serve() says otherwise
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

    def call(self, fn: Callable[[], Any]) -> Any:
        """``fn()`` on the serving thread: inline when called there (the console script's
        autostart, before it serves), else queued and waited for. Raises what ``fn`` raises,
        or ``CancelledError`` when the jobs were shut down before it ran."""
        if threading.get_ident() == self._owner:
            return fn()
        return self.submit(fn).result()

    def serve(self, stop: Callable[[], bool]) -> None:
        """Run queued jobs on the calling thread until ``stop()`` is true or :meth:`shutdown`."""
        self._owner = threading.get_ident()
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
