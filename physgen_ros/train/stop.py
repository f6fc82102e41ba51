"""Stopping a training run on SIGTERM / SIGINT without losing the step in flight.

:func:`~physgen_ros.train.trainer.fit` enters :class:`StopOnSignal` around its loop, checks
:func:`stop_requested` after each step, and on a stop saves the state at that step and
returns.

Loader workers (:func:`worker_init`) ignore both signals: a SIGTERM to the whole process
group (a session ending, ``pkill -f``) would otherwise end them mid-step, and the loader's
SIGCHLD handler would raise in the trainer wherever it is (inside ``backward``, say), before
it can save. ``fit`` shuts its loader down itself when it leaves (the workers get their stop
sentinel): left to interpreter exit, multiprocessing would ``terminate`` them with SIGTERM,
which they ignore, and wait forever.
"""

from __future__ import annotations

import signal
import threading
from typing import Any

from physgen_ros.train.distributed import DistInfo, any_rank
from physgen_ros.train.state import seed_worker


class StopOnSignal:
    """SIGTERM and SIGINT during ``trainer.fit`` finish the step in flight, save, and return.

    A session that ends kills what still runs; a save every 100 steps would lose up to 100
    steps (10 minutes of one core at 6 s/step) each time. With this the state is saved at the
    step the signal arrived in (the same state a scheduled save writes there: the resumed run
    continues as if never stopped). Only on the main thread (signals cannot be caught
    elsewhere); the previous handlers come back on exit.
    """

    SIGNALS = (signal.SIGTERM, signal.SIGINT)

    def __init__(self) -> None:
        self.received: str | None = None
        self._previous: dict[int, Any] = {}

    def _handle(self, signum: int, frame: Any) -> None:
        if self.received:  # a second signal: stop now, without saving
            raise SystemExit(128 + signum)
        self.received = signal.Signals(signum).name

    def __enter__(self) -> StopOnSignal:
        if threading.current_thread() is threading.main_thread():
            for sig in self.SIGNALS:
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()


def worker_init(worker_id: int) -> None:
    """Loader ``worker_init_fn``: ignore SIGTERM / SIGINT (module docstring), then seed."""
    for sig in StopOnSignal.SIGNALS:
        signal.signal(sig, signal.SIG_IGN)
    seed_worker(worker_id)


def stop_requested(stop: StopOnSignal, dist_info: DistInfo) -> bool:
    """Whether any rank got a stop signal (all ranks then save and leave at the same step)."""
    return any_rank(stop.received is not None, dist_info)
