"""``physgen data to-bag``: a grasp as an MCAP rosbag2 with the live node's topics.

The bag replays a short observation stream the way the robot would publish it: ``frames``
frames at ``rate_hz``; per frame the image, both masks, the camera_info and ``camera_T_root``
(TransformStamped, camera → hand root) share one stamp; joint_states and tactile are stamped
``sensor_lead_s`` earlier (so "the latest joint_states / tactile before the image stamp" is
exercised). Frame ids: the camera optical frame for camera topics and as the pose's parent,
the hand root link for tactile (positions are per-taxel in each fingertip link frame, see
``msg_adapters.tactile``) and as the pose's child, none for joint_states.

Given several views of one grasp (:func:`views_to_bag`) frame f shows view f mod V: a
moving viewpoint around a grasp that does not change, each frame with its own pose in the
``camera_T_root`` stream (so replay takes the poses from the bag, not from the ground truth),
and ``ground_truth.json`` lists every frame's ``camera_T_object`` by stamp.

Tactile readings are simulated from the sample's contact taxels: every taxel calibrated at a
mid-scale rest value, contacted taxels with a Z rise well above the contact threshold.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from msg_adapters.bag_layout import GROUND_TRUTH_FILE, OBJECT_MESH_FILE, TOPICS
from msg_adapters.camera_info import intrinsics_to_camera_info
from msg_adapters.factory import RosbagsFactory, stamp_ns
from msg_adapters.image import mask_to_image, rgb_to_image
from msg_adapters.joint_state import positions_to_joint_state
from msg_adapters.tactile import readings_to_pointcloud2
from msg_adapters.transform import matrix_to_transform
from physgen_ros.geometry.camera import Intrinsics
from physgen_ros.touch.sensor_file import HandSensors
from physgen_ros.touch.xela import TactileReadings

REST_COUNTS = (32512, 32512, 36000)  # XELA rest values: X, Y mid-scale, Z offset
CONTACT_RISE_COUNTS = 400  # well above the default 60-count contact threshold


@dataclass(frozen=True)
class BagConfig:
    """Stream shape and frame ids of a sample bag."""

    frames: int = 3
    rate_hz: float = 10.0
    start_ns: int = 1_700_000_000_000_000_000
    sensor_lead_s: float = 0.005
    camera_frame: str = "camera_color_optical_frame"

    def __post_init__(self) -> None:
        if self.frames < 1 or self.rate_hz <= 0:
            raise ValueError("a bag needs frames ≥ 1 at a positive rate")


def simulated_readings(
    sensors: HandSensors, contact_taxels: np.ndarray, stamp: float
) -> tuple[TactileReadings, np.ndarray]:
    """Readings of every taxel with ``contact_taxels`` (K, 2) (sensor, taxel) in contact, and
    the taxels' link-frame positions."""
    sid, tid = sensors.taxel_table()
    on = {(int(s), int(t)) for s, t in np.asarray(contact_taxels).reshape(-1, 2)}
    contact = np.array([(int(s), int(t)) in on for s, t in zip(sid, tid, strict=True)])
    delta = np.zeros((len(sid), 3), np.float32)
    delta[contact, 2] = CONTACT_RISE_COUNTS
    raw = (np.asarray(REST_COUNTS)[None, :] + delta).astype(np.uint16)
    readings = TactileReadings(sid, tid, raw, delta, contact, np.ones(len(sid), bool), stamp)
    return readings, sensors.geometry(sid, tid)[0]


