"""Shared pieces of the reconstruction node's DDS tests.

:class:`Ros` runs a :class:`ReconstructionNode` (tiny untrained models injected) and a probe
node — publishers on the six inputs, subscribers on the outputs and ``/diagnostics``, a
``~/reconstruct`` client — on one executor thread in a private rclpy context. The ``random_*``
functions make well-typed but arbitrary input messages for the fuzz test.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, qos_profile_sensor_data
from rclpy.serialization import deserialize_message
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import CameraInfo, Image, JointState, PointCloud2, PointField
from shape_msgs.msg import Mesh
from std_srvs.srv import Trigger
from visualization_msgs.msg import Marker

from msg_adapters.factory import RclpyFactory, header
from physgen_ros.data.bags import sample_messages
from physgen_ros.inference.pipeline import Reconstructor
from physgen_ros.models.flow import FlowTransformer
from physgen_ros.models.flow_config import flow_tiny
from physgen_ros.models.vae import StructureVAE, vae_tiny
from physgen_ros.nodes.main_thread_jobs import MainThreadJobs
from physgen_ros.nodes.reconstruction_node import ReconstructionNode

TIMEOUT = 60.0
FRAME = "camera_color_optical_frame"
ROOT_LINK = "l_hand_palm_link"
NS = "/reconstruction_node/"
# key → (topic, type) of the node's inputs
INPUTS = {
    "image": ("camera/image", Image),
    "camera_info": ("camera/camera_info", CameraInfo),
    "object_mask": ("masks/object", Image),
    "hand_mask": ("masks/hand", Image),
    "joint_states": ("joint_states", JointState),
    "tactile": ("tactile", PointCloud2),
}


def tiny_reconstructor(hand, sensors) -> Reconstructor:
    """Untrained tiny models: the node's path is tested, not the reconstruction quality."""
    return Reconstructor(StructureVAE(vae_tiny()), FlowTransformer(flow_tiny()), hand, sensors)


def mount_parameters(meta: dict) -> list[Parameter]:
    """``camera_T_root_xyz/rpy`` of the sample's ground-truth mount."""
    root = np.asarray(meta["camera_T_root"])
    rpy = Rotation.from_matrix(root[:3, :3]).as_euler("xyz").tolist()
    return [
        Parameter("camera_T_root_xyz", value=root[:3, 3].tolist()),
        Parameter("camera_T_root_rpy", value=rpy),
    ]


