"""The reconstruction node's inputs: taken in batches by a thread of their own, never waited on.

Why (measured): :class:`PolledInputs` and :class:`InputPoller`. The poller calls
:func:`take_queued` at ``input_poll_rate``; each input's default QoS is :func:`input_qos`,
which rclpy's QoS overrides may change per input.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

from rclpy.callback_groups import CallbackGroup
from rclpy.exceptions import InvalidHandle
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.subscription import Subscription

INPUT_DEPTH = 10  # 100 ms of a 100 Hz input: twice one 20 Hz poll period
MAX_TAKES_PER_POLL = 4 * INPUT_DEPTH  # per input and poll: a flood cannot hold the timer


class PolledInputs(CallbackGroup):
    """The group of the input subscriptions: the executor never waits on them.

    rclpy's executor rebuilds its wait set in Python on every wake, ~0.5 ms each; woken by
    every message (camera group at 15 Hz, joint_states and tactile at 100 Hz) the node spent 13 % of
    a core idle and stole the GIL from the reconstruction. :class:`InputPoller` takes every
    queued message at ``input_poll_rate`` instead (:func:`take_queued`): one wake per period,
    whatever the input rates. The price is up to one period (50 ms at 20 Hz) of extra age, well
    below ``joint_max_age``; the depth-10 queues hold two periods of a 100 Hz input.

    The subscriptions' QoS event handlers (incompatible QoS or type warnings) belong to the
    group too and are never waited on: their status condition stays triggered while data
    waits in the reader, so the executor woke without end between polls (68 % of a core
    measured). An input that hears nothing shows as ``rate_<input>_hz: 0.0`` in diagnostics.
    """

    def can_execute(self, entity: Any) -> bool:
        return False

    def beginning_execution(self, entity: Any) -> bool:
        return False

    def ending_execution(self, entity: Any) -> None:
        pass


def input_qos() -> QoSProfile:
    """The inputs' default QoS: sensor data (best effort, volatile), keep last 10."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=INPUT_DEPTH,
        reliability=ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.VOLATILE,
    )


def take_queued(inputs: list[tuple[str, Subscription, Any]], fail: Any) -> None:
    """Take every queued message of each ``(key, subscription, callback)`` input (oldest
    first, at most :data:`MAX_TAKES_PER_POLL`) and hand it to its callback; an exception in a
    callback goes to ``fail(kind, message)``, one message must not stop the executor."""
    for _, sub, callback in inputs:
        for _ in range(MAX_TAKES_PER_POLL):
            try:
                with sub.handle:
                    taken = sub.handle.take_message(sub.msg_type, sub.raw)
            except InvalidHandle:  # destroyed by a deactivation meanwhile
                break
            if taken is None:
                break
            try:
                callback(taken[0])
            except Exception as exc:  # one message must not stop the executor
                fail("internal_error", f"{sub.topic_name}: {type(exc).__name__}: {exc}")


class InputPoller:
    """A daemon thread that calls ``poll()`` every ``period_s`` until :meth:`stop`.

    Not an executor timer: each executor wake costs about 1 ms of Python (the wait set rebuilt,
    the timer's task), measured as 1 % of a core per 10 Hz of polling (``physgen bench node``,
    idle CPU 3.4-3.6 % at 10 Hz against 4.2-4.6 % at 20 Hz); this thread's wake is
    an ``Event.wait`` timing out. ``poll`` must not raise (:func:`take_queued` hands errors to
    its ``fail``); if it does, the exception is given to ``on_error`` and polling goes on.
    """

    def __init__(
        self,
        poll: Callable[[], None],
        period_s: float,
        on_error: Callable[[BaseException], None],
        name: str = "input_poller",
    ) -> None:
        if not period_s > 0:
            raise ValueError(f"the poll period must be > 0, got {period_s}")
        self._poll, self._period, self._on_error = poll, float(period_s), on_error
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name=name, daemon=True)

    def start(self) -> None:
        self._thread.start()

    def _loop(self) -> None:
        # at fixed times (the poll's own duration does not stretch the period); Event.wait,
        # not a sleep, so that stop() ends the wait at once
        due = time.monotonic() + self._period
        while not self._stop.wait(max(0.0, due - time.monotonic())):
            due += self._period
            if due < time.monotonic():  # fell behind (a stalled process): no burst to catch up
                due = time.monotonic() + self._period
            try:
                self._poll()
            except Exception as exc:  # a bug must not end the node's inputs
                try:
                    self._on_error(exc)
                except Exception:  # e.g. logging after rclpy's shutdown: nothing to tell
                    pass

    def stop(self, timeout: float = 5.0) -> None:
        """End the thread and wait for the poll in flight (the handles go after this)."""
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout)
