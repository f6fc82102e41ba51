"""reconstruction_node over real DDS: sample messages in, Marker / Mesh / PoseStamped out.

Tiny untrained models stand in for the shipped checkpoint (the path, stamps, frames and error
handling are what is tested); the inputs are a data-engine grasp sample published on the six
topics with the factory the bags use. QoS: sensor data by default, overridable per input.
"""

import time

import pytest
import rclpy
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from ros_harness import FRAME, INPUTS, Ros, mount_parameters, tiny_reconstructor, wait
from std_msgs.msg import String
from visualization_msgs.msg import Marker

from msg_adapters.factory import RclpyFactory, stamp_ns
from msg_adapters.joint_state import positions_to_joint_state
from physgen_ros.data.samples import sample_observation
from physgen_ros.nodes.reconstruction_node import ReconstructionNode


@pytest.fixture(scope="module")
def sample(grasp_sample):
    hand, sensors, arrays, meta = grasp_sample
    return tiny_reconstructor(hand, sensors), sensors, arrays, meta


def test_trigger_publishes_marker_mesh_and_pose_with_the_image_stamp(sample):
    rec, sensors, arrays, meta = sample
    ros = Ros(rec, meta)
    try:
        # nothing received yet: a clear refusal, the node stays up
        first = ros.trigger()
        assert not first.success and "no synchronised image" in first.message
        # NaN joints: refused with the reason
        bad = {**meta["joints"], next(iter(meta["joints"])): float("nan")}
        msgs = ros.sample(arrays, meta, sensors, 1_000_000_000)
        msgs["joint_states"] = positions_to_joint_state(
            RclpyFactory(), bad, stamp_ns(msgs["joint_states"].header)
        )
        ros.publish_until_synced(msgs, 1_000_000_000)
        refused = ros.trigger()
        assert not refused.success and "NaN" in refused.message
        # a valid observation succeeds and every output carries the image stamp and frame
        t = 2_000_000_000
        ros.publish_until_synced(ros.sample(arrays, meta, sensors, t), t)
        ok = ros.trigger()
        assert ok.success, ok.message
        assert ok.message.startswith(f"model {rec.version}: ")  # which model made it
        assert wait(lambda: all(ros.out[k] for k in ("marker", "mesh", "pose")))
        marker, mesh, pose = ros.marker(), ros.mesh(), ros.out["pose"][-1]
        assert stamp_ns(marker.header) == t == stamp_ns(pose.header)
        assert marker.header.frame_id == FRAME == pose.header.frame_id
        assert marker.type == Marker.TRIANGLE_LIST and len(marker.points) % 3 == 0
        assert len(mesh.triangles) * 3 == len(marker.points)
        # the same observation reconstructs to the same mesh (fixed seed)
        direct = rec.reconstruct(sample_observation(arrays, meta))
        assert len(direct.faces) == len(mesh.triangles)
        # default QoS: sensor data on every input
        qos = {sub.topic_name: sub.qos_profile for sub in ros.node.subscriptions}
        for topic, _ in INPUTS.values():
            assert qos["/" + topic].reliability == ReliabilityPolicy.BEST_EFFORT
            assert qos["/" + topic].depth == 10
    finally:
        ros.close()


def test_reliability_override_serves_a_reliable_only_publisher(sample):
    rec, sensors, arrays, meta = sample
    overrides = [
        Parameter(f"qos_overrides./{topic}.subscription.reliability", value="reliable")
        for topic, _ in INPUTS.values()
    ]
    reliable = QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE)
    ros = Ros(rec, meta, parameters=overrides, publisher_qos=reliable)
    try:
        for topic, _ in INPUTS.values():
            (info,) = ros.probe.get_subscriptions_info_by_topic("/" + topic)
            assert info.qos_profile.reliability == ReliabilityPolicy.RELIABLE
        name = "qos_overrides./camera/image.subscription.reliability"
        assert ros.node.get_parameter(name).value == "reliable"
        t = 3_000_000_000
        ros.publish_until_synced(ros.sample(arrays, meta, sensors, t), t)
        ok = ros.trigger()
        assert ok.success, ok.message
        # deactivate / activate: the subscriptions come back with the same overrides
        assert ros.node.trigger_deactivate() == TransitionCallbackReturn.SUCCESS
        assert ros.node.trigger_activate() == TransitionCallbackReturn.SUCCESS
        qos = {sub.topic_name: sub.qos_profile for sub in ros.node.subscriptions}
        assert len(qos) == len(INPUTS)
        assert {q.reliability for q in qos.values()} == {ReliabilityPolicy.RELIABLE}
    finally:
        ros.close()


