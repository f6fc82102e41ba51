"""Pinhole intrinsics: projection against the closed form, pixel-centre convention."""

import numpy as np
import pytest

from physgen_ros.geometry.camera import Intrinsics


def test_projection_and_rays_are_consistent():
    intr = Intrinsics(64, 48, 50.0, 52.0, 31.5, 23.5)
    p = np.array([[0.1, -0.05, 0.5], [0.0, 0.0, 2.0]])
    uv = intr.project(p)
    np.testing.assert_allclose(uv[0], [50 * 0.2 + 31.5, 52 * -0.1 + 23.5])
    np.testing.assert_allclose(uv[1], [31.5, 23.5])  # optical axis hits (cx, cy)
    rays = intr.pixel_rays()
    assert rays.shape == (48, 64, 3)
    # the ray through pixel centre (u, v) projects back onto (u, v)
    np.testing.assert_allclose(intr.project(rays[10, 20] * 0.7), [20, 10])


def test_from_fov_and_scaled():
    intr = Intrinsics.from_fov(640, 480, 90.0)
    assert intr.fx == pytest.approx(320.0) and intr.cx == pytest.approx(319.5)
    half = intr.scaled(0.5)
    assert (half.width, half.height) == (320, 240)
    assert half.cx == pytest.approx(159.5) and half.fx == pytest.approx(160.0)


def test_bad_intrinsics_raise():
    with pytest.raises(ValueError, match="focal lengths must be positive"):
        Intrinsics(10, 10, 0.0, 1.0, 5, 5)
    with pytest.raises(ValueError, match="NaN"):
        Intrinsics(10, 10, 1.0, 1.0, float("nan"), 5)
    with pytest.raises(ValueError, match="image size must be positive"):
        Intrinsics(0, 10, 1.0, 1.0, 5, 5)
    with pytest.raises(ValueError, match="behind the camera"):
        Intrinsics(10, 10, 1.0, 1.0, 5, 5).project([0.0, 0.0, -1.0])
