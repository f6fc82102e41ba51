"""Image / CameraInfo / JointState adapters: round trips with rclpy and rosbags messages."""

import array

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import CameraInfo, Image, JointState

from msg_adapters.camera_info import camera_info_to_intrinsics, intrinsics_to_camera_info
from msg_adapters.factory import RclpyFactory, RosbagsFactory, stamp_ns
from msg_adapters.image import (
    array_to_image,
    image_to_array,
    image_to_mask,
    image_to_rgb,
    mask_to_image,
    rgb_to_image,
)
from msg_adapters.joint_state import joint_state_to_positions, positions_to_joint_state
from physgen_ros.geometry.camera import Intrinsics

TS = get_typestore(Stores.ROS2_JAZZY)
FACTORIES = {"rclpy": RclpyFactory(), "rosbags": RosbagsFactory(TS)}
RGB = np.random.default_rng(0).integers(0, 256, size=(5, 7, 3), dtype=np.uint8)


@pytest.mark.parametrize("backend", FACTORIES)
def test_rgb_round_trip_and_stamp(backend):
    msg = rgb_to_image(FACTORIES[backend], RGB, 1_700_000_000_123_456_789, "camera_optical")
    assert msg.header.frame_id == "camera_optical"
    assert stamp_ns(msg.header) == 1_700_000_000_123_456_789
    np.testing.assert_array_equal(image_to_rgb(msg), RGB)


def test_backends_serialise_to_identical_bytes():
    a = rgb_to_image(FACTORIES["rclpy"], RGB, 5, "cam")
    b = rgb_to_image(FACTORIES["rosbags"], RGB, 5, "cam")
    assert serialize_message(a) == bytes(TS.serialize_cdr(b, "sensor_msgs/msg/Image"))
    # and a rosbags-deserialised message reads the same as the rclpy one
    back = TS.deserialize_cdr(serialize_message(a), "sensor_msgs/msg/Image")
    np.testing.assert_array_equal(image_to_rgb(back), RGB)


def _raw_image(encoding, pixels, pad=0, bigendian=False):
    """An rclpy Image whose rows carry ``pad`` bytes of garbage after the pixels."""
    px = np.asarray(pixels)
    dtype = px.dtype.newbyteorder(">" if bigendian else "<")
    rows = px.astype(dtype).reshape(px.shape[0], -1).view(np.uint8)
    rows = np.concatenate([rows, np.full((px.shape[0], pad), 0xAB, np.uint8)], axis=1)
    msg = Image(height=px.shape[0], width=px.shape[1], encoding=encoding)
    msg.is_bigendian = int(bigendian)
    msg.step = rows.shape[1]
    msg.data = array.array("B", rows.tobytes())
    return msg


@pytest.mark.parametrize(
    ("encoding", "pixels", "expected"),
    [
        ("rgb8", RGB, RGB),
        ("bgr8", RGB[..., ::-1], RGB),
        ("rgba8", np.dstack([RGB, np.full(RGB.shape[:2], 9, np.uint8)]), RGB),
        ("bgra8", np.dstack([RGB[..., ::-1], np.zeros(RGB.shape[:2], np.uint8)]), RGB),
        ("mono8", RGB[..., 0], np.repeat(RGB[..., :1], 3, axis=-1)),
    ],
)
def test_colour_encodings_with_row_padding(encoding, pixels, expected):
    np.testing.assert_array_equal(image_to_rgb(_raw_image(encoding, pixels, pad=3)), expected)


@pytest.mark.parametrize("encoding", ["mono16", "16UC1"])
@pytest.mark.parametrize("bigendian", [False, True])
def test_16_bit_masks_both_endians(encoding, bigendian):
    px = np.zeros((4, 6), np.uint16)
    px[1, 2], px[3, 5] = 1, 0x0100  # a low byte and a high byte set: endianness matters
    msg = _raw_image(encoding, px, pad=2, bigendian=bigendian)
    np.testing.assert_array_equal(image_to_array(msg), px)
    np.testing.assert_array_equal(image_to_mask(msg), px > 0)


@pytest.mark.parametrize("backend", FACTORIES)
def test_mask_round_trip(backend):
    mask = RGB[..., 0] > 128
    msg = mask_to_image(FACTORIES[backend], mask, 0, "cam")
    assert msg.encoding == "mono8"
    np.testing.assert_array_equal(image_to_mask(msg), mask)


