"""Fused evidence of several frames of one grasp, on the reference frame's grid.

While the robot holds an object the grasp does not change: the object is rigid in the hand
root's frame, and every frame sees it from the camera pose ``camera_k_T_root`` it has then.
So frame k's evidence reaches the reference frame (the newest; it places the grid) through
the hand root::

    ref_T_k = camera_ref_T_root · inv(camera_k_T_root)

**Mask evidence.** Every voxel centre of the reference grid is carried into frame k's camera
(``inv(ref_T_k)``) and read in frame k's pixel classes (``lifted.pixel_classes``). The four
channels of :func:`~physgen_ros.geometry.lifted.lifted_evidence` are then combined so that
each stays what it says for one view, and the channels stay mutually exclusive:

- ``free`` — some frame saw through the voxel to the background: nothing of the object is
  there (a visual hull's carve);
- ``visible`` — not free, and some frame sees it in its object silhouette;
- ``hidden`` — neither, and some frame has it behind the fingers inside the silhouette's hull;
- ``outside`` — no frame has the voxel in its image (no evidence at all).

A voxel hidden by the hand outside the hull in one frame and outside another frame's image
has all four at 0, as in one view. With one frame (the reference itself) the result is, bit
for bit, the single-view volume; the ``depth_prior`` channel stays the reference view's band
(the channel the model was trained with; the other views bound the depth where they see).

**Contacts.** Frame k's contacts, mapped through ``ref_T_k``, are the same hand-relative
points whatever the error of ``camera_k_T_root`` (``camera_k_T_root`` cancels: a contact is
FK of frame k's joints from the root), so the union keeps the reference frame's contacts and
adds another frame's only where it touches somewhere new (farther than ``merge_m``).

One function serves the model (``inference.pipeline``), the geometric baseline (a multi-view
carve, ``eval.baseline``), training, the node and replay.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import ndimage

from physgen_ros.geometry.camera import Intrinsics
from physgen_ros.geometry.grid import GridPlacement
from physgen_ros.geometry.lifted import (
    LIFTED_CHANNELS,
    MIN_DEPTH_M,
    PIXEL_FREE,
    PIXEL_HIDDEN,
    PIXEL_VISIBLE,
    depth_anchor,
    depth_prior_band,
    depth_prior_extent,
    lift_pixel_classes,
    pixel_classes,
)
from physgen_ros.geometry.transforms import check_transform

# contacts of two frames closer than this are one contact (a taxel's pitch is ~4.7 mm)
DEFAULT_MERGE_M = 2e-3
_OUTSIDE = 255  # a voxel class: not in this frame's image


@dataclass(frozen=True, eq=False)
class FrameEvidence:
    """One frame's masks, seen from its own camera.

    object_mask, hand_mask : (H, W) bool (hand None: no hand); intrinsics : of the image;
    ref_T_frame : (4, 4) this camera's frame in the reference camera's frame (None: this is
    the reference frame); contact_points : (K, 3) contacts in this camera's frame [m];
    hand_depth : (H, W) depth of the posed hand's surface [m], 0 off the hand (for
    :func:`in_front_of_hand`).
    """

    object_mask: np.ndarray
    hand_mask: np.ndarray | None
    intrinsics: Intrinsics
    ref_T_frame: np.ndarray | None = None
    contact_points: np.ndarray | None = None
    # (H, W) camera z [m] of the posed hand's visible surface, 0 where no hand (the FK render)
    hand_depth: np.ndarray | None = None


def relative_pose(camera_ref_T_root: Any, camera_k_T_root: Any) -> np.ndarray:
    """``ref_T_k`` = camera_ref_T_root · inv(camera_k_T_root): frame k's camera in the
    reference camera's frame, through the hand root (both (4, 4), metres)."""
    ref = check_transform(camera_ref_T_root, "camera_ref_T_root")
    k = check_transform(camera_k_T_root, "camera_k_T_root")
    return ref @ np.linalg.inv(k)


