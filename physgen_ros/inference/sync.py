"""Time synchronisation of the node's inputs (ROS-free; message_filters is not available).

- :class:`ApproximateTimeSync` groups one message per stream (image, masks, camera_info) whose
  stamps lie within ``slop`` of each other. Each new message is a pivot: for every other
  stream the buffered message closest in time is taken; the group is complete when all are
  within ``slop`` of the pivot. The newest complete group is kept — except that a group
  more than ``jump_ns`` (1 s) older than it replaces it: time went backwards (a looped bag, a
  simulator reset) or the kept group carried a bogus future stamp, which would otherwise
  hide every real group until the clock caught up.
- :class:`LatestBefore` answers "the latest message of this stream at or before time t, no
  older than ``max_age``" (joint_states, tactile relative to the image stamp) and says why not
  when there is none.

Stamps are integer nanoseconds. Both classes are thread-safe (callbacks and the worker thread).
"""

from __future__ import annotations

import bisect
import threading
from collections import deque
from collections.abc import Sequence
from typing import Any


class StaleInput(ValueError):
    """A required input is missing or too old; the message says which and by how much."""


class ApproximateTimeSync:
    """Newest group of messages, one per key, with stamps within ``slop_ns`` of each other."""

    def __init__(
        self,
        keys: Sequence[str],
        slop_ns: int,
        queue_size: int = 10,
        jump_ns: int = 1_000_000_000,
        history_size: int = 0,
        history_spacing_ns: int = 0,
    ) -> None:
        if not keys or len(set(keys)) != len(keys):
            raise ValueError(f"keys must be distinct and non-empty, got {list(keys)}")
        if slop_ns < 0 or queue_size < 1 or jump_ns <= slop_ns:
            raise ValueError("slop must be ≥ 0, queue_size ≥ 1 and jump > slop")
        if history_size < 0 or history_spacing_ns < 0:
            raise ValueError("history_size and history_spacing must be ≥ 0")
        # earlier complete groups for fusing frames of one grasp (``recent``), at least
        # ``history_spacing_ns`` apart so that a few of them span seconds of motion
        self._history: deque[tuple[int, dict[str, Any]]] = deque(maxlen=max(history_size, 1))
        self.history_size, self.history_spacing_ns = int(history_size), int(history_spacing_ns)
        self.jump_ns = int(jump_ns)
        self.keys = tuple(keys)
        self.slop_ns = int(slop_ns)
        self._queues: dict[str, deque[tuple[int, Any]]] = {
            k: deque(maxlen=queue_size) for k in self.keys
        }
        self._latest: tuple[int, dict[str, Any]] | None = None
        self._lock = threading.Lock()

    def add(self, key: str, stamp_ns: int, item: Any) -> dict[str, Any] | None:
        """Buffer a message; return the group it completes (key → item), if any."""
        if key not in self._queues:
            raise ValueError(f"unknown stream {key!r}; expected one of {self.keys}")
        with self._lock:
            self._queues[key].append((int(stamp_ns), item))
            group = {key: item}
            for other in self.keys:
                if other == key:
                    continue
                best = min(self._queues[other], key=lambda e: abs(e[0] - stamp_ns), default=None)
                if best is None or abs(best[0] - stamp_ns) > self.slop_ns:
                    return None
                group[other] = best[1]
            if (
                self._latest is None
                or stamp_ns >= self._latest[0]
                or self._latest[0] - stamp_ns > self.jump_ns
            ):
                if self._latest is not None and self._latest[0] - stamp_ns > self.jump_ns:
                    self._history.clear()  # time went backwards: another recording
                self._latest = (int(stamp_ns), group)
                if self.history_size and (
                        not self._history
                        or stamp_ns - self._history[-1][0] >= self.history_spacing_ns):
                    self._history.append((int(stamp_ns), group))
            return group

    def latest(self) -> tuple[int, dict[str, Any]] | None:
        """(pivot stamp, group) of the newest complete group, or None."""
        with self._lock:
            return self._latest

    def recent(self) -> list[tuple[int, dict[str, Any]]]:
        """Earlier complete groups than :meth:`latest`, newest first (``history_size`` at
        most, ``history_spacing_ns`` apart)."""
        with self._lock:
            if self._latest is None:
                return []
            return [h for h in reversed(self._history) if h[0] < self._latest[0]]

    def status(self) -> dict[str, int | None]:
        """Newest buffered stamp per stream (None: nothing received) — for error messages."""
        with self._lock:
            return {k: (q[-1][0] if q else None) for k, q in self._queues.items()}


class LatestBefore:
    """A time-ordered buffer of one stream, queried relative to another stream's stamp."""

    def __init__(self, name: str, max_age_ns: int, capacity: int = 200) -> None:
        if max_age_ns < 0 or capacity < 1:
            raise ValueError("max_age must be ≥ 0 and capacity ≥ 1")
        self.name, self.max_age_ns, self.capacity = name, int(max_age_ns), capacity
        self._stamps: list[int] = []
        self._items: list[Any] = []
        self._lock = threading.Lock()

    def add(self, stamp_ns: int, item: Any) -> None:
        """Insert in stamp order (messages may arrive out of order); keep the newest."""
        with self._lock:
            i = bisect.bisect_right(self._stamps, int(stamp_ns))
            self._stamps.insert(i, int(stamp_ns))
            self._items.insert(i, item)
            if len(self._stamps) > self.capacity:
                del self._stamps[0], self._items[0]

    def get(self, stamp_ns: int) -> tuple[int, Any]:
        """(stamp, item) of the latest message at or before ``stamp_ns`` within ``max_age``.

        Raises :class:`StaleInput` naming the stream and the gap when there is none.
        """
        with self._lock:
            if not self._stamps:
                raise StaleInput(f"no {self.name} received")
            i = bisect.bisect_right(self._stamps, int(stamp_ns)) - 1
            if i < 0:
                ahead = (self._stamps[0] - stamp_ns) / 1e9
                raise StaleInput(
                    f"no {self.name} at or before the image stamp (the oldest is {ahead:.3f} s "
                    "after it)"
                )
            age = stamp_ns - self._stamps[i]
            if age > self.max_age_ns:
                raise StaleInput(
                    f"{self.name} is stale: {age / 1e9:.3f} s older than the image "
                    f"(max {self.max_age_ns / 1e9:.3f} s)"
                )
            return self._stamps[i], self._items[i]
