"""Where the grid goes: the scene canonicalisation of the training scenes, the real-world
placement from masks, and the pretraining similarity (the grid itself: ``geometry.grid``).

Both placements centre the scene in grid x–y and the fingertip centroid along z, with one scale
for hand and object, and keep ``padding_voxels`` voxels between the scene and the boundary of Ω.
Points are in metres in the camera optical frame; see ``geometry.grid`` for the conventions.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from physgen_ros.geometry.grid import (
    DEFAULT_PADDING_VOXELS,
    DEFAULT_RESOLUTION,
    GridPlacement,
    as_points,
    check_rotation,
)


def usable_limit(resolution: int, padding_voxels: float) -> float:
    """Largest |u| a surface may reach when it keeps ``padding_voxels`` from the boundary."""
    limit = 1.0 - padding_voxels * 2.0 / resolution
    if limit <= 0.0:
        raise ValueError(
            f"padding of {padding_voxels} voxels leaves no room in a grid of {resolution}"
        )
    return limit


def canonical_placement(
    scene_points: Any,
    fingertip_points: Any,
    resolution: int = DEFAULT_RESOLUTION,
    padding_voxels: float = DEFAULT_PADDING_VOXELS,
    rotation: Any = None,
) -> GridPlacement:
    """The paper's scene canonicalisation of a hand–object scene (supp., "Scene canonicalization").

    One scale for hand and object; the scene's bounding box is centred in grid x and y; along
    the viewing direction z the fingertip centroid is centred (more room in front of the hand
    for objects that extend along the camera axis); the half-extent is the smallest that keeps
    every scene point ``padding_voxels`` voxels from the boundary.

    Parameters
    ----------
    scene_points : (N, 3) array_like
        Points of the posed hand and object surfaces in the camera frame [m].
    fingertip_points : (F, 3) array_like
        Fingertip positions in the camera frame [m].
    resolution, padding_voxels
        Grid resolution R and padding p (paper: p = 2).
    rotation : (3, 3) array_like, optional
        R_g to store with the placement (canonical object frame → camera frame).

    Returns
    -------
    GridPlacement
    """
    pts = np.asarray(as_points(scene_points, "scene_points")).reshape(-1, 3)
    tips = np.asarray(as_points(fingertip_points, "fingertip_points")).reshape(-1, 3)
    if len(pts) == 0:
        raise ValueError("scene_points is empty")
    if len(tips) == 0:
        raise ValueError("fingertip_points is empty")
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    center = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, tips[:, 2].mean()])
    reach = np.abs(pts - center).max()
    if reach <= 0.0:
        raise ValueError("scene_points are all identical: the scene has no extent")
    half = reach / usable_limit(resolution, padding_voxels)
    return GridPlacement(
        center=center,
        half_extent=half,
        rotation=np.eye(3) if rotation is None else rotation,
        resolution=resolution,
    )


def sample_similarity(
    rng: np.random.Generator,
    canonical_points: Any,
    rotation: Any,
    resolution: int = DEFAULT_RESOLUTION,
    padding_voxels: float = DEFAULT_PADDING_VOXELS,
    scale_range: tuple[float, float] = (0.5, 1.0),
) -> tuple[float, np.ndarray]:
    """Sample the in-grid similarity of eq. (sdf_aug) for pretraining samples.

    ``s_aug ~ U(scale_range)`` clipped to the largest scale at which the rotated surface still
    fits inside Ω with the padding; an in-plane translation (t_x, t_y) uniform over the feasible
    range; t_z centres the surface along z. The posed surface is ``x = s R_g p + t``.

    Parameters
    ----------
    rng : numpy Generator
        Source of randomness (explicit, for determinism).
    canonical_points : (N, 3) array_like
        Surface points of the canonical object, normalised units.
    rotation : (3, 3) array_like
        R_g, canonical → grid.

    Returns
    -------
    scale : float
    translation : (3,) ndarray, normalised grid units
    """
    pts = np.asarray(as_points(canonical_points, "canonical_points")).reshape(-1, 3)
    if len(pts) == 0:
        raise ValueError("canonical_points is empty")
    lo_s, hi_s = scale_range
    if not 0.0 < lo_s <= hi_s:
        raise ValueError(f"scale_range must satisfy 0 < low ≤ high, got {scale_range}")
    rot = check_rotation(rotation)
    limit = usable_limit(resolution, padding_voxels)
    q = pts @ rot.T
    lo, hi = q.min(axis=0), q.max(axis=0)
    extent = np.maximum(hi - lo, 1e-12)
    s_max = float(np.min(2.0 * limit / extent))
    scale = min(float(rng.uniform(lo_s, hi_s)), s_max)
    t = np.empty(3)
    for axis in (0, 1):
        t_lo, t_hi = -limit - scale * lo[axis], limit - scale * hi[axis]
        t[axis] = rng.uniform(t_lo, t_hi) if t_hi > t_lo else 0.5 * (t_lo + t_hi)
    t[2] = -scale * 0.5 * (lo[2] + hi[2])
    return scale, t


def placement_from_masks(
    union_mask: Any,
    intrinsics: Any,
    hand_points: Any,
    fingertip_points: Any,
    canvas: int,
    resolution: int = DEFAULT_RESOLUTION,
    padding_voxels: float = DEFAULT_PADDING_VOXELS,
) -> tuple[GridPlacement, tuple[float, float, float, float]]:
    """The paper's real-world placement, where the object's geometry is unknown.

    The hand's metric pose is known (FK); the object's extent is known only in the image. So
    the scene's image extent — the bounding box of the hand ∪ object mask — is back-projected
    at the fingertip depth Z and centred in grid x–y (the hand then occupies the grid as its
    projected mask occupies the union mask: same scale and translation); the fingertip
    centroid is centred along z; the half-extent is the smallest that holds that box and the
    whole hand with the padding. This mirrors :func:`canonical_placement`, which the training
    scenes use with the true object geometry.

    Parameters
    ----------
    union_mask : (H, W) array_like of bool
        Hand ∪ object pixels.
    intrinsics : physgen_ros.geometry.camera.Intrinsics
    hand_points : (N, 3) array_like
        Posed hand surface points, camera frame [m].
    fingertip_points : (F, 3) array_like
        Fingertips, camera frame [m], in front of the camera.
    canvas : int
        Conditioning canvas side [px], for the returned footprint box.

    Returns
    -------
    placement : GridPlacement
    box_px : (x0, y0, x1, y1)
        The union box on the conditioning canvas (``conditioning.build_conditioning``).
    """
    mask = np.asarray(union_mask).astype(bool)
    rows, cols = np.nonzero(mask)
    if len(rows) == 0:
        raise ValueError("the hand ∪ object mask is empty")
    tips = np.asarray(as_points(fingertip_points, "fingertip_points")).reshape(-1, 3)
    hand = np.asarray(as_points(hand_points, "hand_points")).reshape(-1, 3)
    depth = float(tips[:, 2].mean())
    if depth <= 0:
        raise ValueError(f"fingertips are behind the camera (mean z = {depth:.3f} m)")
    # pixel edges around the mask (integer coordinates are pixel centres)
    u0, u1 = cols.min() - 0.5, cols.max() + 0.5
    v0, v1 = rows.min() - 0.5, rows.max() + 0.5
    x0, x1 = (
        (u0 - intrinsics.cx) / intrinsics.fx * depth,
        (u1 - intrinsics.cx) / intrinsics.fx * depth,
    )
    y0, y1 = (
        (v0 - intrinsics.cy) / intrinsics.fy * depth,
        (v1 - intrinsics.cy) / intrinsics.fy * depth,
    )
    center = np.array([(x0 + x1) / 2, (y0 + y1) / 2, depth])
    reach = max((x1 - x0) / 2, (y1 - y0) / 2, float(np.abs(hand - center).max()))
    placement = GridPlacement(
        center=center,
        half_extent=reach / usable_limit(resolution, padding_voxels),
        resolution=resolution,
    )
    corners = placement.metric_to_normalized(np.array([[x0, y0, depth], [x1, y1, depth]]))
    px = (corners[:, :2] + 1.0) * 0.5 * canvas
    return placement, (float(px[0, 0]), float(px[0, 1]), float(px[1, 0]), float(px[1, 1]))
