"""The live node fed a moving-viewpoint bag by ``replay_live`` over real DDS: each frame's pose
from the bag's ``camera_T_root`` topic, the frames of the grasp kept, and a Trigger answered
with a reconstruction that fused them (the reply and /diagnostics say how many)."""

import pytest
from blob_model import blob_reconstructor
from rclpy.parameter import Parameter
from ros_harness import Ros, wait

from physgen_ros.data.bags import BagConfig, views_to_bag
from physgen_ros.replay.live import replay_live

BAG = BagConfig(frames=3, rate_hz=2.0)  # 0.5 s apart: the default history spacing


@pytest.fixture(scope="module")
def moving(grasp_views, tmp_path_factory):
    hand, sensors, views = grasp_views
    bag = views_to_bag(views, tmp_path_factory.mktemp("live_mv") / "bag", sensors,
                       hand.root_link, BAG)
    return views[-1][1], bag


def test_the_node_fuses_the_frames_a_moving_bag_brings(moving):
    meta, bag = moving
    ros = Ros(blob_reconstructor(0), meta,
              parameters=[Parameter("camera_T_root_source", value="topic")])
    last = BAG.start_ns + (BAG.frames - 1) * round(1e9 / BAG.rate_hz)
    try:
        def ready() -> bool:
            b = ros.node.builder
            latest = b.sync.latest()
            return latest is not None and latest[0] == last and len(b.sync.recent()) == 2

        # best-effort inputs: what the node missed before discovery is replayed again
        for _ in range(3):
            replay_live(bag)
            if wait(ready, 3.0):
                break
        assert ready(), "the node never held the bag's three frames"
        answer = ros.trigger()
        assert answer.success, answer.message
        assert "3 views fused" in answer.message
        status = ros.diagnostic(lambda v: v.get("last_views") == "3")
        assert status is not None and status["last_frames_offered"] == "3"
        assert status["last_model_version"] == ros.node.rec.version
        assert wait(lambda: ros.out["marker"])
    finally:
        ros.close()