def viewpoint_angle_deg(ref_T_frame: Any, target_ref: Any) -> float:
    """Angle [deg] at ``target_ref`` (reference camera frame, m) between the reference
    camera's and frame k's line of sight: how different a viewpoint frame k gives."""
    t = np.asarray(target_ref, dtype=np.float64).reshape(3)
    pose = check_transform(ref_T_frame, "ref_T_frame")
    a, b = -t, pose[:3, 3] - t  # target → each camera centre (the reference is the origin)
    cos = a @ b / max(np.linalg.norm(a) * np.linalg.norm(b), 1e-12)
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


def frame_pixels(frame: FrameEvidence, placement: GridPlacement) -> tuple[np.ndarray, ...]:
    """Every reference voxel centre seen from ``frame``'s camera: ``(flat pixel index,
    inside the image and in front of the camera, camera z [m])``, each ``(R³,)``. Kept on
    ``frame`` for the last ``placement`` object it was asked for: the fused evidence, the
    hand's free space and the silhouette fill of one reconstruction all read it."""
    cached = frame.__dict__.get("_pixels")
    if cached is not None and cached[0] is placement:
        return cached[1]
    out = _project_grid(frame, placement)
    object.__setattr__(frame, "_pixels", (placement, out))
    return out


def _project_grid(frame: FrameEvidence, placement: GridPlacement) -> tuple[np.ndarray, ...]:
    intr = frame.intrinsics
    frame_T_ref = np.eye(4) if frame.ref_T_frame is None else np.linalg.inv(
        check_transform(frame.ref_T_frame, "ref_T_frame"))
    # the reference grid is an axis-aligned lattice, so its centres seen from this camera are
    # a sum of three per-axis terms: broadcasting instead of an (R³, 3) matrix product
    # (float32: a voxel is ~1e3 pixels' worth of float32 precision)
    res = placement.resolution
    centre = placement.normalized_to_metric(np.zeros(3))
    step = 2.0 * placement.half_extent / res
    k = (np.arange(res) + 0.5) * step - placement.half_extent
    rot = frame_T_ref[:3, :3]
    base = (rot @ centre + frame_T_ref[:3, 3]).astype(np.float32)
    terms = [np.outer(k, rot[:, a]).astype(np.float32) for a in range(3)]  # x, y, z columns
    pts = (base + terms[2][:, None, None] + terms[1][None, :, None]
           + terms[0][None, None, :]).reshape(-1, 3)
    z = pts[:, 2]
    in_front = z > MIN_DEPTH_M
    zs = np.where(in_front, z, 1.0)
    cols = np.rint(intr.fx * pts[:, 0] / zs + intr.cx).astype(np.int64)
    rows = np.rint(intr.fy * pts[:, 1] / zs + intr.cy).astype(np.int64)
    inside = in_front & (cols >= 0) & (cols < intr.width) & (rows >= 0) & (rows < intr.height)
    return np.where(inside, rows * intr.width + cols, 0), inside, z


def _frame_voxel_classes(frame: FrameEvidence, placement: GridPlacement) -> np.ndarray:
    """``(R³,)`` uint8 class of every reference voxel centre in ``frame`` (``_OUTSIDE``: not
    in its image or at/behind its camera)."""
    classes = pixel_classes(frame.object_mask, frame.hand_mask, frame.intrinsics)
    flat, inside, _ = frame_pixels(frame, placement)
    return np.where(inside, classes.ravel()[flat], _OUTSIDE).astype(np.uint8)


