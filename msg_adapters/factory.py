"""Building messages for either backend: rclpy (live node) or rosbags (bag files).

Reading needs no factory — rclpy and rosbags messages share field names, and every adapter
reads numeric sequences through ``numpy.asarray`` whether they are ``array.array``, lists or
numpy arrays. Writing does: rosbags wants its own dataclasses with every field given and numeric
arrays as numpy, rclpy wants its generated classes. A factory hides that difference behind
``make(typename, **fields)``.
"""

from __future__ import annotations

import importlib
from typing import Any

import numpy as np


def rclpy_class(typename: str) -> type:
    """The rclpy class of ``pkg/msg/Name`` (``ValueError`` when it is not installed)."""
    parts = typename.split("/")
    if len(parts) != 3 or parts[1] != "msg":
        raise ValueError(f"expected a message type pkg/msg/Name, got {typename!r}")
    pkg, _, name = parts
    try:
        return getattr(importlib.import_module(f"{pkg}.msg"), name)
    except (ImportError, AttributeError) as exc:
        raise ValueError(f"no rclpy message class for {typename!r}: {exc}") from exc


class RclpyFactory:
    """Messages as rclpy's generated Python classes (``sensor_msgs.msg.Image`` …)."""

    def make(self, typename: str, **fields: Any) -> Any:
        """Build ``pkg/msg/Name`` from keyword fields (numpy arrays are accepted)."""
        msg = rclpy_class(typename)()
        for key, value in fields.items():
            if isinstance(value, np.ndarray):
                # uint8[] fields take bytes; other numeric sequences take lists or array.array.
                value = value.tobytes() if value.dtype == np.uint8 else value.tolist()
            setattr(msg, key, value)
        return msg


class RosbagsFactory:
    """Messages as rosbags dataclasses of a typestore, ready for ``serialize_cdr``."""

    def __init__(self, typestore: Any = None) -> None:
        if typestore is None:
            from rosbags.typesys import Stores, get_typestore

            typestore = get_typestore(Stores.ROS2_JAZZY)
        self.typestore = typestore

    def make(self, typename: str, **fields: Any) -> Any:
        """Build ``pkg/msg/Name``; every field must be given (rosbags has no defaults)."""
        cls = self.typestore.types[typename]
        return cls(**fields)


def header(factory: Any, stamp_ns: int, frame_id: str) -> Any:
    """A ``std_msgs/Header`` for a stamp in integer nanoseconds."""
    if stamp_ns < 0:
        raise ValueError(f"stamp must be non-negative, got {stamp_ns} ns")
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    stamp = factory.make("builtin_interfaces/msg/Time", sec=sec, nanosec=nanosec)
    return factory.make("std_msgs/msg/Header", stamp=stamp, frame_id=frame_id)


def stamp_ns(msg_header: Any) -> int:
    """Integer nanoseconds of a header's stamp (either backend)."""
    return int(msg_header.stamp.sec) * 1_000_000_000 + int(msg_header.stamp.nanosec)
