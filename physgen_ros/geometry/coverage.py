"""Silhouette coverage of a shape in the fused views, and growing a shape to cover them.

A voxel hull only removes: the carve (``fused.carve_free_space``) cuts a sample to what no
view saw through, but where the sample falls short of a view's silhouette nothing brings it
back. Every object pixel of a frame says that the object lies somewhere on that pixel's ray
(in front of the hand: the mask is the *visible* object), so a shape whose projection leaves
an object pixel uncovered is missing a piece on that ray.

Coverage is measured on blocks of pixels about one and a half projected voxels wide: voxel
centres projected into the image leave gaps between them at the full resolution, so
"covered" means that some occupied voxel centre falls in the block, and an "object block"
is one at least half of whose pixels are object.

:func:`fill_uncovered` adds the hull's voxels (what no view saw through) that lie on the
uncovered rays of at least ``min_views`` frames: two frames' rays cross where the missing
piece is, so two votes triangulate it, and the hull keeps every addition consistent with
every view's background. Growing the shape from its surface outward instead (a voxel layer
at a time, only next to the shape) was tried first and added little: a missing piece is
often not next to what the model made (48 grasp_val views: +0.009 Voxel-IoU after 8 layers,
against +0.080 for two votes; ``scripts/coverage_study.py``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy import ndimage

from physgen_ros.geometry.fused import FrameEvidence, frame_pixels, occupancy_to_sdf
from physgen_ros.geometry.grid import GridPlacement

BLOCK_VOXELS = 1.5  # a block's side in projected voxel widths
# an added piece that does not touch the shape is kept only from this many voxels on: two
# views' uncovered rays also cross in small specks away from the object (a mask edge, a
# pose error). On 48 grasp_val views with 3 frames dropping them left Voxel-IoU as it was
# (0.3648 → 0.3649) and cut the pieces a reconstruction falls into from 4.4 to 2.4 on average
# (8 voxels: 2.9; 16: 2.7)
MIN_PIECE_VOXELS = 32
_NEIGHBOURS = np.ones((3, 3, 3), bool)  # 26-connectivity


def _frame_blocks(frame: FrameEvidence, placement: GridPlacement):
    """(block id of every voxel (R³,), in this image (R³,), object block (n,) bool)."""
    flat, inside, z = frame_pixels(frame, placement)
    intr = frame.intrinsics
    if not inside.any():
        return np.zeros_like(flat), inside, np.zeros(1, bool)
    footprint = intr.fx * placement.voxel_size / float(np.median(z[inside]))
    b = max(1, int(np.ceil(BLOCK_VOXELS * footprint)))
    nbh, nbw = -(-intr.height // b), -(-intr.width // b)
    mask = np.zeros((nbh * b, nbw * b), np.float32)
    mask[: intr.height, : intr.width] = np.asarray(frame.object_mask) > 0
    share = mask.reshape(nbh, b, nbw, b).mean(axis=(1, 3)).ravel()
    rows, cols = flat // intr.width, flat % intr.width
    return (rows // b) * nbw + cols // b, inside, share >= 0.5


def _uncovered(occ: np.ndarray, blocks) -> np.ndarray:
    """(n,) object blocks of one frame that no occupied voxel centre falls in."""
    bid, inside, obj = blocks
    covered = np.zeros(len(obj), bool)
    covered[bid[occ & inside]] = True
    return obj & ~covered


def silhouette_coverage(
    occupied: np.ndarray, frames: Sequence[FrameEvidence], placement: GridPlacement
) -> list[float]:
    """Per frame, the share of its object blocks the shape ``occupied`` ((R, R, R) bool, on
    the reference grid) covers (1.0 for a frame without object blocks)."""
    occ = np.asarray(occupied, bool).ravel()
    out = []
    for f in frames:
        blocks = _frame_blocks(f, placement)
        n = int(blocks[2].sum())
        out.append(1.0 if n == 0 else 1.0 - float(_uncovered(occ, blocks).sum()) / n)
    return out


def uncovered_rays(
    occupied: np.ndarray, frames: Sequence[FrameEvidence], placement: GridPlacement
) -> np.ndarray:
    """``(F, R, R, R)`` bool: per frame, the reference voxels on its object blocks that the
    shape ``occupied`` leaves uncovered (the rays on which a piece is missing)."""
    occ = np.asarray(occupied, bool)
    out = np.zeros((len(frames), occ.size), bool)
    for k, f in enumerate(frames):
        blocks = _frame_blocks(f, placement)
        out[k] = blocks[1] & _uncovered(occ.ravel(), blocks)[blocks[0]]
    return out.reshape((len(frames), *occ.shape))


def fill_uncovered(
    occupied: np.ndarray,
    frames: Sequence[FrameEvidence],
    placement: GridPlacement,
    hull: np.ndarray,
    min_views: int = 2,
) -> np.ndarray:
    """``occupied`` ((R, R, R) bool) with the hull voxels on the uncovered rays of at least
    ``min_views`` frames added (module docstring)."""
    occ = np.asarray(occupied, bool)
    hull = np.asarray(hull, bool)
    if occ.shape != hull.shape:
        raise ValueError(f"occupancy {occ.shape} and hull {hull.shape} differ")
    if min_views < 1:
        raise ValueError(f"min_views must be ≥ 1, got {min_views}")
    votes = uncovered_rays(occ, frames, placement).sum(axis=0)
    return occ | drop_specks(hull & (votes >= min_views) & ~occ, occ)


def drop_specks(added: np.ndarray, occupied: np.ndarray,
                min_voxels: int = MIN_PIECE_VOXELS) -> np.ndarray:
    """``added`` ((R, R, R) bool) without its 26-connected pieces that neither touch
    ``occupied`` nor reach ``min_voxels`` voxels."""
    labels, n = ndimage.label(added, _NEIGHBOURS)
    if n == 0:
        return added.copy()
    sizes = np.bincount(labels.ravel(), minlength=n + 1)
    near = ndimage.binary_dilation(occupied, _NEIGHBOURS)
    touching = np.zeros(n + 1, bool)
    touching[np.unique(labels[near & added])] = True
    keep = touching | (sizes >= min_voxels)
    keep[0] = False
    return keep[labels]


def fill_silhouettes(
    sdf: np.ndarray,
    frames: Sequence[FrameEvidence],
    placement: GridPlacement,
    hull: np.ndarray,
    min_views: int = 2,
) -> np.ndarray:
    """The SDF ``sdf`` ((R, R, R), normalised units, negative inside) with the voxels
    :func:`fill_uncovered` adds to its shape joined to it: min(S, S_added). The model's
    surface stays where it was; only the added pieces are voxel-made."""
    s = np.asarray(sdf, dtype=np.float32)
    occ = s < 0
    added = fill_uncovered(occ, frames, placement, hull, min_views) & ~occ
    if not added.any():
        return s.copy()
    # the added voxels' SDF matters only where it can undercut S near its zero level: in
    # their box grown by a few voxels (farther out S_added > 3 voxels), as in the carve
    idx = np.argwhere(added)
    lo, hi = np.maximum(idx.min(axis=0) - 3, 0), np.minimum(idx.max(axis=0) + 4, s.shape)
    box = tuple(slice(a, b) for a, b in zip(lo, hi, strict=True))
    out = s.copy()
    out[box] = np.minimum(s[box], occupancy_to_sdf(added[box], voxel=2.0 / s.shape[0]))
    return out
