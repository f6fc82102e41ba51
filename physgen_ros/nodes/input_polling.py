"""The reconstruction node's inputs: taken in batches by a timer, never waited on.

Why (measured): :class:`PolledInputs`. The node's ``input_poll_rate`` timer calls
:func:`take_queued`; each input's default QoS is :func:`input_qos`, which rclpy's QoS
overrides may change per input.
"""

from __future__ import annotations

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
    a core idle and stole the GIL from the reconstruction. A timer takes every queued message at
    ``input_poll_rate`` instead (:func:`take_queued`): one wake per period, whatever the input
    rates. The price is up to one period (50 ms at 20 Hz) of extra age, well below
    ``joint_max_age``; the depth-10 queues hold two periods of a 100 Hz input. Measured (``physgen
    bench node``, 20 s idle): 5.1 % of a core at 50 Hz, 3.5 % at 20 Hz.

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
