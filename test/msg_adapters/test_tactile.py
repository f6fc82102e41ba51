"""Tactile readings ↔ sensor_msgs/PointCloud2, for rclpy and rosbags messages."""

import array

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import PointCloud2

from msg_adapters.factory import RosbagsFactory
from msg_adapters.tactile import (
    POINT_STEP,
    TACTILE_FIELDS,
    pointcloud2_to_readings,
    readings_to_pointcloud2,
)
from physgen_ros.touch.sensor_file import load_sensor_file
from physgen_ros.touch.xela import TactileReadings

STAMP_NS = 1_700_000_000_123_456_789


@pytest.fixture(scope="module")
def hand():
    return load_sensor_file()


@pytest.fixture
def sample(hand):
    rng = np.random.default_rng(2)
    sid, tid = hand.taxel_table()
    n = len(sid)
    readings = TactileReadings(
        sensor_ids=sid,
        taxel_ids=tid,
        raw=rng.integers(0, 0xFFFF, size=(n, 3)),
        delta=rng.normal(0, 50, size=(n, 3)).astype(np.float32),
        contact=rng.random(n) < 0.2,
        calibrated=rng.random(n) < 0.9,
        stamp=STAMP_NS * 1e-9,
    )
    positions, _ = hand.geometry(sid, tid)
    return readings, positions


def _assert_same(a, b, pos_a, pos_b):
    for name in ("sensor_ids", "taxel_ids", "raw", "delta", "contact", "calibrated"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    np.testing.assert_allclose(pos_a, pos_b, atol=1e-7)  # float32 on the wire


def test_rclpy_round_trip(sample):
    readings, positions = sample
    msg = readings_to_pointcloud2(readings, positions, "l_hand_palm_link", STAMP_NS)
    assert isinstance(msg, PointCloud2)
    assert msg.header.frame_id == "l_hand_palm_link"
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (1_700_000_000, 123_456_789)
    assert (msg.height, msg.width, msg.point_step) == (1, len(readings), POINT_STEP)
    assert msg.row_step == POINT_STEP * len(readings) == len(msg.data)
    back, pos = pointcloud2_to_readings(msg)
    _assert_same(readings, back, positions, pos)
    assert back.stamp == pytest.approx(STAMP_NS * 1e-9)


def test_layout_is_documented_and_has_no_xyz(sample):
    readings, positions = sample
    msg = readings_to_pointcloud2(readings, positions, "l_hand_palm_link", 0)
    names = [f.name for f in msg.fields]
    assert names == [name for name, _ in TACTILE_FIELDS]
    assert "x" not in names  # positions are link-frame, not frame_id coordinates
    offsets = {f.name: f.offset for f in msg.fields}
    assert offsets["link_x"] == 0 and offsets["sensor_id"] == 12 and offsets["dz"] == 32


def test_rosbags_deserialised_message_reads_the_same(sample):
    readings, positions = sample
    msg = readings_to_pointcloud2(readings, positions, "l_hand_palm_link", STAMP_NS)
    store = get_typestore(Stores.ROS2_JAZZY)
    bag_msg = store.deserialize_cdr(serialize_message(msg), "sensor_msgs/msg/PointCloud2")
    assert isinstance(bag_msg.data, np.ndarray)
    back, pos = pointcloud2_to_readings(bag_msg)
    _assert_same(readings, back, positions, pos)
    # and a message built for a bag serialises to bytes rclpy reads back
    built = readings_to_pointcloud2(
        readings, positions, "l_hand_palm_link", STAMP_NS, factory=RosbagsFactory(store)
    )
    cdr = store.serialize_cdr(built, "sensor_msgs/msg/PointCloud2")
    back, pos = pointcloud2_to_readings(deserialize_message(bytes(cdr), PointCloud2))
    _assert_same(readings, back, positions, pos)


def test_data_as_array_or_list(sample):
    readings, positions = sample
    msg = readings_to_pointcloud2(readings, positions, "f", 0)
    assert isinstance(msg.data, array.array)
    as_bytes = readings_to_pointcloud2(readings, positions, "f", 0)
    as_bytes.data = bytes(msg.data)
    _assert_same(readings, pointcloud2_to_readings(as_bytes)[0], positions, positions)


def test_bad_messages_are_rejected(sample):
    readings, positions = sample
    msg = readings_to_pointcloud2(readings, positions, "f", 0)
    msg.fields = msg.fields[:-1]
    with pytest.raises(ValueError, match="missing fields"):
        pointcloud2_to_readings(msg)
    msg = readings_to_pointcloud2(readings, positions, "f", 0)
    msg.fields[3].datatype = 7
    with pytest.raises(ValueError, match="datatype"):
        pointcloud2_to_readings(msg)
    msg = readings_to_pointcloud2(readings, positions, "f", 0)
    msg.data = bytes(msg.data)[:-1]
    with pytest.raises(ValueError, match="bytes"):
        pointcloud2_to_readings(msg)
    with pytest.raises(ValueError, match="positions"):
        readings_to_pointcloud2(readings, positions[:-1], "f", 0)
    msg = readings_to_pointcloud2(readings, positions, "f", 0)
    msg.point_step = 8  # smaller than the fields it declares
    with pytest.raises(ValueError, match="point_step 8 is smaller than its fields"):
        pointcloud2_to_readings(msg)