def sample_messages(
    factory: Any,
    arrays: dict,
    meta: dict,
    sensors: HandSensors,
    root_link: str,
    t_img_ns: int,
    sensor_lead_ns: int = 5_000_000,
    camera_frame: str = "camera_color_optical_frame",
    with_pose: bool = False,
) -> dict[str, Any]:
    """One frame of a grasp sample's stream: topic key (:data:`TOPICS`) → message.

    The image, both masks and the camera_info are stamped ``t_img_ns``; joint_states and
    tactile ``sensor_lead_ns`` earlier. ``factory`` picks the backend (``msg_adapters.factory``:
    rosbags for bags, rclpy for a live publisher). Keys are in publishing order.
    ``with_pose``: also ``camera_T_root`` (the sample's, stamped with the image).
    """
    intr = Intrinsics(
        **{**meta["intrinsics"], "distortion": tuple(meta["intrinsics"]["distortion"])}
    )
    t_sensor = int(t_img_ns) - int(sensor_lead_ns)
    readings, positions = simulated_readings(
        sensors, np.asarray(meta["contact_taxels"]), t_sensor * 1e-9
    )
    out = {
        "joint_states": positions_to_joint_state(factory, meta["joints"], t_sensor),
        "tactile": readings_to_pointcloud2(readings, positions, root_link, t_sensor, factory),
    }
    if with_pose:  # before the images: a frame's pose is there when its group completes
        out["camera_T_root"] = matrix_to_transform(
            factory, meta["camera_T_root"], t_img_ns, camera_frame, root_link)
    return {
        **out,
        "image": rgb_to_image(factory, arrays["rgb"], t_img_ns, camera_frame),
        "camera_info": intrinsics_to_camera_info(factory, intr, t_img_ns, camera_frame),
        "hand_mask": mask_to_image(factory, arrays["hand_mask"], t_img_ns, camera_frame),
        "object_mask": mask_to_image(factory, arrays["object_mask"], t_img_ns, camera_frame),
    }


def sample_to_bag(
    arrays: dict,
    meta: dict,
    out: str | Path,
    sensors: HandSensors,
    root_link: str,
    cfg: BagConfig | None = None,
    object_mesh: trimesh.Trimesh | None = None,
) -> Path:
    """Write the grasp sample (``arrays``, ``meta`` from the dataset) as an MCAP bag at ``out``.

    Ground truth for offline evaluation goes beside the bag's files, in the bag folder:
    ``ground_truth.json`` (the sample's metadata: object id, ``camera_T_object``, placement …)
    and, when given, ``object.ply`` (the object mesh in its own frame, metres).
    """
    return views_to_bag([(arrays, meta)], out, sensors, root_link, cfg, object_mesh)


def views_to_bag(
    views: list[tuple[dict, dict]],
    out: str | Path,
    sensors: HandSensors,
    root_link: str,
    cfg: BagConfig | None = None,
    object_mesh: trimesh.Trimesh | None = None,
) -> Path:
    """Write views of one grasp (``(arrays, meta)`` each) as a bag: frame f shows view
    f mod len(views) (module docstring). ``ground_truth.json`` is the last frame's metadata
    with ``frames``: every frame's stamp, view index, ``camera_T_object`` and
    ``camera_T_root``."""
    cfg = cfg or BagConfig()
    if not views:
        raise ValueError("no views to write")
    for _, meta in views:
        if meta.get("kind") != "grasp":
            raise ValueError(
                "only grasp samples carry hand and touch: cannot make a bag of "
                f"a {meta.get('kind')!r} sample"
            )
    first = views[0][1]
    for _, meta in views[1:]:
        if (meta["object"] != first["object"] or meta.get("grasp_index") != first.get(
                "grasp_index")):
            raise ValueError("the views of one bag must show one grasp of one object")
    out = Path(out)
    if out.exists():
        raise ValueError(f"{out} exists; rosbag2 writes a new folder")
    ts = get_typestore(Stores.ROS2_JAZZY)
    fac = RosbagsFactory(ts)
    period = round(1e9 / cfg.rate_hz)
    lead = round(cfg.sensor_lead_s * 1e9)
    frames = []
    with Writer(out, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conns = {k: writer.add_connection(t, m, typestore=ts) for k, (t, m) in TOPICS.items()}
        for f in range(cfg.frames):
            t_img = cfg.start_ns + f * period
            arrays, meta = views[f % len(views)]
            msgs = sample_messages(
                fac, arrays, meta, sensors, root_link, t_img, lead, cfg.camera_frame, True
            )
            for key, msg in msgs.items():
                t = stamp_ns(msg.header)
                writer.write(conns[key], t, ts.serialize_cdr(msg, TOPICS[key][1]))
            frames.append({"stamp_ns": t_img, "view_index": meta.get("view_index"),
                           "camera_T_object": meta["camera_T_object"],
                           "camera_T_root": meta["camera_T_root"]})
    last = views[(cfg.frames - 1) % len(views)][1]
    (out / GROUND_TRUTH_FILE).write_text(json.dumps({**last, "frames": frames}, indent=1))
    if object_mesh is not None:
        object_mesh.export(out / OBJECT_MESH_FILE)
    return out
