"""Bag replay reproduces itself and the live node: same bag, seed and steps → same mesh and pose.

``replay_bag`` (in-process, rosbags messages) runs twice on a sample bag: the mesh files and
pose are identical. Then the same bag is republished over DDS by ``replay_live`` (its own
context, as a separate process would) into an in-process ``ReconstructionNode`` with the same
tiny untrained reconstructor; its ``~/reconstruct`` answer (shape_msgs/Mesh, PoseStamped) is
the replay's output for the same image stamp. The extrinsic is given to both as the same
``x,y,z,r,p,y`` numbers (the node has no ground-truth option); the ground-truth matrix gives
the same mesh to float precision.
"""

import json
import threading
import time

import numpy as np
import pytest
import rclpy
import trimesh
from geometry_msgs.msg import PoseStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from scipy.spatial.transform import Rotation
from shape_msgs.msg import Mesh
from std_srvs.srv import Trigger

from msg_adapters.bag_layout import TOPICS
from msg_adapters.factory import stamp_ns
from physgen_ros.data.bags import BagConfig, sample_to_bag
from physgen_ros.inference.pipeline import Reconstructor, ReconstructorConfig
from physgen_ros.inference.sampler_config import SamplerConfig
from physgen_ros.models.flow import FlowTransformer
from physgen_ros.models.flow_config import flow_tiny
from physgen_ros.models.vae import StructureVAE, vae_tiny
from physgen_ros.nodes.reconstruction_node import ReconstructionNode
from physgen_ros.replay.bag_replay import replay_bag
from physgen_ros.replay.live import replay_live

TIMEOUT = 60.0
CFG = BagConfig(frames=2)  # the node reconstructs the newest frame, replay every frame
STEPS, SEED = 2, 7
NS = "/reconstruction_node/"


def _wait(pred, timeout=TIMEOUT):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.05)
    return False


def _mount(meta):
    """The ground-truth camera_T_root as (xyz, rpy), the node's parameters."""
    root = np.asarray(meta["camera_T_root"])
    return root[:3, 3].tolist(), Rotation.from_matrix(root[:3, :3]).as_euler("xyz").tolist()


@pytest.fixture(scope="module")
def setup(grasp_sample, tmp_path_factory):
    hand, sensors, arrays, meta = grasp_sample
    cfg = ReconstructorConfig(sampler=SamplerConfig(steps=STEPS), k=1, seed=SEED)
    rec = Reconstructor(StructureVAE(vae_tiny()), FlowTransformer(flow_tiny()), hand, sensors, cfg)
    tmp = tmp_path_factory.mktemp("equal")
    # no object mesh in the bag: replay would score every frame against it (slow, not tested)
    bag = sample_to_bag(arrays, meta, tmp / "bag", sensors, hand.root_link, CFG)
    xyz, rpy = _mount(meta)
    spec = ",".join(repr(float(v)) for v in (*xyz, *rpy))  # repr: the same floats exactly
    runs = {name: replay_bag(bag, rec, tmp / name, spec) for name in ("a", "b")}
    return rec, meta, bag, tmp, runs


def _pose(folder):
    pose = json.loads((folder / "pose.json").read_text())
    pose.pop("timings_ms")  # wall-clock, differs run to run
    return pose


def test_replay_twice_gives_identical_files(setup):
    _, _, _, tmp, runs = setup
    assert all(r["reconstructed"] == CFG.frames and r["failed"] == 0 for r in runs.values())
    for f in range(CFG.frames):
        a, b = tmp / "a" / f"frame_{f:04d}", tmp / "b" / f"frame_{f:04d}"
        for name in ("object.ply", "object.glb"):
            assert (a / name).read_bytes() == (b / name).read_bytes(), (f, name)
        assert _pose(a) == _pose(b)


def test_the_ground_truth_matrix_and_its_xyz_rpy_give_the_same_mesh(setup):
    rec, _, bag, tmp, _ = setup
    replay_bag(bag, rec, tmp / "gt", "ground-truth", max_frames=1)
    a, gt = (trimesh.load(tmp / d / "frame_0000/object.ply", process=False) for d in ("a", "gt"))
    np.testing.assert_array_equal(a.faces, gt.faces)
    np.testing.assert_allclose(a.vertices, gt.vertices, atol=1e-9)


