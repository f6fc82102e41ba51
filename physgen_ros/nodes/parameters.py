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
}


def configure_reconstructor(rec: Reconstructor, p: Mapping[str, Any]) -> None:
    """Apply ``steps`` (0: the checkpoint's), ``guidance``, ``precision`` (empty: the
    checkpoint's), ``k`` and ``seed`` to ``rec.cfg``; ValueError on an unknown precision."""
    sampler = rec.cfg.sampler
    if int(p["steps"]) > 0:
        sampler = replace(sampler, steps=int(p["steps"]))
    if p["precision"]:
        sampler = replace(sampler, precision=check_precision(str(p["precision"])))
    sampler = replace(sampler, guidance=replace(sampler.guidance, enabled=bool(p["guidance"])))
    rec.cfg = replace(rec.cfg, sampler=sampler, k=int(p["k"]), seed=int(p["seed"]))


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
    )
