"""Messages kept serialised until they are used (rclpy subscriptions with ``raw=True``).

The node buffers a camera group at 15 Hz and tactile at 100 Hz but uses one of each per
reconstruction. Turning each into Python objects on arrival (a 320×240 image, a 64-point
PointCloud2) was most of the node's idle CPU; :class:`Deferred` reads only the header stamp
from the CDR bytes — the time synchroniser needs nothing else — and deserialises on first use.
"""

from __future__ import annotations

import struct
from typing import Any

_CDR_BE, _CDR_LE = 0, 1  # encapsulation ids (second byte): plain CDR, big / little endian


def cdr_header_stamp_ns(raw: bytes) -> int:
    """The ``header.stamp`` [ns] of a serialised message whose first field is a std_msgs/Header.

    Layout: a 4-byte encapsulation (0x00, 0x00 | 0x01 for big | little endian, 2 option
    bytes), then ``stamp.sec`` (int32) and ``stamp.nanosec`` (uint32) at body offsets 0 and 4.
    """
    if len(raw) < 12 or raw[0] != 0 or raw[1] not in (_CDR_BE, _CDR_LE):
        raise ValueError(f"not a plain-CDR message with a header ({len(raw)} bytes)")
    sec, nanosec = struct.unpack("<iI" if raw[1] == _CDR_LE else ">iI", raw[4:12])
    if nanosec >= 1_000_000_000:
        raise ValueError(f"header.stamp.nanosec is {nanosec} (≥ 1e9)")
    return sec * 1_000_000_000 + nanosec


class Deferred:
    """A serialised message of ``msg_type``: ``stamp_ns`` now, ``message()`` when needed."""

    __slots__ = ("_msg", "msg_type", "raw", "stamp_ns")

    def __init__(self, raw: bytes, msg_type: Any) -> None:
        self.raw, self.msg_type = bytes(raw), msg_type
        self.stamp_ns = cdr_header_stamp_ns(self.raw)
        self._msg: Any = None

    def message(self) -> Any:
        """The deserialised message (decoded once, then cached)."""
        if self._msg is None:
            from rclpy.serialization import deserialize_message

            self._msg = deserialize_message(self.raw, self.msg_type)
        return self._msg


def resolve(msg: Any) -> Any:
    """``msg`` itself, or the decoded message of a :class:`Deferred`."""
    return msg.message() if isinstance(msg, Deferred) else msg


def message_stamp_ns(msg: Any) -> int:
    """Header stamp [ns] of a message of either backend or of a :class:`Deferred`."""
    if isinstance(msg, Deferred):
        return msg.stamp_ns
    from msg_adapters.factory import stamp_ns

    return stamp_ns(msg.header)
