"""Lifted mask evidence: what the image says about every voxel of a grid placement.

The flow model sees the image as 2D tokens and would have to learn where each pixel's ray
runs through the camera-aligned grid. The placement and the intrinsics give that exactly:
project every voxel centre into the image and read the masks there. Four channels on the
same ``(R, R, R)`` lattice (``[z, y, x]``) as the hand SDF and the touch tensor, each 0 or 1:

- ``visible`` — the ray through the voxel hits a visible object pixel (M_o): the object may
  be there (its viewing cone);
- ``hidden`` — the ray hits a hand pixel inside the convex hull of M_o: the object may be
  there, behind the fingers;
- ``free`` — the ray hits a pixel that is neither object nor hand: nothing of the object lies
  anywhere along it (seen free space);
- ``outside`` — the voxel projects outside the image, or lies at or behind the camera: no
  evidence either way.

A voxel whose ray hits the hand outside the hull of M_o has all four at 0 (the hand hides
what is behind it, and nothing suggests the object is there). Pixels are read at the voxel
centre's projection, rounded to the nearest pixel (the same lookup as the geometric
baseline's cone, which is channels ``visible | hidden`` of this volume).

An optional fifth channel, given a depth anchor (the contacts, else the fingertips, camera
frame):

- ``depth_prior`` — the voxel lies within half the object's image width (back-projected at
  the anchor's mean depth) of that depth: the geometric baseline's "as deep as it is wide"
  prior for the unseen back. Nothing else in the conditioning bounds how far a mostly hidden
  object runs behind the hand (the four-channel model's B5 objects ran 3-10 cm too deep);
  as a channel the model learns how far to trust the prior, where the baseline applies it
  as a hard cut. Without an anchor the volume is the four mask channels (models trained
  without it, ``model.lifted_depth_prior: false``).

One function serves the geometric baseline, the data engine and training (from a sample's
stored masks, intrinsics and placement), and the live node and replay (through
``pipeline.Reconstructor``, from the masks, camera_info and the placement it already has).
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from physgen_ros.geometry.camera import Intrinsics
from physgen_ros.geometry.grid import GridPlacement

LIFTED_CHANNELS = ("visible", "hidden", "free", "outside")
DEPTH_PRIOR_CHANNEL = "depth_prior"
# in front of the camera: the same 1 mm as the baseline used
MIN_DEPTH_M = 1e-3


def hull_mask(mask: Any) -> np.ndarray:
    """Filled convex hull of a binary ``(H, W)`` mask (all False for an empty mask)."""
    m = np.asarray(mask).astype(np.uint8)
    pts = cv2.findNonZero(m)
    hull = np.zeros(m.shape, np.uint8)
    if pts is not None:
        cv2.fillConvexPoly(hull, cv2.convexHull(pts), 1)
    return hull.astype(bool)


def voxel_pixels(intrinsics: Intrinsics, placement: GridPlacement) -> tuple[np.ndarray, ...]:
    """Nearest pixel of every voxel centre.

    Returns
    -------
    rows, cols : (R³,) int
        Pixel row and column of each voxel (``[z, y, x]`` order, flattened); meaningful only
        where ``inside``.
    inside : (R³,) bool
        The voxel is in front of the camera and projects into the image.
    """
    return point_pixels(intrinsics, placement.metric_points().reshape(-1, 3))


def point_pixels(intrinsics: Intrinsics, points: Any) -> tuple[np.ndarray, ...]:
    """:func:`voxel_pixels` for any ``(N, 3)`` camera-frame points [m] (the voxel centres of
    another view's grid seen from this camera, ``geometry.fused``)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    in_front = pts[:, 2] > MIN_DEPTH_M
    uv = np.zeros((len(pts), 2))
    uv[in_front] = intrinsics.project(pts[in_front])
    cols, rows = np.round(uv[:, 0]).astype(np.int64), np.round(uv[:, 1]).astype(np.int64)
    inside = (
        in_front
        & (cols >= 0)
        & (cols < intrinsics.width)
        & (rows >= 0)
        & (rows < intrinsics.height)
    )
    return np.where(inside, rows, 0), np.where(inside, cols, 0), inside


PIXEL_FREE, PIXEL_VISIBLE, PIXEL_HIDDEN, PIXEL_HAND = 0, 1, 2, 3


def pixel_classes(object_mask: Any, hand_mask: Any | None, intrinsics: Intrinsics) -> np.ndarray:
    """``(H, W)`` uint8 class of every pixel: :data:`PIXEL_FREE` (neither object nor hand),
    :data:`PIXEL_VISIBLE` (M_o), :data:`PIXEL_HIDDEN` (hand inside the hull of M_o),
    :data:`PIXEL_HAND` (hand elsewhere). Masks as in :func:`lifted_evidence`."""
    mo = np.asarray(object_mask) > 0
    shape = (intrinsics.height, intrinsics.width)
    if mo.shape != shape:
        raise ValueError(f"object mask is {mo.shape[::-1]}, the intrinsics say {shape[::-1]}")
    mh = np.zeros_like(mo) if hand_mask is None else np.asarray(hand_mask) > 0
    if mh.shape != shape:
        raise ValueError(f"hand mask is {mh.shape[::-1]}, the intrinsics say {shape[::-1]}")
    mh &= ~mo
    classes = np.full(shape, PIXEL_FREE, np.uint8)
    classes[mh] = PIXEL_HAND
    classes[mh & hull_mask(mo)] = PIXEL_HIDDEN
    classes[mo] = PIXEL_VISIBLE
    return classes


def lift_pixel_classes(
    classes: np.ndarray, intrinsics: Intrinsics, placement: GridPlacement
) -> np.ndarray:
    """:func:`pixel_classes` read at every voxel centre: the ``(4, R, R, R)`` lifted volume."""
    rows, cols, inside = voxel_pixels(intrinsics, placement)
    cls = np.where(inside, classes[rows, cols], 255)
    res = placement.resolution
    out = np.stack([cls == PIXEL_VISIBLE, cls == PIXEL_HIDDEN, cls == PIXEL_FREE, ~inside])
    return out.astype(np.float32).reshape(len(LIFTED_CHANNELS), res, res, res)


def depth_anchor(contact_points: Any, fingertips: Any | None = None) -> np.ndarray:
    """``(N, 3)`` camera-frame points [m] that fix the held object's depth: the contacts, or
    the fingertips when there are none (no touch). Raises ValueError when neither is given or
    their mean lies at or behind the camera."""
    pts = np.asarray(contact_points if contact_points is not None else [], np.float64)
    pts = pts.reshape(-1, 3)
    if not len(pts) and fingertips is not None:
        pts = np.asarray(fingertips, np.float64).reshape(-1, 3)
    if not len(pts):
        raise ValueError("the depth prior needs contacts or fingertips, got neither")
    if not np.all(np.isfinite(pts)):
        raise ValueError("the depth anchor has non-finite points")
    if pts[:, 2].mean() <= MIN_DEPTH_M:
        raise ValueError("contacts/fingertips are behind the camera")
    return pts


def depth_prior_band(
    classes: np.ndarray,
    intrinsics: Intrinsics,
    placement: GridPlacement,
    anchor: Any,
    depth_ratio: float = 1.0,
) -> np.ndarray:
    """``(R, R, R)`` bool: voxels within ``0.5 · depth_ratio · width`` of the anchor's mean
    depth z_c, where width is the larger side of the object region's pixel bounding box
    (``visible`` and ``hidden`` pixels of :func:`pixel_classes`) back-projected at z_c.

    The geometric baseline's depth prior (``eval.baseline``) and the ``depth_prior`` channel
    of :func:`lifted_evidence`. ``anchor``: :func:`depth_anchor`'s points.
    """
    z_c, half_depth = depth_prior_extent(classes, intrinsics, anchor, depth_ratio)
    z = placement.metric_points()[..., 2]
    return np.abs(z - z_c) <= half_depth


def depth_prior_extent(
    classes: np.ndarray, intrinsics: Intrinsics, anchor: Any, depth_ratio: float = 1.0
) -> tuple[float, float]:
    """``(z_c, half_depth)`` [m] of :func:`depth_prior_band`: the anchor's mean depth and
    half the band's depth along this camera's z."""
    pts_anchor = depth_anchor(anchor)
    z_c = float(pts_anchor[:, 2].mean())
    rows, cols = np.nonzero((classes == PIXEL_VISIBLE) | (classes == PIXEL_HIDDEN))
    if not len(rows):
        raise ValueError("the object mask is empty: no width for the depth prior")
    width_px = max(cols.max() - cols.min() + 1, rows.max() - rows.min() + 1)
    width_m = width_px / intrinsics.fx * z_c
    return z_c, 0.5 * depth_ratio * width_m


def lifted_evidence(
    object_mask: Any,
    hand_mask: Any | None,
    intrinsics: Intrinsics,
    placement: GridPlacement,
    anchor: Any | None = None,
) -> np.ndarray:
    """The lifted mask evidence of one view (module docstring).

    Parameters
    ----------
    object_mask : (H, W) array_like
        Visible object pixels M_o (non-zero = object).
    hand_mask : (H, W) array_like or None
        Hand / occluder pixels M_h; pixels also in M_o count as object. None: no hand (a
        clean render).
    intrinsics : Intrinsics
        Of the (rectified) image the masks belong to.
    placement : GridPlacement
        The grid, in the camera frame [m].
    anchor : (N, 3) array_like or None
        :func:`depth_anchor`'s points (contacts, else fingertips; camera frame [m]): adds the
        ``depth_prior`` channel. None: the four mask channels only.

    Returns
    -------
    (4, R, R, R) or (5, R, R, R) float32
        Channels :data:`LIFTED_CHANNELS` (then :data:`DEPTH_PRIOR_CHANNEL`), values in
        {0, 1}, ``[z, y, x]``.
    """
    classes = pixel_classes(object_mask, hand_mask, intrinsics)
    lifted = lift_pixel_classes(classes, intrinsics, placement)
    if anchor is None:
        return lifted
    band = depth_prior_band(classes, intrinsics, placement, anchor)
    return np.concatenate([lifted, band[None].astype(np.float32)])
