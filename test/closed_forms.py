"""Closed-form silhouettes shared by the geometry tests (importable from any test:
``test/conftest.py`` puts this folder on ``sys.path``)."""

import numpy as np

from physgen_ros.geometry.camera import Intrinsics
from physgen_ros.geometry.render import look_at


def sphere_mask(intr: Intrinsics, centre: np.ndarray, radius: float) -> np.ndarray:
    """Pixels whose ray through the pixel centre meets the sphere (closed form)."""
    rays = intr.pixel_rays()
    d = rays / np.linalg.norm(rays, axis=-1, keepdims=True)
    along = d @ centre
    return np.linalg.norm(centre) ** 2 - along**2 <= radius**2


def camera_looking_at_origin(eye) -> np.ndarray:
    """``camera_T_root`` of a camera at ``eye`` (root frame, m) looking at the root's origin,
    z up."""
    return np.linalg.inv(look_at(np.asarray(eye, float), np.zeros(3), up=(0.0, 0.0, 1.0)))
