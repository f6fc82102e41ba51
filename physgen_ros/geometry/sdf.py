"""Signed distance fields on the grid: mesh → SDF, similarity resampling, SDF → mesh.

SDF convention (DESIGN.md): negative inside, positive outside, in normalised grid units
(one voxel = 2 / R), laid out ``[z, y, x]``. No truncation: every voxel holds its distance.

Mesh → SDF follows the paper's supplementary ("SDF Generation"):

1. unsigned distances on the whole grid from ``mesh2sdf`` (Wang et al., SIGGRAPH 2022, the
   method the paper cites);
2. the sign from generalised winding numbers (libigl's fast winding number), which stays
   correct for meshes with holes or several overlapping parts, where ray parity and
   flood fills fail;
3. exact point-to-mesh distances in the narrow band around the surface.
"""

from __future__ import annotations

from typing import Any

import igl
import mesh2sdf.core
import numpy as np
import torch
import torch.nn.functional as F
from skimage import measure

from physgen_ros.geometry.grid import GridPlacement, check_rotation, voxel_centers

DEFAULT_BAND_VOXELS = 2.0


def check_mesh(vertices: Any, faces: Any) -> tuple[np.ndarray, np.ndarray]:
    """Validate a triangle mesh; return float64 ``(V, 3)`` vertices and int64 ``(F, 3)`` faces."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"vertices must have shape (V, 3), got {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"faces must have shape (F, 3), got {f.shape}")
    if len(v) == 0 or len(f) == 0:
        raise ValueError(f"mesh is empty ({len(v)} vertices, {len(f)} faces)")
    if not np.isfinite(v).all():
        raise ValueError("mesh vertices contain NaN or infinite values")
    if not np.issubdtype(f.dtype, np.integer):
        raise ValueError(f"faces must be integer indices, got dtype {f.dtype}")
    if f.min() < 0 or f.max() >= len(v):
        raise ValueError(f"face indices out of range [0, {len(v)}): min {f.min()}, max {f.max()}")
    return v, f.astype(np.int64)


def check_points(points: Any, name: str, min_count: int = 1) -> np.ndarray:
    """Validate a finite ``(N, 3)`` point array with ``N ≥ min_count``; return it as float64."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3), got {p.shape}")
    if len(p) < min_count:
        raise ValueError(f"{name} needs at least {min_count} points, got {len(p)}")
    if not np.isfinite(p).all():
        raise ValueError(f"{name} contains NaN or infinite values")
    return p


def check_sdf_grid(sdf: Any, name: str = "sdf") -> np.ndarray:
    """Validate a cubic ``(R, R, R)`` SDF grid; return it as a float32 array."""
    s = np.asarray(sdf, dtype=np.float32)
    if s.ndim != 3 or len(set(s.shape)) != 1:
        raise ValueError(f"{name} must be a cubic (R, R, R) grid, got shape {s.shape}")
    if s.shape[0] < 2:
        raise ValueError(f"{name} must have at least 2 voxels per axis, got {s.shape[0]}")
    if not np.isfinite(s).all():
        raise ValueError(f"{name} contains NaN or infinite values")
    return s


def mesh_to_sdf_normalized(
    vertices: Any,
    faces: Any,
    resolution: int = 64,
    band_voxels: float = DEFAULT_BAND_VOXELS,
) -> np.ndarray:
    """SDF of a mesh given in normalised grid coordinates.

    Parameters
    ----------
    vertices : (V, 3) array_like
        Vertices in normalised grid coordinates; they must lie in Ω = [-1, 1]³.
    faces : (F, 3) array_like of int
    resolution : int
        R, voxels per axis.
    band_voxels : float
        Half-width of the band, in voxels, where distances are refined with exact
        point-to-mesh queries.

    Returns
    -------
    (R, R, R) float32 ndarray, [z, y, x] layout, normalised units, negative inside.
    """
    v, f = check_mesh(vertices, faces)
    reach = np.abs(v).max()
    if reach > 1.0 + 1e-9:
        raise ValueError(
            f"mesh extends outside the grid domain Ω = [-1, 1]³ (max |u| = {reach:.3f}); "
            "choose a larger half-extent or crop the mesh"
        )
    # mesh2sdf samples nodes at -1 + 2j/M, indexed [x, y, z]. Our cell centres are
    # -1 + (2i + 1)/R; run it on M = R + 2 nodes with an affine map that puts node j on
    # our centre i = j - 1, so the mesh (up to |u| = 1) stays inside its domain.
    m = resolution + 2
    a, b = resolution / m, -1.0 / m
    raw = mesh2sdf.core.compute((a * v + b).astype(np.float32), f.astype(np.uint32), m)
    unsigned = np.abs(raw[1:-1, 1:-1, 1:-1]).transpose(2, 1, 0) / a  # → [z, y, x], our units

    points = voxel_centers(resolution).reshape(-1, 3)
    winding = igl.fast_winding_number(v, f, points).reshape(unsigned.shape)
    inside = winding > 0.5

    band = unsigned < band_voxels * 2.0 / resolution
    if band.any():
        sq, _, _ = igl.point_mesh_squared_distance(points[band.reshape(-1)], v, f)
        unsigned = unsigned.copy()
        unsigned[band] = np.sqrt(sq)
    return np.where(inside, -unsigned, unsigned).astype(np.float32)


