"""Pinhole camera intrinsics in the ROS / OpenCV convention.

The image is expected rectified (``image_rect``): distortion coefficients are carried for
the record but not applied. Pixel ``(u, v)`` = column, row; integer coordinates are pixel
centres (OpenCV and ``sensor_msgs/CameraInfo`` convention), so a point ``(x, y, z)`` in the
camera optical frame projects to ``u = fx·x/z + cx``, ``v = fy·y/z + cy``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of a ``width × height`` image [px]."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion_model: str = "plumb_bob"
    distortion: tuple[float, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        if int(self.width) != self.width or int(self.height) != self.height:
            raise ValueError(f"image size must be integer, got {self.width}×{self.height}")
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"image size must be positive, got {self.width}×{self.height}")
        vals = np.array([self.fx, self.fy, self.cx, self.cy], dtype=np.float64)
        if not np.isfinite(vals).all():
            raise ValueError("intrinsics contain NaN or infinite values")
        if self.fx <= 0 or self.fy <= 0:
            raise ValueError(f"focal lengths must be positive, got fx={self.fx}, fy={self.fy}")
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))
        object.__setattr__(self, "distortion", tuple(float(d) for d in self.distortion))

    @property
    def K(self) -> np.ndarray:
        """The 3 × 3 camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @classmethod
    def from_fov(cls, width: int, height: int, fov_x_deg: float) -> Intrinsics:
        """Square pixels, principal point at the image centre, horizontal field of view."""
        if not 0.0 < fov_x_deg < 180.0:
            raise ValueError(f"field of view must be in (0, 180) degrees, got {fov_x_deg}")
        f = 0.5 * width / np.tan(np.radians(fov_x_deg) / 2)
        return cls(width, height, f, f, (width - 1) / 2, (height - 1) / 2)

    def project(self, points: Any) -> np.ndarray:
        """Camera-frame points ``(..., 3)`` [m] → pixels ``(..., 2)`` (u, v).

        Points at or behind the camera (z ≤ 0) raise ``ValueError``.
        """
        p = np.asarray(points, dtype=np.float64)
        if p.shape[-1:] != (3,):
            raise ValueError(f"points must have shape (..., 3), got {p.shape}")
        if not np.isfinite(p).all():
            raise ValueError("points contain NaN or infinite values")
        if (p[..., 2] <= 0).any():
            raise ValueError("points at or behind the camera (z ≤ 0) cannot be projected")
        return np.stack(
            [self.fx * p[..., 0] / p[..., 2] + self.cx, self.fy * p[..., 1] / p[..., 2] + self.cy],
            axis=-1,
        )

    def pixel_rays(self) -> np.ndarray:
        """Unit-z ray directions ``(height, width, 3)`` through every pixel centre."""
        u, v = np.meshgrid(np.arange(self.width), np.arange(self.height))
        x = (u - self.cx) / self.fx
        y = (v - self.cy) / self.fy
        return np.stack([x, y, np.ones_like(x)], axis=-1)

    def scaled(self, factor: float) -> Intrinsics:
        """Intrinsics of the image resized by ``factor`` (pixel centres kept consistent)."""
        if factor <= 0:
            raise ValueError(f"scale factor must be positive, got {factor}")
        return Intrinsics(
            round(self.width * factor),
            round(self.height * factor),
            self.fx * factor,
            self.fy * factor,
            (self.cx + 0.5) * factor - 0.5,
            (self.cy + 0.5) * factor - 0.5,
            self.distortion_model,
            self.distortion,
        )