def fused_lifted_evidence(
    frames: Sequence[FrameEvidence],
    placement: GridPlacement,
    anchor: Any | None = None,
) -> np.ndarray:
    """The lifted mask evidence of every frame on the reference grid (module docstring).

    Parameters
    ----------
    frames : sequence of FrameEvidence
        The reference frame first (its ``ref_T_frame`` None or the identity), then the others.
    placement : GridPlacement
        The reference frame's grid, in its camera frame [m].
    anchor : (N, 3) array_like or None
        Reference-frame depth anchor (``lifted.depth_anchor``): adds the reference view's
        ``depth_prior`` channel.

    Returns
    -------
    (4, R, R, R) or (5, R, R, R) float32
        As :func:`~physgen_ros.geometry.lifted.lifted_evidence`, ``[z, y, x]``, values {0, 1}.
    """
    if not frames:
        raise ValueError("fused evidence needs at least the reference frame")
    ref = frames[0]
    if ref.ref_T_frame is not None and not np.allclose(ref.ref_T_frame, np.eye(4), atol=1e-9):
        raise ValueError("the first frame is the reference: its ref_T_frame must be None or I")
    ref_classes = pixel_classes(ref.object_mask, ref.hand_mask, ref.intrinsics)
    res = placement.resolution
    if len(frames) == 1:  # exactly the single-view volume
        lifted = lift_pixel_classes(ref_classes, ref.intrinsics, placement)
    else:
        per_frame = np.stack([_frame_voxel_classes(f, placement) for f in frames])
        free = (per_frame == PIXEL_FREE).any(0)
        visible = ~free & (per_frame == PIXEL_VISIBLE).any(0)
        hidden = ~free & ~visible & (per_frame == PIXEL_HIDDEN).any(0)
        outside = (per_frame == _OUTSIDE).all(0)
        lifted = np.stack([visible, hidden, free, outside]).astype(np.float32)
        lifted = lifted.reshape(len(LIFTED_CHANNELS), res, res, res)
    if anchor is None:
        return lifted
    band = depth_prior_band(ref_classes, ref.intrinsics, placement, anchor)
    return np.concatenate([lifted, band[None].astype(np.float32)])


def in_front_of_hand(
    frames: Sequence[FrameEvidence], placement: GridPlacement, margin_voxels: float = 1.0
) -> np.ndarray:
    """``(R, R, R)`` bool: reference voxels that some frame sees, on a pixel its image shows
    as hand (hand mask, not object), nearer its camera than the posed hand's surface there by
    more than ``margin_voxels`` (the posed hand is
    known, so the space between the camera and the visible fingers is free; the lifted
    channels leave a hand pixel's whole ray without evidence). Frames without
    ``hand_depth`` add nothing."""
    out = np.zeros(placement.resolution ** 3, bool)
    margin = margin_voxels * placement.voxel_size
    for f in frames:
        if f.hand_depth is None or f.hand_mask is None:
            continue
        # only where the image shows the hand: behind the object the render's hand is hidden
        seen = (np.asarray(f.hand_mask) > 0) & ~(np.asarray(f.object_mask) > 0)
        depth = np.where(seen, np.asarray(f.hand_depth, dtype=np.float32), 0.0).ravel()
        flat, inside, z = frame_pixels(f, placement)
        d = np.where(inside, depth[flat], 0.0)
        out |= (d > 0) & (z < d - margin)
    return out.reshape((placement.resolution,) * 3)


def fused_depth_band(
    frames: Sequence[FrameEvidence],
    placement: GridPlacement,
    anchor: Any,
    depth_ratio: float = 1.0,
) -> np.ndarray:
    """``(R, R, R)`` bool: the voxels inside every frame's depth-prior band
    (``lifted.depth_prior_band`` in that frame's camera, around the reference anchor carried
    there: the anchor is hand-relative like the contacts). One frame: its band."""
    pts_ref = depth_anchor(anchor)
    pts = placement.metric_points().reshape(-1, 3)
    band = np.ones(len(pts), bool)
    for f in frames:
        classes = pixel_classes(f.object_mask, f.hand_mask, f.intrinsics)
        pts_f, anchor_f = pts, pts_ref
        if f.ref_T_frame is not None:
            frame_T_ref = np.linalg.inv(check_transform(f.ref_T_frame, "ref_T_frame"))
            pts_f = pts @ frame_T_ref[:3, :3].T + frame_T_ref[:3, 3]
            anchor_f = pts_ref @ frame_T_ref[:3, :3].T + frame_T_ref[:3, 3]
        z_c, half_depth = depth_prior_extent(classes, f.intrinsics, anchor_f, depth_ratio)
        band &= np.abs(pts_f[:, 2] - z_c) <= half_depth
    return band.reshape((placement.resolution,) * 3)