def test_malformed_images_raise():
    good = _raw_image("rgb8", RGB)
    bad = _raw_image("rgb8", RGB)
    bad.encoding = "yuv422"
    with pytest.raises(ValueError, match="got encoding 'yuv422'"):
        image_to_rgb(bad)
    short = _raw_image("rgb8", RGB)
    short.data = short.data[:-1]
    with pytest.raises(ValueError, match="expected step × height"):
        image_to_rgb(short)
    narrow = _raw_image("rgb8", RGB)
    narrow.step = 3
    with pytest.raises(ValueError, match="step 3 is smaller"):
        image_to_rgb(narrow)
    with pytest.raises(ValueError, match="mask must be one of"):
        image_to_mask(good)
    with pytest.raises(ValueError, match="colour image must be"):
        image_to_rgb(_raw_image("mono16", RGB[..., 0].astype(np.uint16)))
    with pytest.raises(ValueError, match=r"needs \(H, W, 3\)"):
        array_to_image(FACTORIES["rclpy"], RGB[..., :2], "rgb8", 0, "cam")
    with pytest.raises(ValueError, match="no pixels"):
        image_to_rgb(Image(encoding="rgb8"))


@pytest.mark.parametrize("backend", FACTORIES)
def test_camera_info_round_trip(backend):
    intr = Intrinsics(640, 480, 610.5, 611.0, 319.2, 241.7, "plumb_bob", (0.1, -0.2, 0, 0, 0))
    msg = intrinsics_to_camera_info(FACTORIES[backend], intr, 42, "cam")
    assert camera_info_to_intrinsics(msg) == intr


def test_camera_info_crosses_backends():
    # (byte equality is not expected here: Fast CDR leaves alignment padding unwritten)
    intr = Intrinsics.from_fov(320, 240, 60.0)
    a = intrinsics_to_camera_info(FACTORIES["rclpy"], intr, 7, "cam")
    b = intrinsics_to_camera_info(FACTORIES["rosbags"], intr, 7, "cam")
    from_rclpy = TS.deserialize_cdr(serialize_message(a), "sensor_msgs/msg/CameraInfo")
    from_rosbags = deserialize_message(
        bytes(TS.serialize_cdr(b, "sensor_msgs/msg/CameraInfo")), CameraInfo
    )
    assert camera_info_to_intrinsics(from_rclpy) == intr
    assert camera_info_to_intrinsics(from_rosbags) == intr


def test_bad_camera_info_raises():
    with pytest.raises(ValueError, match="not a valid camera matrix"):
        camera_info_to_intrinsics(CameraInfo(width=10, height=10))
    msg = intrinsics_to_camera_info(FACTORIES["rclpy"], Intrinsics.from_fov(8, 8, 50), 0, "c")
    msg.binning_x = 2
    with pytest.raises(ValueError, match="binned"):
        camera_info_to_intrinsics(msg)


@pytest.mark.parametrize("backend", FACTORIES)
def test_joint_state_round_trip(backend):
    q = {"a": 0.1, "b": -1.25, "c": float("nan")}
    msg = positions_to_joint_state(FACTORIES[backend], q, 3, "")
    out = joint_state_to_positions(msg)
    assert list(out) == ["a", "b", "c"] and out["a"] == 0.1 and np.isnan(out["c"])


def test_joint_state_from_rclpy_bytes_reads_through_rclpy():
    # rclpy pads an empty velocity/effort differently from rosbags (REFERENCE.md); the
    # adapter reads what rclpy's own deserialiser returns.
    msg = positions_to_joint_state(FACTORIES["rclpy"], {"j": 0.5}, 0)
    back = deserialize_message(serialize_message(msg), JointState)
    assert joint_state_to_positions(back) == {"j": 0.5}


def test_bad_joint_state_raises():
    with pytest.raises(ValueError, match="2 names but 1 positions"):
        joint_state_to_positions(JointState(name=["a", "b"], position=[0.0]))
    with pytest.raises(ValueError, match="names repeat"):
        joint_state_to_positions(JointState(name=["a", "a"], position=[0.0, 1.0]))