class NodeUnderReplay:
    """The node and a probe (Mesh, PoseStamped, the trigger client) in a private context."""

    def __init__(self, rec, meta):
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        xyz, rpy = _mount(meta)
        self.node = ReconstructionNode(
            context=self.context,
            reconstructor=rec,
            parameter_overrides=[
                Parameter("steps", value=STEPS),
                Parameter("seed", value=SEED),
                Parameter("k", value=1),
                Parameter("camera_T_root_xyz", value=xyz),
                Parameter("camera_T_root_rpy", value=rpy),
            ],
        )
        self.probe = rclpy.create_node("probe", context=self.context)
        self.mesh, self.pose = [], []
        self.subs = [
            self.probe.create_subscription(Mesh, NS + "object_mesh", self.mesh.append, 5),
            self.probe.create_subscription(PoseStamped, NS + "object_pose", self.pose.append, 5),
        ]
        self.client = self.probe.create_client(Trigger, NS + "reconstruct")
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.executor.add_node(self.probe)
        self.node.trigger_configure()
        self.node.trigger_activate()
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()
        assert self.client.wait_for_service(timeout_sec=TIMEOUT)
        assert _wait(lambda: all(s.get_publisher_count() for s in self.subs))

    def has(self, t_img, t_sensor):
        """Whether the node's newest group is stamped ``t_img`` and it holds the sensors'
        messages of that frame."""
        b = self.node.builder
        latest = b.sync.latest()
        try:
            return (
                latest is not None
                and latest[0] == t_img
                and b.joints.get(t_img)[0] == t_sensor
                and b.tactile.get(t_img)[0] == t_sensor
            )
        except ValueError:  # StaleInput: not there yet
            return False

    def trigger(self):
        future = self.client.call_async(Trigger.Request())
        assert _wait(future.done), "the service did not answer"
        return future.result()

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()
        self.probe.destroy_node()
        rclpy.shutdown(context=self.context)


def test_the_node_fed_by_live_replay_gives_the_replay_output(setup):
    rec, meta, bag, tmp, _ = setup
    cfg = rec.cfg
    period, lead = round(1e9 / CFG.rate_hz), round(CFG.sensor_lead_s * 1e9)
    t_img = CFG.start_ns + (CFG.frames - 1) * period
    ros = NodeUnderReplay(rec, meta)
    try:
        assert rec.cfg == cfg  # the node's parameters set what replay used, nothing else
        # the node's inputs are best effort: what a volatile reader misses before it has
        # discovered the replay's publishers is lost, so replay again (same stamps) if so
        for _ in range(3):
            summary = replay_live(bag)
            assert summary["published"] == len(TOPICS) * CFG.frames
            if _wait(lambda: ros.has(t_img, t_img - lead), 2.0):
                break
        assert ros.has(t_img, t_img - lead), "the node never received the last frame"
        answer = ros.trigger()
        assert answer.success, answer.message
        assert _wait(lambda: ros.mesh and ros.pose)
    finally:
        ros.close()
    frame = tmp / "a" / f"frame_{CFG.frames - 1:04d}"  # replay's output for that image
    want = trimesh.load(frame / "object.ply", process=False)
    mesh = ros.mesh[-1]
    vertices = np.array([(p.x, p.y, p.z) for p in mesh.vertices])
    triangles = np.array([t.vertex_indices for t in mesh.triangles])
    np.testing.assert_array_equal(triangles, want.faces)
    np.testing.assert_allclose(vertices, want.vertices, atol=1e-6)
    pose, msg = _pose(frame), ros.pose[-1]
    assert stamp_ns(msg.header) == pose["stamp_ns"] == t_img
    assert msg.header.frame_id == pose["frame_id"] == CFG.camera_frame
    p, q = msg.pose.position, msg.pose.orientation
    np.testing.assert_allclose([p.x, p.y, p.z], pose["position_m"], atol=1e-9)
    np.testing.assert_allclose([q.x, q.y, q.z, q.w], pose["orientation_xyzw"], atol=1e-9)