def fused_contacts(frames: Sequence[FrameEvidence], merge_m: float = DEFAULT_MERGE_M) -> np.ndarray:
    """``(M, 3)`` every frame's contacts in the reference camera's frame [m]: the reference
    frame's as they are, then each later frame's that lie farther than ``merge_m`` from every
    point kept so far (the same contact seen again adds nothing; module docstring)."""
    kept = np.zeros((0, 3))
    for f in frames:
        if f.contact_points is None:
            continue
        pts = np.asarray(f.contact_points, dtype=np.float64).reshape(-1, 3)
        if not np.isfinite(pts).all():
            raise ValueError("contact points contain NaN or infinite values")
        if f.ref_T_frame is not None:
            pose = check_transform(f.ref_T_frame, "ref_T_frame")
            pts = pts @ pose[:3, :3].T + pose[:3, 3]
        if len(kept):
            d = np.linalg.norm(pts[:, None] - kept[None], axis=-1).min(axis=1)
            pts = pts[d > merge_m]
        kept = np.concatenate([kept, pts])
    return kept


def occupancy_to_sdf(occupied: np.ndarray, voxel: float | None = None) -> np.ndarray:
    """SDF (normalised units, negative inside) of a boolean ``(R, R, R)`` occupancy grid
    (``voxel``: the voxel edge in those units, 2 / R by default; give it for a sub-box)."""
    occ = np.asarray(occupied, dtype=bool)
    voxel = 2.0 / occ.shape[0] if voxel is None else float(voxel)
    if not occ.any():
        return np.full(occ.shape, 2.0 * np.sqrt(3.0), np.float32)
    outside = ndimage.distance_transform_edt(~occ)
    inside = ndimage.distance_transform_edt(occ)
    # half a voxel puts the zero level between occupied and free voxel centres
    return (np.where(occ, 0.5 - inside, outside - 0.5) * voxel).astype(np.float32)


def carve_free_space(sdf: Any, free: Any, margin_voxels: float = 1.0) -> np.ndarray:
    """``sdf`` (R³, normalised units, negative inside) intersected with the voxels no frame
    saw through (the visual hull of the fused ``free`` channel), the hull grown by
    ``margin_voxels`` so that a mask edge or a millimetre of pose error does not shave the
    surface: max(S, S_hull − margin)."""
    s = np.asarray(sdf, dtype=np.float32)
    f = np.asarray(free).astype(bool)
    if s.shape != f.shape:
        raise ValueError(f"sdf {s.shape} and free {f.shape} differ")
    if margin_voxels < 0:
        raise ValueError(f"margin_voxels must be ≥ 0, got {margin_voxels}")
    # the hull's SDF matters only where the shape is (its sign and the values near its
    # surface): computed in the shape's box grown by a few voxels, two 64³ distance
    # transforms becoming two of the box; elsewhere the shape is outside already
    pad = int(np.ceil(margin_voxels)) + 3
    inside = np.argwhere(s < 0)
    if not len(inside):
        return s.copy()
    lo = np.maximum(inside.min(axis=0) - pad, 0)
    hi = np.minimum(inside.max(axis=0) + pad + 1, s.shape)
    box = tuple(slice(a, b) for a, b in zip(lo, hi, strict=True))
    out = s.copy()
    hull = occupancy_to_sdf(~f[box], voxel=2.0 / s.shape[0]) - margin_voxels * 2.0 / s.shape[0]
    out[box] = np.maximum(s[box], hull)
    return out.astype(np.float32)
