"""Closed-form silhouettes shared by the geometry tests (importable from any test:
``test/conftest.py`` puts this folder on ``sys.path``)."""

import numpy as np

from physgen_ros.geometry.camera import Intrinsics


def sphere_mask(intr: Intrinsics, centre: np.ndarray, radius: float) -> np.ndarray:
    """Pixels whose ray through the pixel centre meets the sphere (closed form)."""
    rays = intr.pixel_rays()
    d = rays / np.linalg.norm(rays, axis=-1, keepdims=True)
    along = d @ centre
    return np.linalg.norm(centre) ** 2 - along**2 <= radius**2
