"""One synchronised observation, and a frame of it posed for the reconstruction.

:func:`pose_frame` is steps 1–2 of ``pipeline.Reconstructor.reconstruct`` for any frame of
the grasp: validate the image, masks, joints and ``camera_T_root``; pose the hand by FK;
render its mask when none is given (the data engine's renderer); the camera-frame contacts
(given, or FK of the sensor links from tactile readings). The reference frame (the newest)
places the grid; every other frame only lends its evidence (``geometry.fused``), so a frame
that fails here is left out with its reason (:func:`frame_report`) instead of failing the
request, while the reference's failure is the request's.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import torch
import trimesh

from physgen_ros.geometry.camera import Intrinsics
from physgen_ros.geometry.fused import FrameEvidence
from physgen_ros.geometry.render import SceneItem, render
from physgen_ros.geometry.transforms import check_transform
from physgen_ros.hand.model import HandModel
from physgen_ros.touch.contacts import contacts_in_camera
from physgen_ros.touch.sensor_file import HandSensors
from physgen_ros.touch.xela import TactileReadings


@dataclass(frozen=True, eq=False)
class Observation:
    """One synchronised observation.

    rgb : (H, W, 3) uint8, rectified; object_mask : (H, W) bool, visible object pixels;
    hand_mask : (H, W) bool or None (rendered from FK when None); intrinsics : of the image;
    joint_positions : the hand's joints by name [rad]; camera_T_root : (4, 4) hand root pose in
    the camera optical frame [m]; contact_points : (K, 3) camera-frame contacts [m], or
    ``tactile`` readings to derive them from (FK of the sensor links); neither: touch-free.
    """

    rgb: np.ndarray
    object_mask: np.ndarray
    intrinsics: Intrinsics
    joint_positions: Mapping[str, float]
    camera_T_root: np.ndarray
    hand_mask: np.ndarray | None = None
    contact_points: np.ndarray | None = None
    tactile: TactileReadings | None = None
    stamp_ns: int = 0
    frame_id: str = "camera"

    @property
    def has_touch(self) -> bool:
        """A tactile source reporting no contact is still touch ("nothing is touched")."""
        return self.contact_points is not None or self.tactile is not None


@dataclass(frozen=True, eq=False)
class PosedFrame:
    """An observation with its hand posed: what the grid placement and the evidence need."""

    obs: Observation
    rgb: np.ndarray
    object_mask: np.ndarray  # (H, W) bool
    hand_mask: np.ndarray  # (H, W) bool, given or rendered
    camera_T_root: np.ndarray  # (4, 4), checked
    joints: torch.Tensor  # the hand's joint vector
    fingertips: np.ndarray  # (F, 3) camera frame [m]
    hand_vertices: np.ndarray  # (V, 3) the posed hand mesh, camera frame [m]
    contacts: np.ndarray  # (K, 3) camera frame [m]; empty: none
    hand_mesh: trimesh.Trimesh | None = None  # the posed hand, camera frame [m]
    hand_items: tuple[SceneItem, ...] = ()  # the same hand as its links (hand_scene_items)

    def hand_render(self) -> tuple[np.ndarray, np.ndarray]:
        """(mask, depth) of the posed hand alone at this frame's believed pose: one render,
        kept (the pose correction and the carve both read it)."""
        cached = self.__dict__.get("_hand_render")
        if cached is None:
            items = self.hand_items or (SceneItem(self.hand_mesh, np.eye(4), "hand"),)
            out = render(self.obs.intrinsics, list(items))
            cached = (out.hand_mask, out.depth)
            object.__setattr__(self, "_hand_render", cached)
        return cached

    def evidence(self, ref_T_frame: np.ndarray | None = None,
                 depth: np.ndarray | None = None) -> FrameEvidence:
        """This frame's masks and contacts for ``geometry.fused`` (None: the reference),
        with ``depth`` the posed hand's depth image where the caller has it."""
        return FrameEvidence(self.object_mask, self.hand_mask, self.obs.intrinsics,
                             ref_T_frame, self.contacts, depth)


