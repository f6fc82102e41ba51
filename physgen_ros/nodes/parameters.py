"""The reconstruction node's parameters: every one declared in one place with its default
(:data:`PARAMETERS`, documented in ``config/reconstruction_node.yaml``), and what they set on
configure: the Reconstructor's sampler settings, the camera → hand-root mount and the
observation builder's synchronisation. ROS-free: ``p`` is the parameters' values by name.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace
from typing import Any

from physgen_ros.geometry.transforms import pose_matrix
from physgen_ros.hand.model import HandModel
from physgen_ros.inference.grasp_frames import FusionConfig
from physgen_ros.inference.observation_builder import BuilderConfig
from physgen_ros.inference.pipeline import Reconstructor
from physgen_ros.models.precision import check_precision

# Every parameter, declared in one place: name → default (see config/reconstruction_node.yaml).
PARAMETERS: dict[str, Any] = {
    "checkpoint": "",  # Stage A folder; empty: the shipped model
    "autostart": True,
    "use_hand_mask": True,  # subscribe masks/hand; false: render it from FK
    "use_tactile": True,
    "camera_T_root_xyz": [0.0],  # [x, y, z] [m]; [0.0] (one value): the hand description's mount
    "camera_T_root_rpy": [0.0, 0.0, 0.0],
    # "mount": the fixed extrinsic above or the hand's mount (kinematic: moves with the
    # joints); "topic": subscribe camera_T_root (geometry_msgs/TransformStamped)
    "camera_T_root_source": "mount",
    "pose_max_age": 0.1,  # [s] camera_T_root before the image stamp (source "topic")
    "sync_slop": 0.05,  # [s] image / masks / camera_info
    "joint_max_age": 0.2,  # [s] before the image stamp
    "tactile_max_age": 0.2,
    "steps": 0,  # Euler steps; 0: the checkpoint's default (stage_a.json)
    "k": 1,
    "seed": 42,
    "guidance": True,
    "precision": "",  # auto / fp32 / bf16; empty: the checkpoint's (stage_a.json, auto)
    "continuous": False,
    "max_rate": 0.5,  # [Hz] continuous mode
    "input_poll_rate": 20.0,  # [Hz] inputs are taken in batches this often (input_polling)
    "max_input_age": 1.0,  # [s] on the node's clock: an older newest group fails; 0: no bound
    # frames of one grasp (inference.grasp_frames, observation_builder)
    "fusion_max_frames": 3,  # the newest frame included; 1: single view
    "fusion_history_frames": 8,  # earlier groups kept ...
    "fusion_history_spacing": 0.5,  # [s] ... this far apart (stamps)
    "fusion_max_frame_age": 5.0,  # [s] before the newest frame
    "fusion_min_view_angle_deg": 15.0,
    "fusion_joint_tolerance": 0.05,  # [rad] finger motion that starts a new grasp
    "fusion_contact_tolerance": 0.005,  # [m] contact motion in the hand that does too
    "fusion_carve_margin_voxels": 1.0,  # < 0: no carve of the fused shape
    "fusion_fill_min_views": 2,  # uncovered object rays of this many frames are filled; 0: none
    "fusion_align_max_shift": 0.015,  # [m] each frame's pose corrected against its hand mask
    "fusion_model_evidence": "",  # fused / reference; empty: the checkpoint's (grasp_frames)
}


def configure_reconstructor(rec: Reconstructor, p: Mapping[str, Any]) -> None:
    """Apply ``steps`` (0: the checkpoint's), ``guidance``, ``precision`` (empty: the
    checkpoint's), ``k``, ``seed`` and the ``fusion_*`` frame rules to ``rec.cfg``;
    ValueError on an unknown precision or a bad fusion setting."""
    sampler = rec.cfg.sampler
    if int(p["steps"]) > 0:
        sampler = replace(sampler, steps=int(p["steps"]))
    if p["precision"]:
        sampler = replace(sampler, precision=check_precision(str(p["precision"])))
    sampler = replace(sampler, guidance=replace(sampler.guidance, enabled=bool(p["guidance"])))
    carve = float(p["fusion_carve_margin_voxels"])
    fill = int(p["fusion_fill_min_views"])
    if fill < 0:
        raise ValueError(f"fusion_fill_min_views must be ≥ 0 (0: no fill), got {fill}")
    fusion = FusionConfig(
        max_frames=int(p["fusion_max_frames"]),
        max_frame_age=float(p["fusion_max_frame_age"]),
        min_view_angle_deg=float(p["fusion_min_view_angle_deg"]),
        joint_tolerance=float(p["fusion_joint_tolerance"]),
        contact_tolerance=float(p["fusion_contact_tolerance"]),
        carve_margin_voxels=None if carve < 0 else carve,
        fill_min_views=fill or None,
        align_max_shift_m=float(p["fusion_align_max_shift"]),
        model_evidence=str(p["fusion_model_evidence"]) or rec.cfg.fusion.model_evidence,
    )
    rec.cfg = replace(rec.cfg, sampler=sampler, k=int(p["k"]), seed=int(p["seed"]),
                      fusion=fusion)


def mount_from(p: Mapping[str, Any], hand: HandModel) -> Any:
    """The camera → hand-root mount: the fixed ``camera_T_root_xyz/rpy`` when three values are
    given, else the hand description's mount; ``ValueError`` when there is neither."""
    if len(p["camera_T_root_xyz"]) == 3:
        return pose_matrix(p["camera_T_root_xyz"], p["camera_T_root_rpy"])
    desc = hand.description
    mount = desc.default_mount() if desc is not None else None
    if mount is None:
        raise ValueError(
            "no camera_T_root: set camera_T_root_xyz/rpy or give the hand description a mount"
        )
    return mount


def builder_config(p: Mapping[str, Any]) -> BuilderConfig:
    """The observation builder's synchronisation and optional inputs."""
    return BuilderConfig(
        sync_slop=float(p["sync_slop"]),
        joint_max_age=float(p["joint_max_age"]),
        tactile_max_age=float(p["tactile_max_age"]),
        use_hand_mask=bool(p["use_hand_mask"]),
        use_tactile=bool(p["use_tactile"]),
        max_input_age=float(p["max_input_age"]),
        camera_T_root_source=str(p["camera_T_root_source"]),
        pose_max_age=float(p["pose_max_age"]),
        # no history when a single view is asked for: nothing to keep
        history_frames=int(p["fusion_history_frames"]) if int(p["fusion_max_frames"]) > 1 else 0,
        history_spacing=float(p["fusion_history_spacing"]),
    )
