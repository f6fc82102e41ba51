"""``physgen replay BAG --live``: republish a recorded rosbag2 over DDS for the live node.

Where :func:`physgen_ros.replay.bag_replay.replay_bag` feeds a bag to the node's code in-process,
this feeds it to a running node over real topics: the bag's input topics (the same keys and
``--remap`` names as ``replay_bag``: ``topics`` maps a key to the bag's topic) are published under
the node's subscription names (``bag_replay.DEFAULT_TOPICS``, relative, so a ``namespace`` moves
them), at the recorded pace divided by ``rate``.

- Messages: the bag's CDR bytes are rclpy's serialisation, so each is decoded straight into its
  rclpy class (``rclpy.serialization.deserialize_message``); nothing is converted field by field.
- QoS: reliable, keep last 10, volatile — REP 2003's publisher side, which the node's
  best-effort sensor-data subscriptions match, and so does a reliable recorder or viewer (a
  best-effort publisher would not). Before the first message it waits up to
  ``wait_for_subscribers`` seconds for every topic to have a subscriber, then ``settle_s``
  more: a volatile reader drops what was published before it, too, had discovered the
  publisher (measured here: usually < 0.2 s, now and then ~3 s, a discovery resend). Its
  last act is to wait for reliable readers to acknowledge everything.
- Stamps: kept as recorded by default. The node compares stamps with each other (image, masks
  and camera_info within ``sync_slop``, joint_states and tactile at most ``max_age`` before the
  image), never with the clock, so recorded stamps pass, and its outputs then carry the bag's
  stamps: they line up with the bag, its ground truth and ``replay_bag``'s output.
  ``restamp=True`` shifts every header stamp of a pass by one offset (now − the pass's first
  log time), which keeps the recorded differences between topics exactly and makes stamps
  current, for consumers that compare them with now (tf lookups, a ``max_age`` against the
  clock). With ``loop`` and recorded stamps each pass repeats the same stamps, and a consumer
  that keeps the newest group (ours does) sees nothing new after the first pass: loop with
  ``restamp=True``.
- Bags: read through :class:`~physgen_ros.replay.bag_source.BagSource`, as ``replay_bag``: a cut or
  damaged bag publishes the complete messages it still holds, and ``log`` gets one line on
  what was recovered (before anything is published, unless the damage shows only part-way).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import rclpy
from rclpy.context import Context
from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message

from msg_adapters.factory import rclpy_class
from physgen_ros.replay.bag_replay import DEFAULT_TOPICS
from physgen_ros.replay.bag_source import BagSource

PUBLISHER_QOS = QoSProfile(
    reliability=ReliabilityPolicy.RELIABLE,
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    durability=DurabilityPolicy.VOLATILE,
)
_POLL_S = 0.05  # how often a wait checks for shutdown
ACK_TIMEOUT_S = 1.0  # per topic, at the end: reliable readers' acknowledgements


def _sleep_until(deadline: float, context: Context) -> bool:
    """Sleep until ``time.monotonic() >= deadline``; False when the context shut down first."""
    while (left := deadline - time.monotonic()) > 0:
        if not context.ok():
            return False
        time.sleep(min(left, _POLL_S))
    return context.ok()


def _shift(stamp: Any, offset_ns: int) -> None:
    ns = int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec) + offset_ns
    stamp.sec, stamp.nanosec = divmod(max(ns, 0), 1_000_000_000)


def replay_live(
    bag: str | Path,
    rate: float = 1.0,
    topics: dict[str, str] | None = None,
    context: Context | None = None,
    loop: bool = False,
    restamp: bool = False,
    namespace: str = "",
    wait_for_subscribers: float = 5.0,
    settle_s: float = 0.3,
    qos: QoSProfile = PUBLISHER_QOS,
    log: Callable[[str], None] | None = None,
) -> dict:
    """Publish ``bag``'s input topics at ``rate`` × the recorded pace; return the counts.

    Parameters
    ----------
    bag : rosbag2 folder (MCAP or sqlite3).
    rate : speed factor (2: twice as fast); must be > 0.
    topics : key → the bag's topic name, overriding ``bag_replay.DEFAULT_TOPICS`` (as
      ``replay_bag``).
    context : an initialised rclpy context to publish in; None: a private one, shut down after.
    loop : start again at the end until the context shuts down (or KeyboardInterrupt).
    restamp : shift header stamps to now, see the module docstring (default: recorded stamps).
    namespace : namespace of the publishing node; the topic names are relative to it.
    wait_for_subscribers : at most this many seconds [s] to wait for a subscriber on every
        topic before publishing (0: do not wait).
    settle_s : once every topic has one, wait this much longer [s]: the readers learn of the
        new publishers a little after it learns of them, and drop what comes before.
    qos : the publishers' QoS (default ``PUBLISHER_QOS``); a transient-local profile with a
        depth of a pass's messages per topic lets a transient-local reader that matched late
        still get every message.
    log : receives the one-line report when the bag had to be recovered (cut or damaged).

    Returns
    -------
    ``{"bag": path, "counts": {resolved topic: messages published}, "published": total,
    "passes": n, "wall_s": seconds spent publishing (after the wait), "span_s": the recorded
    span of one pass, "matched": {topic: subscribers when publishing started}}``, and
    ``"recovered"`` (``BagSource.recovery_summary``) when the bag was recovered.
    """
    bag = Path(bag)
    if not rate > 0:
        raise ValueError(f"rate must be > 0, got {rate}")
    if min(wait_for_subscribers, settle_s) < 0:
        raise ValueError("wait_for_subscribers and settle_s must be ≥ 0 s")
    if not bag.exists():
        raise FileNotFoundError(f"bag not found: {bag}")
    topic_of = {**DEFAULT_TOPICS, **(topics or {})}
    unknown = sorted(set(topic_of) - set(DEFAULT_TOPICS))
    if unknown:
        raise ValueError(f"unknown topic keys {unknown}; expected {sorted(DEFAULT_TOPICS)}")
    key_of = {topic: key for key, topic in topic_of.items()}
    own = context is None
    if own:
        context = Context()
        rclpy.init(context=context)
    node = None
    try:
        node = rclpy.create_node("physgen_replay", namespace=namespace, context=context)
        with BagSource(bag, log) as reader:
            if not reader.is2:
                raise ValueError(f"{bag} is a ROS 1 bag: live replay needs a rosbag2")
            conns = {t: m for t, m in reader.topics.items() if t in key_of}
            if not conns:
                raise ValueError(
                    f"{bag} has none of the topics {sorted(key_of)}; topics: "
                    f"{sorted(reader.topics)}"
                )
            # one publisher per node input (a topic's connections share one type)
            out_of: dict[str, str] = {}
            classes: dict[str, type] = {}
            pubs: dict[str, Any] = {}
            for topic, msgtype in conns.items():
                name = DEFAULT_TOPICS[key_of[topic]]
                cls = classes.setdefault(msgtype, rclpy_class(msgtype))
                if name not in pubs:
                    pubs[name] = node.create_publisher(cls, name, qos)
                out_of[topic] = name
            # messages published before discovery are lost; wait for every reader
            deadline = time.monotonic() + wait_for_subscribers
            while any(p.get_subscription_count() == 0 for p in pubs.values()):
                if time.monotonic() >= deadline or not context.ok():
                    break
                time.sleep(_POLL_S)
            matched = {n: p.get_subscription_count() for n, p in pubs.items()}
            if all(matched.values()):
                # the match seen here is the writer's side; the readers' side can lag
                _sleep_until(time.monotonic() + settle_s, context)
            resolved = {n: p.topic_name for n, p in pubs.items()}
            counts = dict.fromkeys(pubs, 0)
            passes, span_ns = 0, 0
            t_start = time.monotonic()
            running = context.ok()
            while running:
                t_pass, first_ns, offset_ns = time.monotonic(), None, 0
                for topic, msgtype, t_ns, raw in reader.messages(conns):
                    if first_ns is None:
                        first_ns = t_ns
                        if restamp:
                            offset_ns = node.get_clock().now().nanoseconds - first_ns
                    span_ns = max(span_ns, t_ns - first_ns)
                    if not _sleep_until(t_pass + (t_ns - first_ns) * 1e-9 / rate, context):
                        running = False
                        break
                    cls = classes.get(msgtype) or classes.setdefault(msgtype, rclpy_class(msgtype))
                    msg = deserialize_message(bytes(raw), cls)
                    if restamp and hasattr(msg, "header"):
                        _shift(msg.header.stamp, offset_ns)
                    name = out_of[topic]
                    pubs[name].publish(msg)
                    counts[name] += 1
                else:
                    passes += 1
                    running = loop and first_ns is not None and context.ok()
            wall_s = time.monotonic() - t_start
            # a reliable writer destroyed before its readers acknowledged drops the tail
            for p in pubs.values():
                p.wait_for_all_acked(Duration(seconds=ACK_TIMEOUT_S))
            recovered = reader.recovery_summary()
    finally:
        if node is not None:
            node.destroy_node()
        if own and context.ok():
            rclpy.shutdown(context=context)
    result = {
        "bag": str(bag),
        "counts": {resolved[n]: v for n, v in counts.items()},
        "published": sum(counts.values()),
        "passes": passes,
        "wall_s": wall_s,
        "span_s": span_ns * 1e-9,
        "matched": {resolved[n]: v for n, v in matched.items()},
    }
    if recovered is not None:
        result["recovered"] = recovered
    return result