def _check_images(obs: Observation) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rgb = np.asarray(obs.rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"rgb must be (H, W, 3), got shape {rgb.shape}")
    h, w = rgb.shape[:2]
    if (obs.intrinsics.height, obs.intrinsics.width) != (h, w):
        raise ValueError(
            f"image is {w}×{h} but camera_info says "
            f"{obs.intrinsics.width}×{obs.intrinsics.height}"
        )
    obj = np.asarray(obs.object_mask).astype(bool)
    if obj.shape != (h, w):
        raise ValueError(f"object mask is {obj.shape[::-1]}, image is {(w, h)}")
    if not obj.any():
        raise ValueError("the object mask is empty: no visible object pixels")
    pose = check_transform(obs.camera_T_root, "camera_T_root")
    return rgb, obj, pose


def observation_contacts(
    obs: Observation, hand: HandModel, sensors: HandSensors | None, link_tfs: dict
) -> np.ndarray:
    """Camera-frame contact points of ``obs`` (empty: none)."""
    if obs.contact_points is not None:
        pts = np.asarray(obs.contact_points, dtype=np.float64).reshape(-1, 3)
        if not np.isfinite(pts).all():
            raise ValueError("contact points contain NaN or infinite values")
        return pts
    if obs.tactile is not None:
        if sensors is None:
            raise ValueError(f"hand {hand.name!r} has no sensor file for tactile input")
        tfs = {k: v.numpy() for k, v in link_tfs.items()}
        return contacts_in_camera(sensors, obs.tactile, tfs)
    return np.zeros((0, 3))


def hand_scene_items(hand: HandModel, link_tfs: Mapping[str, torch.Tensor]
                     ) -> tuple[SceneItem, ...]:
    """The posed hand as one render item per link: the link's own mesh (the same trimesh
    object every call, so embree's BVH of it is built once per process) at its camera pose.
    Rendering the merged posed mesh instead builds a BVH of all its faces (40 882 for the
    iCub hand) for every frame: ~190-300 ms a render against ~60-85 ms per link, the same
    mask and depth within 2e-6 m (measured on the 2-core EPYC under load, issue 28's next
    saving; test/inference/test_frames.py)."""
    return tuple(SceneItem(mesh, link_tfs[name].detach().numpy(), "hand")
                 for name, mesh in hand.link_meshes.items())


def pose_frame(hand: HandModel, sensors: HandSensors | None, obs: Observation) -> PosedFrame:
    """Validate ``obs`` and pose its hand (module docstring); raises ``ValueError``."""
    rgb, obj_mask, camera_T_root = _check_images(obs)
    q = hand.joint_vector(dict(obs.joint_positions))  # names, NaN, limits
    with torch.no_grad():
        tips = hand.fingertip_positions(q, camera_T_root).numpy()
        link_tfs = hand.link_transforms(q, camera_T_root)
    hand_mesh = hand.posed_mesh(q, camera_T_root)
    if (hand_mesh.vertices[:, 2] <= 0.01).any() or (tips[:, 2] <= 0.01).any():
        raise ValueError(
            "the hand pose puts the hand at or behind the camera (z ≤ 1 cm): check "
            "camera_T_root / the mount and calibration"
        )
    items = hand_scene_items(hand, link_tfs)
    hand_mask, rendered = obs.hand_mask, None
    if hand_mask is None:
        out = render(obs.intrinsics, list(items))
        hand_mask, rendered = out.hand_mask, (out.hand_mask, out.depth)
    hand_mask = np.asarray(hand_mask).astype(bool)
    if hand_mask.shape != obj_mask.shape:
        raise ValueError(
            f"hand mask is {hand_mask.shape[::-1]}, image is {obj_mask.shape[::-1]}"
        )
    contacts = observation_contacts(obs, hand, sensors, link_tfs)
    posed = PosedFrame(obs, rgb, obj_mask, hand_mask, camera_T_root, q, tips,
                       np.asarray(hand_mesh.vertices), contacts, hand_mesh, items)
    if rendered is not None:  # the render that made the mask is the one hand_render keeps
        object.__setattr__(posed, "_hand_render", rendered)
    return posed


def frame_report(obs: Observation, fused: bool, reason: str | None = None,
                 angle_deg: float | None = None) -> dict:
    """One entry of ``Reconstruction.frames`` (JSON-ready)."""
    return {
        "stamp_ns": int(obs.stamp_ns),
        "fused": bool(fused),
        "reason": reason,
        "angle_deg": None if angle_deg is None else round(float(angle_deg), 1),
    }