def mesh_to_sdf(
    vertices: Any,
    faces: Any,
    placement: GridPlacement,
    band_voxels: float = DEFAULT_BAND_VOXELS,
) -> np.ndarray:
    """SDF of a metric mesh on a grid placement.

    Parameters
    ----------
    vertices : (V, 3) array_like
        Vertices in the camera frame [m].
    faces : (F, 3) array_like of int
    placement : GridPlacement
    band_voxels : float
        Exact-distance band half-width, voxels.

    Returns
    -------
    (R, R, R) float32 ndarray, [z, y, x], normalised units (multiply by
    ``placement.half_extent`` for metres), negative inside.
    """
    v, f = check_mesh(vertices, faces)
    return mesh_to_sdf_normalized(
        placement.metric_to_normalized(v), f, placement.resolution, band_voxels
    )


def similarity_resample(
    sdf: Any, scale: float, rotation: Any, translation: Any
) -> np.ndarray:
    """Eq. (sdf_aug): ``S_aug(x) = s · S(R_gᵀ (x − t) / s)`` by trilinear interpolation.

    Parameters
    ----------
    sdf : (R, R, R) array_like
        Canonical SDF, [z, y, x], normalised units.
    scale : float
        s_aug > 0.
    rotation : (3, 3) array_like
        R_g, canonical → grid.
    translation : (3,) array_like
        t in normalised grid units (x, y, z).

    Returns
    -------
    (R, R, R) float32 ndarray. Where the pre-image ``R_gᵀ(x − t)/s`` falls outside Ω the
    canonical field is extended by its boundary value plus the distance to Ω: positive, and
    an upper bound of the true distance (a distance field is 1-Lipschitz). Callers keep the
    surface inside Ω (``placement.sample_similarity`` clips the scale for that).
    """
    s = check_sdf_grid(sdf)
    scale = float(scale)
    if not np.isfinite(scale) or scale <= 0.0:
        raise ValueError(f"scale must be positive and finite, got {scale}")
    rot = check_rotation(rotation)
    t = np.asarray(translation, dtype=np.float64)
    if t.shape != (3,) or not np.isfinite(t).all():
        raise ValueError(f"translation must be a finite (3,) vector, got {t!r}")
    res = s.shape[0]
    x = voxel_centers(res)
    pre = ((x - t) @ rot) / scale  # R_gᵀ (x − t) / s, row-vector form
    # grid_sample's align_corners=False matches our cell-centred voxels exactly.
    # Beyond the outermost voxel centres grid_sample repeats the border value ("border"
    # padding); add the distance to that hull so the extension stays 1-Lipschitz.
    hull = 1.0 - 1.0 / res
    outside = np.linalg.norm(pre - np.clip(pre, -hull, hull), axis=-1)
    grid = torch.from_numpy(pre.astype(np.float32)).reshape(1, res, res, res, 3)
    vol = torch.from_numpy(s).reshape(1, 1, res, res, res)
    sampled = F.grid_sample(vol, grid, mode="bilinear", padding_mode="border", align_corners=False)
    values = sampled.reshape(res, res, res).numpy() + outside.astype(np.float32)
    return (scale * values).astype(np.float32)


def sdf_to_mesh_normalized(sdf: Any, level: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Watertight surface of an SDF grid by marching cubes, in normalised coordinates.

    The grid is padded with one positive voxel on every side so surfaces that touch the
    boundary are closed. Faces are wound counter-clockwise seen from outside (outward normals,
    positive volume).

    Returns
    -------
    vertices : (V, 3) float64, normalised coordinates (x, y, z)
    faces : (F, 3) int64
    """
    s = check_sdf_grid(sdf)
    if not (s.min() < level < s.max()):
        raise ValueError(
            f"the SDF has no level-{level:g} surface (values in [{s.min():.4f}, {s.max():.4f}])"
        )
    res = s.shape[0]
    pad_value = max(float(s.max()), 2.0 / res)
    padded = np.pad(s, 1, mode="constant", constant_values=pad_value)
    verts_zyx, faces, _, _ = measure.marching_cubes(padded, level=level)
    idx = verts_zyx[:, ::-1] - 1.0  # (z, y, x) of the padded array → our (x, y, z) index
    verts = (idx + 0.5) * (2.0 / res) - 1.0
    # Reversing the axis order is a reflection, which turns skimage's winding inside out.
    faces = faces[:, ::-1].astype(np.int64)
    return verts.astype(np.float64), np.ascontiguousarray(faces)


def sdf_to_mesh(
    sdf: Any, placement: GridPlacement, level: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Watertight mesh of an SDF grid in metres in the camera frame (see
    :func:`sdf_to_mesh_normalized`)."""
    s = check_sdf_grid(sdf)
    if s.shape[0] != placement.resolution:
        raise ValueError(
            f"SDF resolution {s.shape[0]} does not match the placement's {placement.resolution}"
        )
    verts, faces = sdf_to_mesh_normalized(s, level)
    return placement.normalized_to_metric(verts), faces
