"""Bag decoding for replay: messages that rclpy serialised and rosbags refuses still replay.

rclpy pads a JointState with empty velocity and effort with 8 bytes that rosbags rejects
("CDR message size mismatch"); ``replay.decode`` then reads it with rclpy. The bag here is a
sample bag rewritten with its joint_states serialised by rclpy, as a live recorder stores them.
"""

import json

import numpy as np
import pytest
from rclpy.serialization import serialize_message
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from msg_adapters.bag_layout import GROUND_TRUTH_FILE
from msg_adapters.factory import RclpyFactory, stamp_ns
from msg_adapters.joint_state import positions_to_joint_state
from physgen_ros.data.bags import BagConfig, sample_to_bag
from physgen_ros.inference.pipeline import Reconstructor, ReconstructorConfig
from physgen_ros.inference.sampler_config import SamplerConfig
from physgen_ros.models.flow import FlowTransformer
from physgen_ros.models.flow_config import flow_tiny
from physgen_ros.models.vae import StructureVAE, vae_tiny
from physgen_ros.replay.bag_replay import decode, replay_bag

JOINT_STATE = "sensor_msgs/msg/JointState"


def _rewrite_with_rclpy_joint_states(src, dst, joints):
    """Copy bag ``src`` to ``dst``, joint_states re-serialised by rclpy (empty velocity/effort)."""
    ts = get_typestore(Stores.ROS2_JAZZY)
    with AnyReader([src]) as reader, Writer(dst, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {
            c.topic: w.add_connection(c.topic, c.msgtype, typestore=ts) for c in reader.connections
        }
        for conn, t, raw in reader.messages():
            if conn.msgtype == JOINT_STATE:
                stamp = stamp_ns(reader.deserialize(raw, JOINT_STATE).header)
                raw = serialize_message(positions_to_joint_state(RclpyFactory(), joints, stamp))
            w.write(conns[conn.topic], t, bytes(raw))
    (dst / GROUND_TRUTH_FILE).write_bytes((src / GROUND_TRUTH_FILE).read_bytes())
    return dst


@pytest.fixture(scope="module")
def bags(grasp_sample, tmp_path_factory):
    hand, sensors, arrays, meta = grasp_sample
    tmp = tmp_path_factory.mktemp("replay")
    src = sample_to_bag(
        arrays, meta, tmp / "recorded", sensors, hand.root_link, BagConfig(frames=1)
    )
    return (
        hand,
        sensors,
        meta,
        src,
        _rewrite_with_rclpy_joint_states(src, tmp / "rclpy", meta["joints"]),
    )


def test_decode_falls_back_to_rclpy_where_rosbags_refuses(bags):
    _, _, meta, _, bag = bags
    with AnyReader([bag]) as reader:
        conn = next(c for c in reader.connections if c.msgtype == JOINT_STATE)
        _, t, raw = next(iter(reader.messages(connections=[conn])))
        with pytest.raises(AnyReaderError, match="size mismatch"):
            reader.deserialize(raw, JOINT_STATE)  # the premise: rosbags refuses these bytes
        msg = decode(reader, raw, JOINT_STATE)
        assert type(msg).__module__.startswith("sensor_msgs.msg")  # rclpy's class
        assert list(msg.name) == list(meta["joints"])
        np.testing.assert_array_equal(msg.position, list(meta["joints"].values()))
        assert stamp_ns(msg.header) == t and len(msg.velocity) == 0 == len(msg.effort)
        # rosbags-readable messages stay rosbags dataclasses
        image = next(c for c in reader.connections if c.topic == "camera/image")
        _, _, raw_image = next(iter(reader.messages(connections=[image])))
        assert type(decode(reader, raw_image, image.msgtype)).__module__.startswith("rosbags")
        with pytest.raises(ValueError, match="cannot decode"):
            decode(reader, b"\x00\x01\x00\x00" + b"\xff" * 10, JOINT_STATE)


def test_replay_of_rclpy_serialised_joint_states_matches_the_recorded_bag(bags, tmp_path):
    hand, sensors, _, src, bag = bags
    rec = Reconstructor(
        StructureVAE(vae_tiny()),
        FlowTransformer(flow_tiny()),
        hand,
        sensors,
        ReconstructorConfig(sampler=SamplerConfig(steps=2)),
    )
    got = replay_bag(bag, rec, tmp_path / "rclpy")
    assert got["reconstructed"] == 1 and got["failed"] == 0 and got["skipped_messages"] == {}
    want = replay_bag(src, rec, tmp_path / "recorded")
    assert want["reconstructed"] == 1
    a, b = (tmp_path / d / "frame_0000" for d in ("rclpy", "recorded"))
    assert (a / "object.ply").read_bytes() == (b / "object.ply").read_bytes()
    pose = [json.loads((d / "pose.json").read_text()) for d in (a, b)]
    for p in pose:
        p.pop("timings_ms")  # wall-clock timings differ run to run
    assert pose[0] == pose[1]