def test_publishers_it_cannot_hear_are_named_in_diagnostics(sample):
    rec, sensors, arrays, meta = sample
    # joint_states made reliable-only while the probe publishes best effort: DDS never
    # matches them; and a String publisher on the object mask's topic
    overrides = [
        Parameter("qos_overrides./joint_states.subscription.reliability", value="reliable")
    ]
    ros = Ros(rec, meta, parameters=overrides)
    # another participant: Fast DDS refuses a second type on a topic within one
    other_context = rclpy.Context()
    rclpy.init(context=other_context)
    other = rclpy.create_node("other", context=other_context)
    try:
        other.create_publisher(String, "masks/object", 10)
        d = ros.diagnostic(
            lambda d: "unheard_joint_states" in d and "unheard_object_mask" in d, timeout=30.0
        )
        assert d is not None, "no diagnostics named the unheard publishers"
        assert d["level"] == "1" and "cannot hear" in d["message"]
        assert d["unheard_joint_states"] == (
            "/probe: incompatible QoS: best effort publisher and reliable subscription"
        )
        expected = "/other publishes std_msgs/msg/String, expected sensor_msgs/msg/Image"
        assert d["unheard_object_mask"] == expected
        # the compatible publishers (best effort into best effort) are not named
        assert not {"unheard_image", "unheard_camera_info", "unheard_tactile"} & set(d)
        # and the node still serves its inputs: the image group keeps arriving
        t = 4_000_000_000
        ros.publish(ros.sample(arrays, meta, sensors, t))
        assert wait(lambda: ros.node.builder.sync.status()["image"] == t)
    finally:
        other.destroy_node()
        rclpy.shutdown(context=other_context)
        ros.close()


def test_a_bad_qos_override_fails_the_activation(sample):
    rec, _, _, meta = sample
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        bad = Parameter("qos_overrides./joint_states.subscription.reliability", value="sometimes")
        node = ReconstructionNode(
            context=context, reconstructor=rec, parameter_overrides=[*mount_parameters(meta), bad]
        )
        try:
            assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
            assert node.trigger_activate() == TransitionCallbackReturn.FAILURE
            inputs = {"/" + topic for topic, _ in INPUTS.values()}
            assert not inputs & {sub.topic_name for sub in node.subscriptions}
        finally:
            node.destroy_node()
    finally:
        rclpy.shutdown(context=context)


def test_a_camera_silent_longer_than_the_bound_fails_and_the_next_fresh_frame_succeeds(sample):
    rec, sensors, arrays, meta = sample
    ros = Ros(rec, meta, parameters=[Parameter("max_input_age", value=0.5)])
    try:
        t = 1_000_000_000
        ros.publish_until_synced(ros.sample(arrays, meta, sensors, t), t)
        time.sleep(1.0)  # the camera falls silent
        stale = ros.trigger()
        assert not stale.success
        assert "old on the node's clock" in stale.message and "image" in stale.message
        assert "s ago" in stale.message and "max_input_age 0.5" in stale.message
        t = 2_000_000_000
        ros.publish_until_synced(ros.sample(arrays, meta, sensors, t), t)
        fresh = ros.trigger()
        assert fresh.success, fresh.message
        assert "1 view fused" in fresh.message
    finally:
        ros.close()
