"""XELA's own ROS 2 server (``xela_server_ros2``): its ``SensStream`` messages, a rosbags
typestore that reads them, and feeding them to the same :class:`~physgen_ros.touch.xela.XelaDecoder`
the CAN path uses (bags recorded off the server replay through the CAN decoder's baselines and
contact detection).
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

from physgen_ros.touch.xela import XelaDecoder

SENSSTREAM = "xela_server_ros2/msg/SensStream"
XELA_MSG_DEFS = {
    SENSSTREAM: "SensorFull[] sensors\n",
    "xela_server_ros2/msg/SensorFull": (
        "uint32 message\nfloat64 time\nstring model\nuint8 sensor_pos\n"
        "Taxel[] taxels\nForces[] forces\n"
    ),
    "xela_server_ros2/msg/Taxel": "uint16 x\nuint16 y\nuint16 z\n",
    "xela_server_ros2/msg/Forces": "float32 x\nfloat32 y\nfloat32 z\n",
}


def xela_typestore() -> Any:
    """A rosbags typestore (ROS 2 Jazzy) that also knows the ``xela_server_ros2`` messages."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    types: dict = {}
    for name, text in XELA_MSG_DEFS.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


def update_from_sensstream(decoder: XelaDecoder, msg: Any,
                           sensor_ids: Mapping[int, int] | None = None) -> int:
    """Feed one ``SensStream`` message (rosbags- or rclpy-deserialised) to ``decoder``.

    Parameters
    ----------
    decoder : XelaDecoder
    msg : SensStream
        ``msg.sensors[k].taxels[t]`` becomes the reading of the sensor's t-th taxel (sensor-file
        order); ``SensorFull.time`` [s, server clock] is the stamp.
    sensor_ids : mapping, optional
        ``sensor_pos → sensor_id``; identity when omitted (server positions = board numbers).

    Returns
    -------
    int
        Readings accepted; the rest are counted in ``decoder.rejected``.
    """
    accepted = 0
    for sensor in msg.sensors:
        pos = int(sensor.sensor_pos)
        sid = pos if sensor_ids is None else sensor_ids.get(pos, -1)
        known = [s for s in decoder.hand.sensors if s.sensor_id == sid]
        if not known:
            decoder.rejected["unknown_id"] += len(sensor.taxels)
            continue
        taxel_ids = known[0].taxel_ids
        for t, taxel in enumerate(sensor.taxels):
            if t >= len(taxel_ids):
                decoder.rejected["unknown_id"] += 1
                continue
            accepted += decoder.update(sid, int(taxel_ids[t]), taxel.x, taxel.y, taxel.z,
                                       stamp=float(sensor.time))
    return accepted


def read_sensstream_bag(path: str | Path, topic: str = "/xServTopic") -> Iterator[tuple[int, Any]]:
    """Yield ``(t_ns, SensStream)`` from a bag recorded off XELA's server (any rosbags storage)."""
    from rosbags.highlevel import AnyReader

    with AnyReader([Path(path)], default_typestore=xela_typestore()) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        if not conns:
            topics = sorted({c.topic for c in reader.connections})
            raise ValueError(f"{path}: no topic {topic!r} (topics: {topics})")
        for conn, t_ns, raw in reader.messages(connections=conns):
            yield t_ns, reader.deserialize(raw, conn.msgtype)
