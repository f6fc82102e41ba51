"""SDF of a rigid mesh posed in a grid, from one precomputed local volume.

The paper's supplementary ("SDF Generation") builds every posed SDF this way: a canonical SDF
computed once, "resampled into the posed grid by inverse mapping grid centers through the
applied transform, while the sign is recovered from the posed mesh using winding numbers.
Near the surface, distances are refined with exact point-to-mesh queries". Here:

1. the canonical volume is a :class:`~physgen_ros.geometry.link_sdf.LinkSDF` of the object in
   its own frame, padded generously so the whole scene grid falls inside it (beyond it the
   field continues as an upper bound of the distance);
2. grid centres are mapped into the object frame and the volume is sampled trilinearly;
3. where the sampled value is near the surface (within the band plus the interpolation error of
   the volume), the distance is replaced by the exact point-to-mesh distance and the sign by
   the generalised winding number.

It costs a fraction of a full ``mesh_to_sdf`` (which is what makes ≥ 100 grasp samples per
minute possible) and matches it in the band; away from the surface the error is the volume's
trilinear interpolation error.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import igl
import numpy as np
import torch
import trimesh

from physgen_ros.geometry.grid import GridPlacement
from physgen_ros.geometry.link_sdf import LinkSDF, build_link_sdf
from physgen_ros.geometry.sdf import DEFAULT_BAND_VOXELS, check_mesh
from physgen_ros.geometry.transforms import check_transform

# Enough room around an object for the whole hand–object scene grid (the iCub hand reaches
# ~0.17 m from its palm root).
DEFAULT_SCENE_PAD_M = 0.12


@dataclass(frozen=True, eq=False)
class ObjectVolume:
    """A mesh in its own frame [m] with its precomputed SDF volume.

    ``watertight`` selects the exact sign in the band: the pseudonormal test for closed
    manifold meshes (fast), generalised winding numbers otherwise (robust to holes).
    """

    vertices: np.ndarray
    faces: np.ndarray
    volume: LinkSDF
    watertight: bool


def build_object_volume(
    vertices: Any, faces: Any, pad_m: float = DEFAULT_SCENE_PAD_M, resolution: int = 96
) -> ObjectVolume:
    """Precompute the SDF volume of an object mesh (object frame, metres), once per object."""
    v, f = check_mesh(vertices, faces)
    side = float((v.max(axis=0) - v.min(axis=0)).max()) + 2 * pad_m
    volume = build_link_sdf(
        "object", v, f, pad_m, side / (resolution - 2), max_resolution=resolution
    )
    watertight = bool(trimesh.Trimesh(v, f, process=False).is_watertight)
    return ObjectVolume(v, f, volume, watertight)


def posed_mesh_sdf(
    obj: ObjectVolume,
    camera_T_object: Any,
    placement: GridPlacement,
    band_voxels: float = DEFAULT_BAND_VOXELS,
) -> np.ndarray:
    """SDF of the posed mesh on ``placement``.

    Parameters
    ----------
    obj : ObjectVolume
        From :func:`build_object_volume`.
    camera_T_object : (4, 4) array_like
        Pose of the object frame in the camera frame.
    placement : GridPlacement
    band_voxels : float
        Half-width of the exact band, grid voxels.

    Returns
    -------
    (R, R, R) float32 ndarray, [z, y, x], normalised units, negative inside.
    """
    pose = check_transform(camera_T_object, "camera_T_object")
    pts = placement.metric_points().reshape(-1, 3)
    local = (pts - pose[:3, 3]) @ pose[:3, :3]  # object frame
    vol = obj.volume
    with torch.no_grad():
        dist = vol.sample(torch.as_tensor(local, dtype=torch.float32)).numpy().astype(np.float64)
    vol_voxel = 2.0 * vol.cube_half / vol.volume.shape[0]
    near = np.abs(dist) < band_voxels * placement.voxel_size + 2.0 * vol_voxel
    if near.any():
        kind = (
            igl.SIGNED_DISTANCE_TYPE_PSEUDONORMAL
            if obj.watertight
            else igl.SIGNED_DISTANCE_TYPE_FAST_WINDING_NUMBER
        )
        dist[near] = igl.signed_distance(local[near], obj.vertices, obj.faces, kind)[0]
    res = placement.resolution
    return (dist / placement.half_extent).reshape(res, res, res).astype(np.float32)