def wait(pred, timeout: float = TIMEOUT) -> bool:
    """Poll ``pred`` until it is true or ``timeout`` [s] passes."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.05)
    return False


class Ros:
    """The node under test and a probe node on one executor thread (close() when done)."""

    def __init__(
        self,
        rec: Reconstructor,
        meta: dict,
        parameters: Sequence[Parameter] = (),
        publisher_qos: QoSProfile = qos_profile_sensor_data,
        jobs: MainThreadJobs | None = None,
    ) -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = ReconstructionNode(
            context=self.context,
            reconstructor=rec,
            jobs=jobs,
            parameter_overrides=[
                Parameter("steps", value=2),
                # the tests pace their own inputs: a loaded machine must not make them stale
                Parameter("max_input_age", value=60.0),
                *mount_parameters(meta),
                *parameters,
            ],
        )
        self.probe = rclpy.create_node("probe", context=self.context)
        self.out: dict[str, list] = {"marker": [], "mesh": [], "pose": [], "diagnostics": []}
        sub = self.probe.create_subscription
        # raw: untrained models make meshes of ~10⁶ faces, and deserialising them into Python
        # objects on the executor would hold up the service answers; see marker() / mesh()
        sub(Marker, NS + "object_marker", self.out["marker"].append, 5, raw=True)
        sub(Mesh, NS + "object_mesh", self.out["mesh"].append, 5, raw=True)
        sub(PoseStamped, NS + "object_pose", self.out["pose"].append, 5)
        sub(DiagnosticArray, "/diagnostics", self.out["diagnostics"].append, 10)
        self.pubs = {
            k: self.probe.create_publisher(cls, topic, publisher_qos)
            for k, (topic, cls) in INPUTS.items()
        }
        self.client = self.probe.create_client(Trigger, NS + "reconstruct")
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.executor.add_node(self.probe)
        self.node.trigger_configure()
        self.node.trigger_activate()
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()
        assert self.client.wait_for_service(timeout_sec=TIMEOUT)

    def sample(self, arrays: dict, meta: dict, sensors, t_ns: int) -> dict:
        """The sample's six messages for image stamp ``t_ns`` (sensors 1 ms earlier)."""
        return sample_messages(
            RclpyFactory(), arrays, meta, sensors, ROOT_LINK, t_ns, 1_000_000, FRAME
        )

    def publish(self, msgs: dict) -> None:
        """Publish key → message (keys of :data:`INPUTS`), in the dict's order."""
        for key, msg in msgs.items():
            self.pubs[key].publish(msg)

    def publish_until_synced(self, msgs: dict, t_ns: int, timeout: float = TIMEOUT) -> None:
        """Publish ``msgs`` (again, best effort may drop) until the node's newest group is
        stamped ``t_ns``; then give the joint/tactile messages a moment to land too."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.publish(msgs)
            if wait(lambda: self._synced(t_ns), 0.5):
                time.sleep(0.1)
                return
        raise AssertionError(f"the node never grouped the messages stamped {t_ns}")

    def _synced(self, t_ns: int) -> bool:
        latest = self.node.builder.sync.latest()
        return latest is not None and latest[0] == t_ns

    def trigger(self, timeout: float = TIMEOUT) -> Trigger.Response:
        future = self.client.call_async(Trigger.Request())
        assert wait(future.done, timeout), "the service did not answer"
        return future.result()

    def diagnostic(self, pred, timeout: float = 5.0) -> dict[str, str] | None:
        """Key → value (plus ``level``, ``message``) of the first new diagnostics status
        satisfying ``pred``; None if none arrives within ``timeout``."""
        start = len(self.out["diagnostics"])
        found: list[dict[str, str]] = []

        def check() -> bool:
            for msg in self.out["diagnostics"][start:]:
                for status in msg.status:
                    d = {kv.key: kv.value for kv in status.values}
                    d.update(level=str(int.from_bytes(status.level)), message=status.message)
                    if pred(d):
                        found.append(d)
                        return True
            return False

        return found[0] if wait(check, timeout) else None

    def marker(self, i: int = -1) -> Marker:
        """The ``i``-th Marker received."""
        return deserialize_message(self.out["marker"][i], Marker)

    def mesh(self, i: int = -1) -> Mesh:
        """The ``i``-th shape_msgs/Mesh received."""
        return deserialize_message(self.out["mesh"][i], Mesh)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.probe.destroy_node()
        rclpy.shutdown(context=self.context)


# ----------------------------------------------------------------- random messages
_ENCODINGS = ("rgb8", "bgr8", "rgba8", "bgra8", "mono8", "8UC1", "mono16", "16UC1")
_ODD_ENCODINGS = ("32FC1", "16SC1", "8UC3", "bayer_rggb8", "yuv422", "", "RGB8", "rgb16")


def _random_string(rng: np.random.Generator, n_max: int = 12) -> str:
    alphabet = list("abcxyz_019/ .é✓")
    return "".join(rng.choice(alphabet, size=int(rng.integers(0, n_max + 1))))


def _stamp(rng: np.random.Generator, t_ns: int):
    # mostly around t_ns; sometimes zero or far off (below 2³⁰ s), as broken drivers send
    choice = rng.integers(4)
    if choice == 0:
        t_ns = 0
    elif choice == 1:
        t_ns = int(rng.integers(0, 2**30)) * 1_000_000_000
    else:
        t_ns += int(rng.integers(-200_000_000, 200_000_000))
    return header(RclpyFactory(), max(int(t_ns), 0), _random_string(rng))


def random_image(rng: np.random.Generator, t_ns: int, hint: tuple[int, int] = (120, 160)) -> Image:
    """An Image of random size, encoding, step, endianness and data; half of them consistent
    (data = step × height), some of the size ``hint`` (H, W) so they group with real ones."""
    msg = Image(header=_stamp(rng, t_ns))
    odd = rng.random() < 0.2
    msg.encoding = str(rng.choice(_ODD_ENCODINGS if odd else _ENCODINGS))
    r = rng.random()
    if r < 0.05:  # absurd sizes with little data: must not allocate
        msg.height, msg.width = (int(v) for v in rng.integers(0, 2**32, size=2))
    elif r < 0.4:
        msg.height, msg.width = hint
    else:
        msg.height, msg.width = (int(v) for v in rng.integers(0, 64, size=2))
    bpp = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono16": 2, "16UC1": 2}.get(
        msg.encoding, 1
    )
    if rng.random() < 0.3:
        bpp = int(rng.choice([1, 2, 3, 4, 6, 8]))
    row = msg.width * bpp
    step = rng.choice([row, row, row + int(rng.integers(0, 8)), row // 2, 0])
    msg.step = int(min(step, 2**32 - 1))
    msg.is_bigendian = int(rng.integers(0, 2))
    size = msg.step * msg.height if msg.step * msg.height < 1 << 17 else 100
    if rng.random() < 0.3:
        size = int(rng.integers(0, 1 << 12))
    msg.data = rng.integers(0, 256, size=size, dtype=np.uint8).tobytes()
    return msg


def random_camera_info(
    rng: np.random.Generator, t_ns: int, hint: tuple[int, int] = (120, 160)
) -> CameraInfo:
    """A CameraInfo with random size (often ``hint``), K (NaN, zero, negative, huge entries
    or a plausible matrix), D, binning and ROI."""
    msg = CameraInfo(header=_stamp(rng, t_ns))
    if rng.random() < 0.5:
        msg.height, msg.width = hint
    else:
        msg.height, msg.width = (int(v) for v in rng.integers(0, 80, size=2))
    special = np.array([np.nan, np.inf, -np.inf, 0.0, -1.0, 1e-300, 1e300])
    if rng.random() < 0.5:
        f = 10.0 ** rng.uniform(-3, 6)
        k = np.array(
            [f, 0, rng.normal(80, 100), 0, f * rng.uniform(0.5, 2), rng.normal(60, 100), 0, 0, 1]
        )
    else:
        k = rng.normal(0, 100, size=9)
    mask = rng.random(9) < 0.1
    k[mask] = rng.choice(special, size=int(mask.sum()))
    msg.k = k.tolist()
    msg.d = rng.normal(0, 1, size=int(rng.integers(0, 15))).tolist()
    msg.distortion_model = str(rng.choice(["plumb_bob", "rational_polynomial", "", "fisheye"]))
    if rng.random() < 0.2:
        msg.binning_x, msg.binning_y = (int(v) for v in rng.integers(0, 3, size=2))
    if rng.random() < 0.2:
        msg.roi.width, msg.roi.height = (int(v) for v in rng.integers(0, 80, size=2))
    return msg


def random_joint_state(rng: np.random.Generator, t_ns: int, names: Sequence[str]) -> JointState:
    """A JointState mixing the hand's and unknown names (repeats now and then), in-limit,
    out-of-limit, NaN and inf positions, and position / velocity / effort lengths that may not
    match the names."""
    msg = JointState(header=_stamp(rng, t_ns))
    pool = [*names, *(_random_string(rng) for _ in range(4))]
    n = int(rng.integers(0, len(pool) + 1))
    chosen = rng.choice(pool, size=n, replace=rng.random() < 0.2)
    msg.name = [str(c) for c in chosen]
    m = n if rng.random() < 0.8 else int(rng.integers(0, n + 3))
    pos = rng.uniform(-0.2, 1.8, size=m) * (1.0 if rng.random() < 0.7 else 5.0)
    mask = rng.random(m) < 0.1
    pos[mask] = rng.choice([np.nan, np.inf, -np.inf, 1e308], size=int(mask.sum()))
    msg.position = pos.tolist()
    msg.velocity = rng.normal(size=int(rng.integers(0, 3))).tolist()
    msg.effort = rng.normal(size=int(rng.integers(0, 3))).tolist()
    return msg


def random_pointcloud2(rng: np.random.Generator, t_ns: int) -> PointCloud2:
    """A PointCloud2 with random fields (names, offsets, datatypes, counts), steps and data;
    half of them with the tactile layout (``msg_adapters.tactile``) and random records."""
    from msg_adapters.tactile import _DTYPE, POINT_STEP, TACTILE_FIELDS

    msg = PointCloud2(header=_stamp(rng, t_ns))
    names = [n for n, _ in TACTILE_FIELDS]
    layout = rng.random() < 0.5
    fields = []
    for name, kind in TACTILE_FIELDS:
        if not layout and rng.random() < 0.5:
            continue
        fields.append(
            PointField(
                name=name,
                offset=_DTYPE.fields[name][1] if layout else int(rng.integers(0, 48)),
                datatype=kind if layout or rng.random() < 0.8 else int(rng.integers(0, 12)),
                count=1 if layout or rng.random() < 0.9 else int(rng.integers(0, 4)),
            )
        )
    for _ in range(int(rng.integers(0, 3))):
        fields.append(
            PointField(
                name=str(rng.choice([*names, _random_string(rng)])) if not layout else "extra",
                offset=int(rng.integers(0, 2**16)),
                datatype=int(rng.integers(0, 256)),
                count=int(rng.integers(0, 5)),
            )
        )
    msg.fields = fields
    if layout:
        msg.height, msg.width, msg.point_step = 1, int(rng.integers(0, 300)), POINT_STEP
        msg.row_step = msg.width * POINT_STEP
    else:
        msg.height = int(rng.choice([0, 1, 1, 2, int(rng.integers(0, 2**32))]))
        msg.width = int(rng.choice([0, int(rng.integers(0, 300)), int(rng.integers(0, 2**32))]))
        msg.point_step = int(
            rng.choice([0, 36, int(rng.integers(0, 64)), int(rng.integers(0, 2**32))])
        )
        msg.row_step = int(
            rng.choice([msg.point_step * msg.width % 2**32, int(rng.integers(0, 2**32))])
        )
    msg.is_bigendian = bool(rng.integers(0, 2)) if not layout else bool(rng.random() < 0.1)
    msg.is_dense = bool(rng.integers(0, 2))
    n = msg.width * msg.height * msg.point_step
    size = n if n < 1 << 16 and rng.random() < 0.7 else int(rng.integers(0, 1 << 13))
    data = rng.integers(0, 256, size=size, dtype=np.uint8)
    if layout and rng.random() < 0.5 and size >= n:
        # plausible records: known (sensor, taxel) pairs mostly, a few contacts
        rec = np.frombuffer(data[:n].tobytes(), dtype=_DTYPE).copy()
        rec["sensor_id"] = rng.integers(0, 8, size=len(rec))
        rec["taxel_id"] = rng.integers(0, 30, size=len(rec))
        rec["contact"] = rng.random(len(rec)) < 0.2
        data = np.frombuffer(rec.tobytes(), dtype=np.uint8)
    msg.data = data.tobytes()
    return msg
