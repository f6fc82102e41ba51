"""Posed hand SDF on a grid placement, composed from per-link SDF volumes.

Each link's visual mesh gets one SDF volume in its own frame, computed once
(:class:`~physgen_ros.geometry.link_sdf.LinkSDF`: exact point-to-mesh distances with
winding-number signs on a cube around the link's padded bounding box). A posed hand SDF is
then the minimum over links of those volumes, trilinearly sampled at the grid points mapped
into each link frame. That is the union of the link solids: exact outside the hand, and inside
it up to where two links overlap (there it is the deeper of the two, where the merged-mesh SDF
would measure to the nearest face, internal ones included).

Speed comes from touching only the grid points near each link: every link evaluates the dense
block of grid voxels that covers its padded box once posed. Grid points that no block covers are
more than the padding away from every link; they take a coarse far field (the same composition
on a grid 4× coarser, upsampled), clamped below at the padding so they stay positive.

Units: link volumes and padding are in metres; the posed SDF is returned in normalised grid
units (metres / ``placement.half_extent``), negative inside, laid out ``[z, y, x]``.
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F

from physgen_ros.geometry.grid import GridPlacement
from physgen_ros.geometry.link_sdf import LinkSDF

_COARSE_FACTOR = 4


def _tile_offsets(res: int, tile: int) -> tuple[np.ndarray, torch.Tensor]:
    """Tile origins ``(Tz, Ty, Tx, 3)`` as voxel indices (x, y, z) and the flat grid index of every
    voxel of tile (0, 0, 0), ``(tile, tile, tile)`` laid out [z, y, x]."""
    k = np.arange(res // tile) * tile
    tz, ty, tx = np.meshgrid(k, k, k, indexing="ij")
    origins = np.stack([tx, ty, tz], axis=-1)
    j = torch.arange(tile)
    local = j[:, None, None] * res * res + j[None, :, None] * res + j[None, None, :]
    return origins, local


def _near_tiles(
    link: LinkSDF, camera_T_link: np.ndarray, placement: GridPlacement, tile: int
) -> np.ndarray:
    """Origins ``(K, 3)`` (voxel indices x, y, z) of the tiles that may hold voxels inside the
    link's posed padded box.

    A tile is kept when its centre is within its circumradius of the box (link frame), so no
    voxel inside the box is ever dropped.
    """
    res = placement.resolution
    lo = link.box_lo.numpy().astype(np.float64)
    hi = link.box_hi.numpy().astype(np.float64)
    rot, t = camera_T_link[:3, :3], camera_T_link[:3, 3]
    signs = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], float)
    idx = np.asarray(placement.metric_to_index((lo + signs * (hi - lo)) @ rot.T + t))
    start = np.clip(np.floor(idx.min(axis=0) / tile).astype(np.int64), 0, res // tile)
    stop = np.clip(np.floor(idx.max(axis=0) / tile).astype(np.int64) + 1, 0, res // tile)
    if np.any(start >= stop):
        return np.zeros((0, 3), dtype=np.int64)
    axes = [np.arange(a, b) * tile for a, b in zip(start, stop, strict=True)]
    tz, ty, tx = np.meshgrid(axes[2], axes[1], axes[0], indexing="ij")
    origins = np.stack([tx, ty, tz], axis=-1).reshape(-1, 3)
    centres = placement.index_to_metric(origins + 0.5 * (tile - 1))
    local = (centres - t) @ rot  # camera → link frame (row form of Rᵀ (p − t))
    gap = np.linalg.norm(np.maximum(np.maximum(lo - local, local - hi), 0.0), axis=-1)
    radius = math.sqrt(3.0) * 0.5 * (tile - 1) * placement.voxel_size
    return origins[gap <= radius + 1e-9]


def _link_points(link_T_camera: torch.Tensor, axes: list[torch.Tensor]) -> torch.Tensor:
    """Points of a dense box of camera-frame coordinates, in the link frame: ``(nz, ny, nx, 3)``.

    ``axes`` are the camera-frame coordinates [m] along x, y, z. The rigid map is applied
    separably (one broadcast add per axis) instead of a matmul per point.
    """
    rot, t = link_T_camera[:3, :3], link_T_camera[:3, 3]
    px = axes[0][:, None] * rot[:, 0]  # (nx, 3)
    py = axes[1][:, None] * rot[:, 1]  # (ny, 3)
    pz = axes[2][:, None] * rot[:, 2] + t  # (nz, 3)
    return pz[:, None, None, :] + py[None, :, None, :] + px[None, None, :, :]


def _coarse_field(
    links: list[LinkSDF], link_T_camera: torch.Tensor, placement: GridPlacement
) -> torch.Tensor:
    """The composed SDF [m] on a grid ``_COARSE_FACTOR``× coarser, upsampled to ``(R, R, R)``."""
    res = placement.resolution
    coarse = max(2, res // _COARSE_FACTOR)
    c = (torch.arange(coarse, dtype=torch.float32) + 0.5) * (2.0 / coarse) - 1.0
    axis = c * placement.half_extent
    axes = [axis + float(placement.center[k]) for k in range(3)]
    vals = torch.stack([
        link.sample(_link_points(link_T_camera[n], axes)) for n, link in enumerate(links)
    ]).amin(dim=0)
    # Trilinear resize with align_corners=False keeps both grids cell-centred on Ω.
    return F.interpolate(vals[None, None], size=(res, res, res), mode="trilinear",
                         align_corners=False)[0, 0]


def posed_hand_sdf(
    links: list[LinkSDF],
    camera_T_link: torch.Tensor,
    placement: GridPlacement,
    pad_m: float,
) -> torch.Tensor:
    """Union SDF of posed links on a grid placement; differentiable in ``camera_T_link``.

    Parameters
    ----------
    links : list of LinkSDF
        The links with geometry.
    camera_T_link : (L, 4, 4) float32 tensor
        Pose of each link (same order as ``links``) in the camera optical frame [m].
    placement : GridPlacement
        The grid.
    pad_m : float
        The padding the links were built with [m]; uncovered voxels are clamped to at least
        this distance.

    Returns
    -------
    (R, R, R) float32 tensor, [z, y, x], normalised units (metres / half_extent),
    negative inside the hand.
    """
    if camera_T_link.shape != (len(links), 4, 4):
        raise ValueError(
            f"camera_T_link must have shape ({len(links)}, 4, 4), got {tuple(camera_T_link.shape)}"
        )
    if not bool(torch.isfinite(camera_T_link).all()):
        raise ValueError("camera_T_link contains NaN or infinite values")
    res = placement.resolution
    tf = camera_T_link.to(torch.float32)
    rot_t = tf[:, :3, :3].transpose(1, 2)
    link_T_camera = torch.cat(
        [torch.cat([rot_t, -(rot_t @ tf[:, :3, 3:])], dim=2),
         tf.new_tensor([0.0, 0.0, 0.0, 1.0]).expand(len(links), 1, 4)], dim=1)

    # Tiles of tile³ voxels are the unit of work: culling them against each link's box keeps
    # the points a slanted link touches close to its own volume, not its axis-aligned hull.
    tile = next(t for t in (4, 2, 1) if res % t == 0)
    vox = placement.voxel_size
    steps = torch.arange(tile, dtype=torch.float32) * vox
    local_index = (torch.arange(tile)[:, None, None] * (res * res)
                   + torch.arange(tile)[None, :, None] * res + torch.arange(tile)[None, None, :])
    tf_np = tf.detach().double().numpy()
    values, indices = [], []
    for n, link in enumerate(links):
        origins = _near_tiles(link, tf_np[n], placement, tile)
        if len(origins) == 0:
            continue
        o_cam = torch.as_tensor(placement.index_to_metric(origins), dtype=torch.float32)
        rot = link_T_camera[n, :3, :3]
        local = _link_points(link_T_camera[n], [steps, steps, steps])  # (t, t, t, 3)
        pts = (o_cam @ rot.T)[:, None, None, None, :] + local[None]  # (K, t, t, t, 3)
        values.append(link.sample(pts).reshape(-1))
        flat = origins[:, 2] * (res * res) + origins[:, 1] * res + origins[:, 0]
        indices.append((torch.as_tensor(flat)[:, None, None, None] + local_index).reshape(-1))

    far = _coarse_field(links, link_T_camera, placement).reshape(-1).clamp(min=pad_m)
    if not values:
        return (far / placement.half_extent).reshape(res, res, res)
    idx = torch.cat(indices)
    big = torch.full((res**3,), torch.finfo(torch.float32).max)
    near = big.scatter_reduce(0, idx, torch.cat(values), reduce="amin", include_self=True)
    covered = torch.zeros(res**3, dtype=torch.bool)
    covered[idx] = True
    out = torch.where(covered, near, far)
    return (out / placement.half_extent).reshape(res, res, res)
