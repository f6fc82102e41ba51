"""Deferred messages: the header stamp read from CDR bytes equals the message's, decoding on use
gives the message back, and bytes that are not a plain-CDR message are refused by name."""

import struct

import numpy as np
import pytest
from rclpy.serialization import serialize_message
from sensor_msgs.msg import CameraInfo, Image, JointState, PointCloud2

from msg_adapters.deferred import Deferred, cdr_header_stamp_ns, message_stamp_ns, resolve
from msg_adapters.factory import RclpyFactory, header, stamp_ns


@pytest.mark.parametrize("msg_type", [Image, CameraInfo, JointState, PointCloud2])
@pytest.mark.parametrize("t_ns", [0, 1_500_000_001, 1_797_000_000_999_999_999])
def test_stamp_from_cdr_bytes_equals_the_header(msg_type, t_ns):
    msg = msg_type(header=header(RclpyFactory(), t_ns, "camera_color_optical_frame"))
    raw = serialize_message(msg)
    assert cdr_header_stamp_ns(raw) == t_ns == stamp_ns(msg.header)


def test_big_endian_stamp():
    raw = bytes([0, 0, 0, 0]) + struct.pack(">iI", 12, 345) + b"\x00" * 8
    assert cdr_header_stamp_ns(raw) == 12_000_000_345


@pytest.mark.parametrize(
    "raw, words",
    [
        (b"\x00\x01\x00", "3 bytes"),
        (b"\x00\x07\x00\x00" + b"\x00" * 8, "plain-CDR"),
        (b"\x00\x01\x00\x00" + struct.pack("<iI", 1, 1_000_000_000), "nanosec"),
    ],
)
def test_not_a_message_is_refused(raw, words):
    with pytest.raises(ValueError, match=words):
        cdr_header_stamp_ns(raw)


def test_deferred_decodes_once_on_use():
    msg = Image(header=header(RclpyFactory(), 7_000_000_123, "cam"), height=2, width=3)
    msg.encoding, msg.step = "mono8", 3
    msg.data = np.arange(6, dtype=np.uint8).tobytes()
    d = Deferred(serialize_message(msg), Image)
    assert message_stamp_ns(d) == 7_000_000_123 and d._msg is None  # not decoded yet
    out = resolve(d)
    assert out is resolve(d)  # cached
    assert out.header.frame_id == "cam" and bytes(out.data) == bytes(range(6))
    assert resolve(msg) is msg and message_stamp_ns(msg) == 7_000_000_123
