"""The physical diagnostics a reconstruction reports: interpenetration volume with the hand [cm³]
and the residual at the touched points [mm].

Both read SDFs on the reconstruction grid (``(R, R, R)``, [z, y, x], normalised units, negative
inside) and contact points in the camera frame [m]. The live pipeline reports them in every
``Reconstruction`` (and ``pose.json``); evaluation computes the same numbers for every method.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.ndimage import map_coordinates

from physgen_ros.geometry.grid import GridPlacement
from physgen_ros.geometry.sdf import check_points, check_sdf_grid


def _check_grid(sdf: Any, placement: GridPlacement, name: str) -> np.ndarray:
    s = check_sdf_grid(sdf, name).astype(np.float64)
    if s.shape[0] != placement.resolution:
        raise ValueError(
            f"{name} has resolution {s.shape[0]}, the placement {placement.resolution}"
        )
    return s


def interpenetration_volume_cm3(
    object_sdf: Any, hand_sdf: Any, placement: GridPlacement, supersample: int = 1
) -> float:
    """Volume inside both the object and the hand [cm³].

    Parameters
    ----------
    object_sdf, hand_sdf : (R, R, R) array_like
        SDFs on ``placement``'s grid, [z, y, x], normalised units, negative inside.
    placement : GridPlacement
    supersample : int
        k: count k³ sub-voxel points per voxel, with both SDFs trilinearly interpolated, and
        weigh each by (voxel / k)³. k = 1 counts voxel centres (voxel count × voxel volume),
        the protocol's default. k > 1 removes most of the face quantisation (box overlap,
        R = 64: 12 % → 1 %) but trilinear SDFs round edges inwards (a bias ∝ voxel²).

    Returns
    -------
    float, cm³ (metres³ × 10⁶).
    """
    obj = _check_grid(object_sdf, placement, "object_sdf")
    hand = _check_grid(hand_sdf, placement, "hand_sdf")
    k = int(supersample)
    if k != supersample or k < 1:
        raise ValueError(f"supersample must be a positive integer, got {supersample}")
    if k == 1:
        count = int(np.count_nonzero((obj < 0) & (hand < 0)))
    else:
        # A sub-point's trilinear value mixes centres within √3 voxels of its own centre, so
        # for 1-Lipschitz fields voxels deeper than this margin in both solids are wholly
        # inside, and voxels beyond it outside either are wholly out: sample only the rest.
        margin = 3.0 * placement.voxel_size_normalized
        deep = (obj < -margin) & (hand < -margin)
        near = np.nonzero((obj < margin) & (hand < margin) & ~deep)
        base = np.stack(near).astype(np.float64)  # (3, N) in [z, y, x] index order
        offsets = (np.arange(k) + 0.5) / k - 0.5
        count = int(np.count_nonzero(deep)) * k**3
        for dz in offsets:
            for dy in offsets:
                for dx in offsets:
                    coords = base + np.array([[dz], [dy], [dx]])
                    inside = map_coordinates(obj, coords, order=1, mode="nearest") < 0
                    inside &= map_coordinates(hand, coords, order=1, mode="nearest") < 0
                    count += int(np.count_nonzero(inside))
    return count * (placement.voxel_size / k) ** 3 * 1e6


def contact_residuals_mm(
    object_sdf: Any, contact_points: Any, placement: GridPlacement
) -> np.ndarray:
    """|S_o| at each contact point [mm], trilinearly interpolated.

    Parameters
    ----------
    object_sdf : (R, R, R) array_like
        Object SDF on ``placement``'s grid, [z, y, x], normalised units.
    contact_points : (C, 3) array_like
        Contact positions in the camera frame [m]; they must lie inside Ω. Between the
        outermost voxel centres and the boundary of Ω the border value is used.
    placement : GridPlacement

    Returns
    -------
    (C,) float64 ndarray, millimetres.
    """
    s = _check_grid(object_sdf, placement, "object_sdf")
    pts = check_points(contact_points, "contact_points")
    u = placement.metric_to_normalized(pts)
    if np.any(np.abs(u) > 1.0):
        raise ValueError("contact points lie outside the grid domain Ω")
    idx = placement.normalized_to_index(u)  # (x, y, z) → map_coordinates wants (z, y, x)
    values = map_coordinates(s, idx[:, ::-1].T, order=1, mode="nearest")
    return np.abs(values) * placement.half_extent * 1000.0


def mean_contact_residual_mm(
    object_sdf: Any, contact_points: Any, placement: GridPlacement
) -> float:
    """Mean of :func:`contact_residuals_mm` over the contacts [mm]."""
    return float(contact_residuals_mm(object_sdf, contact_points, placement).mean())
