"""``replay_live``: a sample bag republished over real DDS, received by a separate rclpy node.

The listener has its own context and executor (as a separate process would). Its readers and
the replay's writers are reliable and transient-local (the default writers are volatile), so
every message is counted even when discovery is slow on a busy machine: a volatile reader
drops what was published before it discovered the writer. Checked: every topic under the
node's names with rclpy's types, recorded stamps and frame ids, restamping, and the pace
(coarsely: the machine is shared).
"""

import shutil
import threading
import time

import pytest
import rclpy
from geometry_msgs.msg import TransformStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, Image, JointState, PointCloud2

from msg_adapters.bag_layout import TOPICS
from msg_adapters.factory import stamp_ns
from physgen_ros.data.bags import BagConfig, sample_to_bag
from physgen_ros.replay.live import PUBLISHER_QOS, replay_live

CFG = BagConfig(frames=6, rate_hz=5.0)  # a 1.005 s span: long enough to time
TYPES = {
    "/camera/image": Image,
    "/camera/camera_info": CameraInfo,
    "/masks/hand": Image,
    "/masks/object": Image,
    "/joint_states": JointState,
    "/tactile": PointCloud2,
    "/camera_T_root": TransformStamped,
}
# every message of a pass stays in the writer's history for a reader that matched late
QOS = QoSProfile(
    depth=100, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
)


def _replay(path, **kwargs):
    return replay_live(path, qos=QOS, **kwargs)


class Listener:
    """A node of its own context that keeps every message of the six topics."""

    def __init__(self):
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node("replay_listener", context=self.context)
        self.got = {t: [] for t in TYPES}
        for topic, cls in TYPES.items():
            self.node.create_subscription(cls, topic, self.got[topic].append, QOS)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def wait_for(self, n, timeout=20.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and any(len(v) < n for v in self.got.values()):
            time.sleep(0.05)
        return {t: len(v) for t, v in self.got.items()}

    def clear(self):
        for v in self.got.values():
            v.clear()

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


@pytest.fixture(scope="module")
def bag(grasp_sample, tmp_path_factory):
    hand, sensors, arrays, meta = grasp_sample
    out = tmp_path_factory.mktemp("live") / "bag"
    return sample_to_bag(arrays, meta, out, sensors, hand.root_link, CFG), hand.root_link


@pytest.fixture(scope="module")
def listener():
    node = Listener()
    yield node
    node.close()


def test_every_topic_arrives_with_its_type_stamps_and_frame(bag, listener):
    path, root_link = bag
    listener.clear()
    assert PUBLISHER_QOS.reliability == ReliabilityPolicy.RELIABLE  # REP 2003 publishers
    assert PUBLISHER_QOS.durability == DurabilityPolicy.VOLATILE
    summary = _replay(path)
    assert summary["counts"] == dict.fromkeys(TYPES, CFG.frames)
    assert summary["published"] == len(TOPICS) * CFG.frames and summary["passes"] == 1
    assert all(n >= 1 for n in summary["matched"].values())
    assert listener.wait_for(CFG.frames) == dict.fromkeys(TYPES, CFG.frames)
    period, lead = round(1e9 / CFG.rate_hz), round(CFG.sensor_lead_s * 1e9)
    images = [CFG.start_ns + f * period for f in range(CFG.frames)]
    for topic, msgs in listener.got.items():
        assert all(type(m) is TYPES[topic] for m in msgs)
        sensor = topic in ("/joint_states", "/tactile")
        want = [t - lead for t in images] if sensor else images
        assert [stamp_ns(m.header) for m in msgs] == want, topic  # recorded, in order
        frame = {"/joint_states": "", "/tactile": root_link}.get(topic, CFG.camera_frame)
        assert {m.header.frame_id for m in msgs} == {frame}
    image = listener.got["/camera/image"][0]
    assert (image.height, image.width, image.encoding) == (120, 160, "rgb8")
    joints = listener.got["/joint_states"][0]
    assert len(joints.name) == len(joints.position) > 0 and len(joints.velocity) == 0


def test_rate_scales_the_pace(bag, listener):
    path, _ = bag
    with pytest.raises(ValueError, match="rate"):
        replay_live(path, rate=0)
    listener.clear()
    normal = _replay(path, rate=1.0)
    fast = _replay(path, rate=2.0)
    assert normal["span_s"] == pytest.approx(1.005)
    # sleeping gives lower bounds; upper bounds are loose (a busy machine only adds time)
    assert 1.0 <= normal["wall_s"] < 2.5
    assert 0.5 <= fast["wall_s"] < 0.5 * normal["wall_s"] + 0.5
    assert listener.wait_for(2 * CFG.frames) == dict.fromkeys(TYPES, 2 * CFG.frames)


def test_restamp_shifts_every_stamp_by_one_offset_to_now(bag, listener):
    path, _ = bag
    listener.clear()
    before = time.time_ns()
    _replay(path, rate=4.0, restamp=True)
    assert listener.wait_for(CFG.frames) == dict.fromkeys(TYPES, CFG.frames)
    period, lead = round(1e9 / CFG.rate_hz), round(CFG.sensor_lead_s * 1e9)
    offsets = set()
    for topic, msgs in listener.got.items():
        sensor = topic in ("/joint_states", "/tactile")
        for f, m in enumerate(msgs):
            offsets.add(stamp_ns(m.header) - (CFG.start_ns + f * period - lead * sensor))
    assert len(offsets) == 1  # the recorded differences between topics are kept exactly
    # the first message (a sensor one, `lead` before the first image) is stamped "now"
    first = CFG.start_ns - lead + offsets.pop()
    assert before <= first <= time.time_ns()


def test_a_cut_bag_publishes_the_messages_it_still_holds(bag, listener, tmp_path):
    path, _ = bag
    cut = shutil.copytree(path, tmp_path / "cut")
    mcap = next(cut.glob("*.mcap"))
    mcap.write_bytes(mcap.read_bytes()[: int(mcap.stat().st_size * 0.6)])  # a power loss
    listener.clear()
    lines = []
    summary = _replay(cut, rate=4.0, log=lines.append)
    assert len(lines) == 1 and "truncated" in lines[0]
    want = {f"/{t}": n for t, n in summary["recovered"]["files"][0]["counts"].items()}
    assert summary["counts"] == want and 0 < summary["published"] < len(TOPICS) * CFG.frames
    deadline = time.monotonic() + 20.0
    while time.monotonic() < deadline and listener.wait_for(0, 0) != want:
        time.sleep(0.05)
    assert listener.wait_for(0, 0) == want
    for topic, msgs in listener.got.items():  # the first messages of each topic, in order
        period, lead = round(1e9 / CFG.rate_hz), round(CFG.sensor_lead_s * 1e9)
        sensor = topic in ("/joint_states", "/tactile")
        want_stamps = [CFG.start_ns + f * period - lead * sensor for f in range(len(msgs))]
        assert [stamp_ns(m.header) for m in msgs] == want_stamps, topic
