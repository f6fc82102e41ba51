"""A geometric baseline from the same inputs as the model, without learning (issue 8's peer).

From one view there is no depth for the object, only masks, the posed hand and the contacts:

1. **Viewing cone.** A voxel may be object if it projects into the visible object mask M_o, or
   into the hand mask M_h inside the convex hull of M_o (the part the fingers hide).
2. **Depth prior.** The object is held: it sits around the contacts (their mean depth; the
   fingertips' without touch) and is as deep as it is wide in the image (``depth_ratio``
   times its back-projected width) — the common prior for unseen sides.
3. **Physics.** The hand's volume is removed (S_h < 0), and the contact voxels are kept, so
   the surface passes through the touched points.
4. The occupancy becomes an SDF by Euclidean distance transforms (normalised grid units,
   negative inside) on the sample's grid placement.

Given other frames of the same grasp it is a **multi-view carve** (a visual hull): step 1
keeps the voxels that no frame saw through (``geometry.fused``: the fused ``visible |
hidden``) and that lie behind the fingers each frame sees (``in_front_of_hand``: the posed
hand's depth), and step 2 the voxels inside the depth band of ``depth_prior`` frames —
``"reference"`` (the one-view prior, the default) or ``"every"`` (each frame's own band, the
anchor carried into it). With one frame both are today's baseline.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from physgen_ros.geometry.camera import Intrinsics
from physgen_ros.geometry.fused import (
    FrameEvidence,
    fused_depth_band,
    fused_lifted_evidence,
    in_front_of_hand,
    occupancy_to_sdf,
)
from physgen_ros.geometry.grid import GridPlacement
from physgen_ros.geometry.lifted import LIFTED_CHANNELS, depth_anchor

DEPTH_PRIORS = ("reference", "every")
__all__ = ["DEPTH_PRIORS", "geometric_baseline", "occupancy_to_sdf"]


def geometric_baseline(
    object_mask: Any,
    hand_mask: Any,
    intrinsics: Intrinsics,
    placement: GridPlacement,
    hand_sdf: Any,
    contact_points: Any,
    fingertips: Any,
    depth_ratio: float = 1.0,
    frames: Sequence[FrameEvidence] = (),
    depth_prior: str = "reference",
    hand_depth: Any | None = None,
) -> np.ndarray:
    """The baseline's object SDF on ``placement`` ((R, R, R), [z, y, x], normalised units).

    Parameters
    ----------
    object_mask, hand_mask : (H, W) bool
        Visible object M_o and hand M_h.
    intrinsics : Intrinsics
    placement : GridPlacement
    hand_sdf : (R, R, R)
        Posed hand SDF on the placement.
    contact_points : (K, 3)
        Camera-frame contacts [m] (may be empty).
    fingertips : (F, 3)
        Camera-frame fingertips [m] (the depth anchor without contacts).
    depth_ratio : float
        Object depth as a multiple of its image width at the anchor depth.
    frames : sequence of FrameEvidence
        Other frames of the grasp, with their ``ref_T_frame`` (the multi-view carve).
    depth_prior : {"reference", "every"}
        Whose depth band cuts the carve (module docstring).
    hand_depth : (H, W) or None
        The posed hand's depth image of this view (with ``frames``: the space between each
        camera and the fingers it sees is carved too, as the model's fused shape is).
    """
    if depth_prior not in DEPTH_PRIORS:
        raise ValueError(f"depth_prior must be one of {DEPTH_PRIORS}, got {depth_prior!r}")
    mo = np.asarray(object_mask, dtype=bool)
    mh = np.asarray(hand_mask, dtype=bool)
    if mo.shape != (intrinsics.height, intrinsics.width) or mh.shape != mo.shape:
        raise ValueError("masks must match the image size of the intrinsics")
    if not mo.any():
        raise ValueError("the object mask is empty")
    hs = np.asarray(hand_sdf, dtype=np.float32)
    res = placement.resolution
    if hs.shape != (res, res, res):
        raise ValueError(f"hand SDF must be {(res,) * 3}, got {hs.shape}")
    contacts = np.asarray(contact_points, dtype=np.float64).reshape(-1, 3)
    anchor = depth_anchor(contacts, fingertips)

    # 1. viewing cone of M_o, extended into the hand-hidden part of its hull (the lifted
    #    evidence the model is conditioned on), intersected over the frames
    views = [FrameEvidence(mo, mh, intrinsics, hand_depth=hand_depth), *frames]
    lifted = fused_lifted_evidence(views, placement).reshape(len(LIFTED_CHANNELS), -1)
    candidate = lifted[0] + lifted[1] > 0
    if frames:
        candidate &= ~in_front_of_hand(views, placement).ravel()

    # 2. depth prior: as deep as the silhouette is wide, around the anchor depth (the lifted
    #    evidence's depth_prior channel)
    band_views = views if depth_prior == "every" else views[:1]
    candidate &= fused_depth_band(band_views, placement, anchor, depth_ratio).ravel()

    # 3. not inside the hand; the contacts stay on the object
    occ = candidate.reshape(res, res, res) & (hs >= 0)
    if len(contacts):
        idx = np.round(placement.metric_to_index(contacts)).astype(int)
        ok = np.all((idx >= 0) & (idx < res), axis=1)
        occ[idx[ok, 2], idx[ok, 1], idx[ok, 0]] = True
    return occupancy_to_sdf(occ)
