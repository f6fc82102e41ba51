"""``physgen replay BAG --out DIR``: a recorded rosbag2 through the node's own path.

Messages are read with rosbags (MCAP or sqlite3) in time order and fed to the same
:class:`~physgen_ros.inference.observation_builder.ObservationBuilder` and
:class:`~physgen_ros.inference.pipeline.Reconstructor` the live node uses; every newly synchronised
image frame is reconstructed once and written with ``preview.write_outputs`` into
``DIR/frame_NNNN/``, plus ``DIR/summary.json``.

``camera_T_root``: there is no TF here (tf2 is not available as wheels), so it comes from
``--camera-T-root``: ``ground-truth`` (a bag made by ``physgen data to-bag`` carries it in
``ground_truth.json``), ``description`` (the hand description's mount), or ``x,y,z,r,p,y``
(a fixed extrinsic, metres and radians). Ground truth, when present, also gives metrics.

Decoding: rosbags refuses some messages that rclpy serialised (rclpy pads a JointState without
velocity or effort with 8 bytes: "CDR message size mismatch"), so a message rosbags cannot
read is decoded by rclpy instead (:func:`decode`); the adapters take either kind.

Reading: :class:`~physgen_ros.replay.bag_source.BagSource`, so a cut or damaged bag (a recorder that
lost power) replays the complete messages it still holds; ``log`` gets one line saying what was
recovered, and the summary carries it as ``recovered``.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
from rosbags.highlevel import AnyReaderError
from rosbags.serde import SerdeError

from msg_adapters.bag_layout import GROUND_TRUTH_FILE, OBJECT_MESH_FILE, TOPICS
from msg_adapters.deferred import message_stamp_ns
from msg_adapters.factory import rclpy_class
from physgen_ros.geometry.transforms import pose_matrix
from physgen_ros.inference.observation_builder import BuilderConfig, ObservationBuilder
from physgen_ros.inference.pipeline import Reconstructor
from physgen_ros.replay.bag_source import BagSource
from physgen_ros.replay.preview import write_outputs

DEFAULT_TOPICS = {key: topic for key, (topic, _) in TOPICS.items()}  # same names as the node


def decode(reader: Any, raw: bytes, msgtype: str) -> Any:
    """A bag message as a rosbags dataclass, or as an rclpy message where rosbags refuses its
    CDR; ``ValueError`` when neither can read it. ``reader``: a ``BagSource`` or an
    ``AnyReader`` (anything whose ``deserialize`` raises rosbags' errors)."""
    try:
        return reader.deserialize(raw, msgtype)
    except (AnyReaderError, SerdeError) as exc:  # AnyReader wraps SerdeError
        # only this fallback needs rclpy: replay of well-formed bags runs on rosbags alone
        from rclpy.serialization import deserialize_message

        try:
            return deserialize_message(bytes(raw), rclpy_class(msgtype))
        except RuntimeError as rclpy_exc:  # rclpy's RMWError
            raise ValueError(
                f"cannot decode {msgtype}: rosbags: {exc}; rclpy: {rclpy_exc}"
            ) from rclpy_exc


def _mount(spec: str, bag: Path, rec: Reconstructor, gt: dict | None) -> Any:
    if spec == "topic":
        return None  # the builder reads the bag's camera_T_root stream
    if spec == "ground-truth":
        if gt is None:
            raise ValueError(f"{bag} has no {GROUND_TRUTH_FILE}: pass --camera-T-root")
        return np.asarray(gt["camera_T_root"], dtype=np.float64)
    if spec == "description":
        desc = rec.hand.description
        mount = desc.default_mount() if desc is not None else None
        if mount is None:
            raise ValueError(f"hand {rec.hand.name!r} has no mount in its description")
        return mount
    try:
        values = [float(v) for v in spec.split(",")]
    except ValueError:
        values = []
    if len(values) != 6:
        raise ValueError(
            "--camera-T-root must be auto, topic, ground-truth, description or x,y,z,r,p,y; "
            f"got {spec!r}"
        )
    return pose_matrix(values[:3], values[3:])


def _ground_truth_mesh(mesh: Any, gt: dict | None, stamp_ns: int) -> Any:
    """The object at its true pose in the frame's camera: a multi-frame bag's
    ``ground_truth.json`` lists each frame's ``camera_T_object`` by stamp (a moving
    viewpoint), a single-frame one has one pose."""
    if mesh is None or gt is None:
        return None
    pose = gt.get("camera_T_object")
    for f in gt.get("frames", ()):
        if int(f["stamp_ns"]) == int(stamp_ns):
            pose = f["camera_T_object"]
    posed = mesh.copy()
    posed.apply_transform(np.asarray(pose, dtype=np.float64))
    return posed


def replay_bag(
    bag: str | Path,
    rec: Reconstructor,
    out: str | Path,
    camera_T_root: str = "auto",
    topics: dict[str, str] | None = None,
    builder_cfg: BuilderConfig | None = None,
    max_frames: int | None = None,
    last_only: bool = False,
    log: Callable[[str], None] | None = None,
) -> dict:
    """Reconstruct every synchronised frame of ``bag`` (``last_only``: only the last, which
    fuses the earlier frames of its grasp as a Trigger at the bag's end would); return (and
    write) the summary.

    ``log`` receives the one-line report when the bag had to be recovered (cut or damaged).
    """
    bag, out = Path(bag), Path(out)
    if not bag.exists():
        raise FileNotFoundError(f"bag not found: {bag}")
    gt_path = bag / GROUND_TRUTH_FILE if bag.is_dir() else None
    gt = json.loads(gt_path.read_text()) if gt_path is not None and gt_path.is_file() else None
    object_mesh = None
    if gt is not None and (bag / OBJECT_MESH_FILE).is_file():
        object_mesh = trimesh.load(bag / OBJECT_MESH_FILE, force="mesh")
    topic_of = {**DEFAULT_TOPICS, **(topics or {})}
    key_of = {topic: key for key, topic in topic_of.items()}
    cfg = builder_cfg or BuilderConfig()
    frames: list[dict] = []
    skipped: dict[str, int] = {}
    last_stamp = None
    with BagSource(bag, log) as reader:
        if topic_of["image"] not in reader.topics:
            raise ValueError(
                f"{bag} has no {topic_of['image']!r} topic; topics: {sorted(reader.topics)}"
            )
        spec = camera_T_root
        if spec == "auto":  # the bag's own poses where it has them (a moving viewpoint)
            spec = "topic" if topic_of["camera_T_root"] in reader.topics else "ground-truth"
        if spec == "topic":
            cfg = replace(cfg, camera_T_root_source="topic")
        # the bag's own clock (the newest stamp read so far) for the builder's age rule: the
        # replay sees a camera that fell silent in the recording as the live node would have
        bag_clock = [0]
        builder = ObservationBuilder(rec.hand, _mount(spec, bag, rec, gt), cfg,
                                     clock=lambda: bag_clock[0])
        def reconstruct_latest() -> None:
            entry: dict[str, Any] = {"stamp_ns": pending}
            try:
                obs = builder.observation()
                earlier, unusable = builder.frames()  # fused as the node does
                result = rec.reconstruct(obs, frames=earlier)
                entry["views"] = result.views
                if unusable:
                    entry["frames_not_built"] = unusable
                hand = rec.hand.posed_mesh(obs.joint_positions, obs.camera_T_root)
                folder = out / f"frame_{len(frames):04d}"
                gt_mesh = _ground_truth_mesh(object_mesh, gt, obs.stamp_ns)
                entry.update(write_outputs(obs, result, folder, hand.vertices, gt_mesh, earlier))
                entry["folder"] = str(folder)
            except ValueError as exc:
                entry["error"] = str(exc)
            frames.append(entry)

        def done() -> bool:
            return max_frames is not None and sum("folder" in f for f in frames) >= max_frames

        # a completed group is reconstructed once a later message (or the end) shows that
        # everything stamped with it has been read: a bag's messages of one stamp may come in
        # any order
        pending = None
        for topic, msgtype, t_log, raw in reader.messages(key_of):
            key = key_of[topic]
            if pending is not None and t_log > pending and not last_only:
                reconstruct_latest()
                pending = None
                if done():
                    break
            try:
                msg = decode(reader, raw, msgtype)
            except ValueError as exc:
                skipped[f"undecodable_{key}"] = skipped.get(f"undecodable_{key}", 0) + 1
                frames.append({"error": f"{topic}: {exc}"})
                continue
            try:
                bag_clock[0] = max(bag_clock[0], message_stamp_ns(msg))
                if key != "tactile" or cfg.use_tactile:
                    builder.add(key, msg)
            except ValueError as exc:
                skipped[f"malformed_{key}"] = skipped.get(f"malformed_{key}", 0) + 1
                frames.append({"error": f"{topic}: {exc}"})
                continue
            latest = builder.sync.latest()
            if latest is None or latest[0] == last_stamp:
                continue
            last_stamp = pending = latest[0]
        if pending is not None and not done():
            reconstruct_latest()
        recovered = reader.recovery_summary()
    summary = {
        "bag": str(bag),
        "frames": frames,
        "reconstructed": sum("folder" in f for f in frames),
        "failed": sum("error" in f for f in frames),
        "skipped_messages": skipped,
    }
    if recovered is not None:
        summary["recovered"] = recovered
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary
