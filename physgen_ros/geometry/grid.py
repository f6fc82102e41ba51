"""The camera-aligned reconstruction grid: placement, frames and coordinate transforms.

Conventions (DESIGN.md, stated once here and used everywhere):

- Metric points are in metres in the camera optical frame (REP 103: x right, y down,
  z forward). The grid is camera-aligned: grid x, y, z are the camera's x, y, z, so projecting
  a grid along its z axis matches the image.
- Normalised grid coordinates ``u`` live on Ω = [-1, 1]³: ``p = centre + half_extent · u``.
- The grid has ``R`` voxels per axis (R = 64). Voxel centres are cell-centred inside Ω:
  voxel index ``i`` (continuous, x/y/z order) sits at ``u = -1 + (2 i + 1) / R``, so one
  voxel is ``2 / R`` normalised units and the centres run from ``-1 + 1/R`` to ``1 - 1/R``.
- Grid tensors are laid out ``[z, y, x]`` (torch ``(N, C, D, H, W)``); point and index
  arrays keep ``(x, y, z)`` in their last axis.
- ``rotation`` is R_g, the rotation that takes directions in the object's canonical frame to
  the grid (= camera) frame: ``x_grid = R_g · x_canonical``. It is metadata (eq. sdf_aug of the
  paper); it does not change the metric ↔ grid transform, which is always camera-aligned.

Every transform accepts numpy arrays or torch tensors of shape ``(..., 3)`` and returns the
same kind (torch keeps dtype, device and autograd).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

DEFAULT_RESOLUTION = 64
DEFAULT_PADDING_VOXELS = 2


def as_points(x: Any, name: str) -> Any:
    """Check that ``x`` is a finite ``(..., 3)`` numpy array or torch tensor."""
    if isinstance(x, torch.Tensor):
        if x.shape[-1:] != (3,):
            raise ValueError(f"{name} must have shape (..., 3), got {tuple(x.shape)}")
        if not bool(torch.isfinite(x).all()):
            raise ValueError(f"{name} contains NaN or infinite values")
        return x
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim == 0 or arr.shape[-1] != 3:
        raise ValueError(f"{name} must have shape (..., 3), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} contains NaN or infinite values")
    return arr


def _const_like(value: np.ndarray | float, like: Any) -> Any:
    """``value`` as a numpy array, or as a tensor on ``like``'s device and dtype."""
    if isinstance(like, torch.Tensor):
        return torch.as_tensor(np.array(value), dtype=like.dtype, device=like.device)
    return np.asarray(value, dtype=np.float64)


def check_rotation(rotation: Any, name: str = "rotation") -> np.ndarray:
    """Return ``rotation`` as a float64 (3, 3) proper rotation matrix, or raise ``ValueError``."""
    rot = np.asarray(rotation, dtype=np.float64)
    if rot.shape != (3, 3):
        raise ValueError(f"{name} must be a 3x3 matrix, got shape {rot.shape}")
    if not np.isfinite(rot).all():
        raise ValueError(f"{name} contains NaN or infinite values")
    if not np.allclose(rot @ rot.T, np.eye(3), atol=1e-5) or np.linalg.det(rot) <= 0:
        raise ValueError(f"{name} is not a proper rotation matrix (R Rᵀ ≠ I or det ≤ 0)")
    return rot


@dataclass(frozen=True, eq=False)
class GridPlacement:
    """Where the R³ grid sits in the camera frame.

    Parameters
    ----------
    center : (3,) array_like
        Centre of Ω in the camera optical frame [m].
    half_extent : float
        Half the side of the cube Ω [m]; the grid spans ``center ± half_extent`` on each axis.
    rotation : (3, 3) array_like
        R_g: canonical object frame → grid (camera) frame. Identity when unknown.
    resolution : int
        Voxels per axis, R.
    """

    center: np.ndarray
    half_extent: float
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    resolution: int = DEFAULT_RESOLUTION

    def __post_init__(self) -> None:
        center = np.asarray(self.center, dtype=np.float64)
        if center.shape != (3,):
            raise ValueError(f"center must have shape (3,), got {center.shape}")
        if not np.isfinite(center).all():
            raise ValueError("center contains NaN or infinite values")
        half = float(self.half_extent)
        if not np.isfinite(half) or half <= 0.0:
            raise ValueError(f"half_extent must be a positive finite length [m], got {half}")
        if int(self.resolution) != self.resolution or self.resolution < 2:
            raise ValueError(f"resolution must be an integer ≥ 2, got {self.resolution}")
        rot = check_rotation(self.rotation)
        center.setflags(write=False)
        rot.setflags(write=False)
        object.__setattr__(self, "center", center)
        object.__setattr__(self, "half_extent", half)
        object.__setattr__(self, "rotation", rot)
        object.__setattr__(self, "resolution", int(self.resolution))

    # ------------------------------------------------------------------ sizes
    @property
    def voxel_size(self) -> float:
        """Edge of one voxel [m]."""
        return 2.0 * self.half_extent / self.resolution

    @property
    def voxel_size_normalized(self) -> float:
        """Edge of one voxel in normalised units (2 / R)."""
        return 2.0 / self.resolution

    def sdf_to_metres(self, sdf: Any) -> Any:
        """Convert distances in normalised grid units to metres."""
        return sdf * self.half_extent

    def metres_to_sdf(self, dist: Any) -> Any:
        """Convert distances in metres to normalised grid units."""
        return dist / self.half_extent

    # ------------------------------------------------------------- transforms
    def metric_to_normalized(self, points: Any) -> Any:
        """Camera-frame points [m] ``(..., 3)`` → normalised grid coordinates on Ω."""
        p = as_points(points, "points")
        return (p - _const_like(self.center, p)) / self.half_extent

    def normalized_to_metric(self, u: Any) -> Any:
        """Normalised grid coordinates ``(..., 3)`` → camera-frame points [m]."""
        u = as_points(u, "u")
        return u * self.half_extent + _const_like(self.center, u)

    def normalized_to_index(self, u: Any) -> Any:
        """Normalised coordinates → continuous voxel index ``(..., 3)`` in (x, y, z) order."""
        u = as_points(u, "u")
        return (u + 1.0) * (self.resolution / 2.0) - 0.5

    def index_to_normalized(self, idx: Any) -> Any:
        """Continuous voxel index (x, y, z) ``(..., 3)`` → normalised coordinates."""
        idx = as_points(idx, "index")
        return (idx + 0.5) * (2.0 / self.resolution) - 1.0

    def metric_to_index(self, points: Any) -> Any:
        """Camera-frame points [m] → continuous voxel index (x, y, z)."""
        return self.normalized_to_index(self.metric_to_normalized(points))

    def index_to_metric(self, idx: Any) -> Any:
        """Continuous voxel index (x, y, z) → camera-frame points [m]."""
        return self.normalized_to_metric(self.index_to_normalized(idx))

    def normalized_to_canonical(self, u: Any) -> Any:
        """Grid-frame directions/points → the object's canonical frame (applies R_gᵀ)."""
        u = as_points(u, "u")
        return u @ _const_like(self.rotation, u)

    def canonical_to_normalized(self, x: Any) -> Any:
        """Canonical-frame directions/points → grid frame (applies R_g)."""
        x = as_points(x, "x")
        return x @ _const_like(self.rotation, x).T

    # ---------------------------------------------------------------- lattices
    def normalized_points(self, as_torch: bool = False) -> Any:
        """Voxel centres in normalised coordinates, shape ``(R, R, R, 3)`` laid out [z, y, x]."""
        return voxel_centers(self.resolution, as_torch=as_torch)

    def metric_points(self) -> np.ndarray:
        """Voxel centres in the camera frame [m], shape ``(R, R, R, 3)`` laid out [z, y, x]."""
        return self.normalized_to_metric(self.normalized_points())

    def contains(self, points: Any, margin_voxels: float = 0.0) -> np.ndarray:
        """Boolean mask of camera-frame points that lie inside Ω shrunk by ``margin_voxels``."""
        u = np.asarray(self.metric_to_normalized(points))
        limit = 1.0 - margin_voxels * self.voxel_size_normalized
        return np.all(np.abs(u) <= limit, axis=-1)

    # ------------------------------------------------------------ (de)serialise
    def to_dict(self) -> dict:
        """JSON-serialisable form (metres, row-major rotation)."""
        return {
            "center": self.center.tolist(),
            "half_extent": self.half_extent,
            "rotation": self.rotation.tolist(),
            "resolution": self.resolution,
        }

    @classmethod
    def from_dict(cls, data: dict) -> GridPlacement:
        """Inverse of :meth:`to_dict`; unknown keys are rejected."""
        unknown = set(data) - {"center", "half_extent", "rotation", "resolution"}
        if unknown:
            raise ValueError(f"unknown GridPlacement keys: {sorted(unknown)}")
        return cls(
            center=data["center"],
            half_extent=data["half_extent"],
            rotation=data.get("rotation", np.eye(3)),
            resolution=data.get("resolution", DEFAULT_RESOLUTION),
        )

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, GridPlacement):
            return NotImplemented
        return (
            self.resolution == other.resolution
            and self.half_extent == other.half_extent
            and np.array_equal(self.center, other.center)
            and np.array_equal(self.rotation, other.rotation)
        )

    __hash__ = None  # mutable-looking numpy fields: equality only


def voxel_centers(resolution: int = DEFAULT_RESOLUTION, as_torch: bool = False) -> Any:
    """Normalised voxel centres, ``(R, R, R, 3)`` in [z, y, x] layout, last axis (x, y, z)."""
    if int(resolution) != resolution or resolution < 2:
        raise ValueError(f"resolution must be an integer ≥ 2, got {resolution}")
    c = (np.arange(resolution, dtype=np.float64) + 0.5) * (2.0 / resolution) - 1.0
    zz, yy, xx = np.meshgrid(c, c, c, indexing="ij")
    pts = np.stack([xx, yy, zz], axis=-1)
    return torch.from_numpy(pts.astype(np.float32)) if as_torch else pts
