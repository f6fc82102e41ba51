"""The observation builder's two rules for a robot (ROS-free, rclpy message classes, a fake
clock): a newest group older than ``max_input_age`` on the receiving clock fails naming the
image inputs and their ages, and the next fresh frame succeeds; earlier groups are kept
``history_spacing`` apart for fusion."""

import numpy as np
import pytest

from msg_adapters.factory import RclpyFactory
from physgen_ros.data.bags import sample_messages
from physgen_ros.inference.observation_builder import BuilderConfig, ObservationBuilder
from physgen_ros.inference.sync import StaleInput

ROOT_LINK = "l_hand_palm_link"


class Clock:
    def __init__(self) -> None:
        self.ns = 0

    def __call__(self) -> int:
        return self.ns


@pytest.fixture()
def feed(grasp_sample):
    hand, sensors, arrays, meta = grasp_sample
    clock = Clock()
    builder = ObservationBuilder(hand, np.asarray(meta["camera_T_root"]),
                                 BuilderConfig(max_input_age=1.0, history_frames=3,
                                               history_spacing=0.5), clock=clock)

    def send(t_s: float, joints=None) -> None:
        m = dict(meta, joints=joints or meta["joints"])
        clock.ns = int(t_s * 1e9) + 7_000_000_000  # the node's clock: not the stamps
        for key, msg in sample_messages(RclpyFactory(), arrays, m, sensors, ROOT_LINK,
                                        int(t_s * 1e9), 1_000_000).items():
            builder.add(key, msg)

    return builder, clock, send, hand


def test_a_camera_silent_longer_than_the_bound_fails_naming_the_image_and_its_age(feed):
    builder, clock, send, _ = feed
    send(1.0)
    assert builder.observation().stamp_ns == 1_000_000_000
    clock.ns += 2_500_000_000  # nothing arrives for 2.5 s
    with pytest.raises(StaleInput, match=r"2\.5 s old on the node's clock") as err:
        builder.observation()
    assert "image 2.5 s ago" in str(err.value) and "camera_info" in str(err.value)
    send(4.0)  # the next fresh frame reconstructs
    assert builder.observation().stamp_ns == 4_000_000_000


def test_earlier_groups_are_kept_apart_and_built_newest_first(feed):
    builder, _, send, _ = feed
    for t in (1.0, 1.2, 1.5, 1.7, 2.0, 2.6, 3.0):
        send(t)
    frames, failed = builder.frames()
    assert [f.stamp_ns / 1e9 for f in frames] == [2.6, 2.0, 1.5]  # 0.5 s apart, three kept
    assert failed == [] and builder.observation().stamp_ns == 3_000_000_000


def test_a_frame_that_cannot_be_built_is_named(feed):
    builder, _, send, hand = feed
    send(1.0, joints={"not_a_joint": 0.0})
    send(2.0)
    frames, failed = builder.frames()
    assert frames == [] and failed[0]["stamp_ns"] == 1_000_000_000
    assert "lacks the hand's joints" in failed[0]["reason"]
    assert "it has: not_a_joint" in failed[0]["reason"]
    assert len(hand.joint_names) > 0
