"""SDF volume of one rigid mesh in its own frame (a hand link, or an object), computed once.

Exact point-to-mesh distances with winding-number signs (``geometry.sdf.mesh_to_sdf_normalized``)
on a cube around the mesh's padded bounding box, cached on disk by a hash of mesh and settings.
:meth:`LinkSDF.sample` reads it anywhere, differentiably: trilinear inside the padded box, an
upper bound of the distance beyond it. The posed hand SDF composes these per link
(``hand.sdf``); the posed object SDF resamples one (``geometry.posed_sdf``).

Units: metres, negative inside, volumes laid out ``[z, y, x]``.
"""

from __future__ import annotations

import hashlib
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from physgen_ros.geometry.sdf import check_mesh, mesh_to_sdf_normalized

# Bump when the volume computation changes, so stale cache files are never read.
_CACHE_VERSION = 1
DEFAULT_PAD_M = 0.006
DEFAULT_VOXEL_M = 0.0016


@dataclass(frozen=True, eq=False)
class LinkSDF:
    """SDF volume of one link's visual geometry, in the link frame.

    Attributes
    ----------
    name : str
        Link name.
    volume : (r, r, r) float32 tensor
        SDF [m], negative inside, layout [z, y, x], cell-centred on the cube
        ``cube_center ± cube_half`` (link frame).
    cube_center : (3,) float32 tensor
        Cube centre in the link frame [m].
    cube_half : float
        Half the cube side [m].
    box_lo, box_hi : (3,) float32 tensors
        The link's bounding box grown by the padding, link frame [m]; it lies inside the cube.
        Outside it a point takes ``volume(q) + |p − q|`` with ``q`` its projection on the box.
    """

    name: str
    volume: torch.Tensor
    cube_center: torch.Tensor
    cube_half: float
    box_lo: torch.Tensor
    box_hi: torch.Tensor

    def sample(self, points: torch.Tensor) -> torch.Tensor:
        """SDF [m] at link-frame points ``(..., 3)`` [m]; differentiable in ``points``.

        Inside the padded box: trilinear interpolation of the volume. Outside: the value at the
        projection onto the box plus the distance to it (exact on the box, an upper bound on the
        distance beyond it, and always positive there because the padding is).
        """
        q = torch.minimum(torch.maximum(points, self.box_lo), self.box_hi)
        u = (q - self.cube_center) / self.cube_half
        shape = points.shape[:-1]
        grid = u.reshape(1, -1, 1, 1, 3)
        # align_corners=False: the volume is cell-centred on the cube, like our grids.
        vals = F.grid_sample(
            self.volume[None, None], grid, mode="bilinear", padding_mode="border",
            align_corners=False,
        ).reshape(shape)
        return vals + torch.linalg.vector_norm(points - q, dim=-1)


def default_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/physgen_ros/link_sdf`` (``~/.cache`` when unset)."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "physgen_ros" / "link_sdf"


def build_link_sdf(
    name: str,
    vertices: np.ndarray,
    faces: np.ndarray,
    pad_m: float = DEFAULT_PAD_M,
    voxel_m: float = DEFAULT_VOXEL_M,
    max_resolution: int = 96,
    cache_dir: str | Path | None = None,
) -> LinkSDF:
    """Precompute one link's SDF volume.

    Parameters
    ----------
    name : str
        Link name (for messages).
    vertices : (V, 3) array_like
        The link's visual mesh in the link frame [m] (visual origins applied).
    faces : (F, 3) array_like of int
    pad_m : float
        Padding of the bounding box [m]. Grid points within this distance of the link get
        interpolated values; choose it ≥ the band the caller cares about (2 scene voxels).
    voxel_m : float
        Target edge of a volume voxel [m]; the resolution is ``ceil(side / voxel_m)``, clipped
        to [16, ``max_resolution``].
    max_resolution : int
        Upper bound on the volume resolution (memory and build time grow with its cube).
    cache_dir : path, optional
        Folder for ``.npz`` caches keyed by a hash of mesh and settings; None disables caching.

    Returns
    -------
    LinkSDF
    """
    v, f = check_mesh(vertices, faces)
    if not (np.isfinite(pad_m) and pad_m > 0):
        raise ValueError(f"pad_m must be a positive length [m], got {pad_m}")
    if not (np.isfinite(voxel_m) and voxel_m > 0):
        raise ValueError(f"voxel_m must be a positive length [m], got {voxel_m}")
    lo, hi = v.min(axis=0) - pad_m, v.max(axis=0) + pad_m
    center = 0.5 * (lo + hi)
    # One extra voxel of margin on the cube so the padded box stays strictly inside the region
    # where trilinear interpolation has data on both sides.
    side = float((hi - lo).max())
    res = int(np.clip(math.ceil(side / voxel_m) + 2, 16, max_resolution))
    half = 0.5 * side * res / (res - 2)

    key = hashlib.sha256()
    for part in (v.astype(np.float64), f.astype(np.int64), np.array([pad_m, voxel_m, res])):
        key.update(np.ascontiguousarray(part).tobytes())
    key.update(f"v{_CACHE_VERSION}".encode())
    path = Path(cache_dir) / f"{key.hexdigest()[:32]}.npz" if cache_dir is not None else None

    volume = None
    if path is not None and path.is_file():
        with np.load(path) as data:
            if data["volume"].shape == (res, res, res):
                volume = data["volume"]
    if volume is None:
        # Exact distances everywhere (band = whole cube): the volume is small, and the far
        # values matter for the upper-bound extension outside the box.
        norm = mesh_to_sdf_normalized((v - center) / half, f, res, band_voxels=float(res))
        volume = (norm * half).astype(np.float32)
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(f".{os.getpid()}.tmp.npz")
            np.savez_compressed(tmp, volume=volume)
            tmp.replace(path)  # atomic: concurrent builders never read a partial file
    as_t = lambda a: torch.as_tensor(np.asarray(a, dtype=np.float32))  # noqa: E731
    return LinkSDF(name, as_t(volume), as_t(center), float(half), as_t(lo), as_t(hi))
