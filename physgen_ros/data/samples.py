"""Training/test samples: grasp scenes (finetuning) and isolated objects (pretraining).

One sample is one camera view. Arrays (names are the storage keys):

- ``object_sdf`` (R, R, R) float16 — object SDF on the sample's grid (normalised units,
  negative inside, [z, y, x]);
- ``hand_sdf`` (R, R, R) float16 — posed hand SDF on the same grid (grasp samples only);
- ``contact_points`` (K, 3) float32 — contacts in the camera frame [m] (grasp samples; the
  touch tensor [C, D] is rebuilt from them with ``touch.contacts.touch_tensor`` and the
  placement, the same function the live path uses);
- ``cond_image`` (W, W, 3) uint8, ``cond_object_mask`` / ``cond_hand_mask`` (W, W) uint8 {0, 1}
  — the pose-consistent conditioning canvas (``conditioning.build_conditioning``); I_o is
  ``cond_image · cond_object_mask``;
- ``rgb`` (H, W, 3) uint8, ``object_mask`` / ``hand_mask`` (H, W) uint8 — the raw render, for
  bags and for running the live path on a sample.

Metadata (JSON): kind, object (family, instance id, seed), grasp and view indices, the
placement (with R_g), intrinsics, ``camera_T_object`` (the ground-truth object pose),
``camera_T_root``, joint angles, contact taxels, occlusion ratio.

Grasp scenes follow the paper's canonicalisation (``geometry.placement.canonical_placement``);
pretraining samples the in-grid similarity of eq. (sdf_aug): the object, normalised to fit Ω,
is rotated by the view (R_g), scaled by s_aug ~ U(0.5, 1) and shifted in-plane — built as a
metric placement so one SDF routine (``posed_sdf.posed_mesh_sdf``) serves both kinds.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import asdict, dataclass

import numpy as np
import torch

from physgen_ros.data.catalog import mesh_object_meta
from physgen_ros.data.grasps import Grasp
from physgen_ros.data.shapes import ObjectInstance
from physgen_ros.geometry.camera import Intrinsics
from physgen_ros.geometry.grid import GridPlacement
from physgen_ros.geometry.placement import canonical_placement, sample_similarity, usable_limit
from physgen_ros.geometry.posed_sdf import ObjectVolume, posed_mesh_sdf
from physgen_ros.geometry.render import SceneItem, look_at, render
from physgen_ros.hand.model import HandModel
from physgen_ros.inference.conditioning import build_conditioning, footprint_box_px
from physgen_ros.touch.contacts import link_points_to_camera
from physgen_ros.touch.sensor_file import HandSensors


@dataclass(frozen=True)
class SampleConfig:
    """Rendering and grid settings shared by every sample of a dataset."""

    resolution: int = 64
    padding_voxels: float = 2.0
    canvas: int = 128
    image_width: int = 320
    image_height: int = 240
    fov_x_deg: float = 60.0
    distance_range: tuple[float, float] = (0.25, 0.6)
    min_visible_pixels: int = 30
    max_view_tries: int = 20
    volume_resolution: int = 96  # the object's canonical SDF volume (posed_sdf), grasps
    pretrain_volume_resolution: int = 64  # … and for isolated objects (a smaller scene)

    def intrinsics(self) -> Intrinsics:
        return Intrinsics.from_fov(self.image_width, self.image_height, self.fov_x_deg)

    def to_dict(self) -> dict:
        return asdict(self)


def _in_view(intr: Intrinsics, points: np.ndarray) -> bool:
    """All points in front of the camera and inside the image."""
    if (points[:, 2] <= 0.05).any():
        return False
    uv = intr.project(points)
    return bool(
        (uv[:, 0] >= 0).all()
        and (uv[:, 0] <= intr.width - 1).all()
        and (uv[:, 1] >= 0).all()
        and (uv[:, 1] <= intr.height - 1).all()
    )


def _degenerate(box: tuple[float, float, float, float]) -> bool:
    """A footprint under a canvas pixel on a side: a flat object (a utensil) seen edge-on,
    which no canvas can show. Such a view is redrawn: one stopped a 2400-object pretraining
    set at its 597th object."""
    return box[2] - box[0] < 1.0 or box[3] - box[1] < 1.0


def _transform(pose: np.ndarray, pts: np.ndarray) -> np.ndarray:
    return pts @ pose[:3, :3].T + pose[:3, 3]


def _image_arrays(rendered, cond) -> dict[str, np.ndarray]:
    return {
        "cond_image": np.round(cond.image * 255).astype(np.uint8),
        "cond_object_mask": cond.object_mask.astype(np.uint8),
        "cond_hand_mask": cond.hand_mask.astype(np.uint8),
        "rgb": rendered.rgb,
        "object_mask": rendered.object_mask.astype(np.uint8),
        "hand_mask": rendered.hand_mask.astype(np.uint8),
    }


def _object_meta(obj: ObjectInstance) -> dict:
    """Enough to rebuild the object (``catalog.rebuild_object``): procedural ids carry the
    seed; mesh-folder objects record their file, its sha256 and the centring offset."""
    if obj.family == "mesh_folder":
        return mesh_object_meta(obj)
    return {"family": obj.family, "instance_id": obj.instance_id}


def sample_view(
    rng: np.random.Generator,
    target: np.ndarray,
    distance_range: tuple[float, float] = (0.25, 0.6),
    up: np.ndarray = (0.0, 0.0, 1.0),
) -> np.ndarray:
    """A random camera pose T_world_camera looking at ``target`` from a uniform direction.

    The distance [m] is uniform in ``distance_range`` (egocentric: a held object 25–60 cm from
    the head camera). Directions within ~8° of ±up are redrawn (look-at is ill-posed there).
    """
    lo, hi = distance_range
    if not 0.0 < lo <= hi:
        raise ValueError(f"distance_range must satisfy 0 < low ≤ high, got {distance_range}")
    up = np.asarray(up, dtype=np.float64)
    up = up / np.linalg.norm(up)
    while True:
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        if abs(d @ up) < 0.99:
            break
    return look_at(np.asarray(target, dtype=np.float64) + rng.uniform(lo, hi) * d, target, up)


def grasp_samples(
    obj: ObjectInstance,
    volume: ObjectVolume,
    grasp: Grasp,
    grasp_index: int,
    hand: HandModel,
    sensors: HandSensors,
    views: int,
    rng: np.random.Generator,
    cfg: SampleConfig,
) -> Iterator[tuple[dict[str, np.ndarray], dict]]:
    """``views`` samples of one grasp seen from random egocentric viewpoints."""
    intr = cfg.intrinsics()
    hand_mesh = hand.posed_mesh(grasp.joints, grasp.object_T_root)  # object frame
    obj_pts, hand_pts = obj.mesh.vertices, hand_mesh.vertices
    sids = grasp.contact_taxels[:, 0]
    pos, _ = sensors.geometry(sids, grasp.contact_taxels[:, 1])
    by_link: dict[str, np.ndarray] = {}
    for sid in np.unique(sids):
        by_link[sensors.sensor(int(sid)).link] = pos[sids == sid]
    # the same FK as the live path: link frames → object frame, posed per view below
    with torch.no_grad():
        object_T_link = hand.link_transforms(grasp.joints, grasp.object_T_root)
        contacts_obj = link_points_to_camera(by_link, object_T_link)
        tips_obj = hand.fingertip_positions(grasp.joints, grasp.object_T_root).numpy()
    target = 0.5 * (np.vstack([obj_pts, hand_pts]).min(0) + np.vstack([obj_pts, hand_pts]).max(0))
    made = 0
    for _ in range(views * cfg.max_view_tries):
        if made == views:
            break
        camera_T_object = np.linalg.inv(sample_view(rng, target, cfg.distance_range))
        scene = np.vstack(
            [_transform(camera_T_object, obj_pts), _transform(camera_T_object, hand_pts)]
        )
        if not _in_view(intr, scene):
            continue
        items = [
            SceneItem(obj.mesh, camera_T_object, "object", obj.appearance),
            SceneItem(hand_mesh, camera_T_object, "hand"),
        ]
        rendered = render(intr, items)
        if rendered.object_mask.sum() < cfg.min_visible_pixels:
            continue
        placement = canonical_placement(
            scene,
            _transform(camera_T_object, tips_obj),
            cfg.resolution,
            cfg.padding_voxels,
            rotation=camera_T_object[:3, :3],
        )
        camera_T_root = camera_T_object @ grasp.object_T_root
        box = footprint_box_px(placement.metric_to_normalized(scene), cfg.canvas)
        if _degenerate(box):
            continue
        cond = build_conditioning(
            rendered.rgb, rendered.object_mask, rendered.hand_mask, box, cfg.canvas
        )
        arrays = {
            "object_sdf": posed_mesh_sdf(volume, camera_T_object, placement).astype(np.float16),
            "hand_sdf": hand.posed_sdf_numpy(grasp.joints, placement, camera_T_root).astype(
                np.float16
            ),
            "contact_points": _transform(camera_T_object, contacts_obj).astype(np.float32),
            **_image_arrays(rendered, cond),
        }
        meta = {
            "kind": "grasp",
            "object": _object_meta(obj),
            "grasp_index": grasp_index,
            "view_index": made,
            "placement": placement.to_dict(),
            "intrinsics": asdict(intr),
            "camera_T_object": camera_T_object.tolist(),
            "camera_T_root": camera_T_root.tolist(),
            "joints": grasp.joints,
            "contact_taxels": grasp.contact_taxels.tolist(),
            "occlusion_ratio": float(rendered.occlusion_ratio),
            "hand": hand.name,
        }
        made += 1
        yield arrays, meta
    if made < views:
        raise ValueError(
            f"{obj.instance_id} grasp {grasp_index}: only {made} of {views} views found with the "
            f"scene in the image after {views * cfg.max_view_tries} tries; widen distance_range"
        )


def pretrain_samples(
    obj: ObjectInstance,
    volume: ObjectVolume,
    views: int,
    rng: np.random.Generator,
    cfg: SampleConfig,
) -> Iterator[tuple[dict[str, np.ndarray], dict]]:
    """``views`` clean renders of an isolated object with the in-grid similarity augmentation."""
    intr = cfg.intrinsics()
    pts = obj.mesh.vertices
    centre = 0.5 * (pts.min(0) + pts.max(0))
    # canonical normalisation: the object fits Ω with the padding in every orientation
    length = float(np.linalg.norm(pts - centre, axis=1).max()) / usable_limit(
        cfg.resolution, cfg.padding_voxels
    )
    made = 0
    for _ in range(views * cfg.max_view_tries):
        if made == views:
            break
        camera_T_object = np.linalg.inv(sample_view(rng, centre, cfg.distance_range))
        cam_pts = _transform(camera_T_object, pts)
        if not _in_view(intr, cam_pts):
            continue
        rendered = render(intr, [SceneItem(obj.mesh, camera_T_object, "object", obj.appearance)])
        if rendered.object_mask.sum() < cfg.min_visible_pixels:
            continue
        rot = camera_T_object[:3, :3]
        scale, t = sample_similarity(
            rng, (pts - centre) / length, rot, cfg.resolution, cfg.padding_voxels
        )
        # x = s R_g p + t with p = (v − c)/L, and camera point P = R_g v + t_co give
        # half-extent L / s and centre R_g c + t_co − (L / s) t.
        half = length / scale
        placement = GridPlacement(
            center=_transform(camera_T_object, centre[None])[0] - half * t,
            half_extent=half,
            rotation=rot,
            resolution=cfg.resolution,
        )
        box = footprint_box_px(placement.metric_to_normalized(cam_pts), cfg.canvas)
        if _degenerate(box):
            continue
        cond = build_conditioning(rendered.rgb, rendered.object_mask, None, box, cfg.canvas)
        arrays = {
            "object_sdf": posed_mesh_sdf(volume, camera_T_object, placement).astype(np.float16),
            **_image_arrays(rendered, cond),
        }
        meta = {
            "kind": "pretrain",
            "object": _object_meta(obj),
            "view_index": made,
            "placement": placement.to_dict(),
            "intrinsics": asdict(intr),
            "camera_T_object": camera_T_object.tolist(),
            "similarity": {"scale": scale, "translation": t.tolist()},
            "occlusion_ratio": 0.0,
        }
        made += 1
        yield arrays, meta
    if made < views:
        raise ValueError(f"{obj.instance_id}: only {made} of {views} views had the object in view")


def sample_observation(arrays: dict, meta: dict):
    """A grasp sample as the live path's :class:`~physgen_ros.inference.pipeline.Observation` (raw
    render, both masks, joints, ``camera_T_root``, the contacts) — what the robot would deliver."""
    from physgen_ros.inference.pipeline import Observation

    if meta.get("kind") != "grasp":
        raise ValueError(
            f"only grasp samples have a hand to reconstruct with, got {meta.get('kind')!r}"
        )
    intr = dict(meta["intrinsics"])
    intr["distortion"] = tuple(intr["distortion"])
    return Observation(
        rgb=arrays["rgb"],
        object_mask=arrays["object_mask"] > 0,
        hand_mask=arrays["hand_mask"] > 0,
        intrinsics=Intrinsics(**intr),
        joint_positions=meta["joints"],
        camera_T_root=np.asarray(meta["camera_T_root"]),
        contact_points=arrays["contact_points"].astype(np.float64),
        frame_id="camera_color_optical_frame",
    )
