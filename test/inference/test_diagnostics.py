"""The physical diagnostics against closed forms: overlapping boxes, a plane."""

import numpy as np
import pytest

from physgen_ros.geometry.grid import GridPlacement
from physgen_ros.inference.diagnostics import (
    contact_residuals_mm,
    interpenetration_volume_cm3,
    mean_contact_residual_mm,
)

CENTER = np.array([0.02, -0.01, 0.40])  # a hand-held object ~40 cm in front of the camera
PLACEMENT = GridPlacement(center=CENTER, half_extent=0.08, resolution=64)  # voxel 2.5 mm


def box_sdf(lo, hi, placement=PLACEMENT):
    """Exact SDF of an axis-aligned box [m] on the placement's voxel centres, grid units."""
    p = placement.metric_points()
    c, h = (np.asarray(lo) + hi) / 2, (np.asarray(hi) - lo) / 2
    q = np.abs(p - c) - h
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
    return placement.metres_to_sdf(outside + np.minimum(q.max(axis=-1), 0.0))


def test_interpenetration_volume_of_overlapping_boxes():
    # Faces on voxel faces (multiples of 2.5 mm from the grid corner): the count is exact.
    lo_a, hi_a = CENTER + [-0.04, -0.03, -0.02], CENTER + [0.02, 0.03, 0.02]
    lo_b, hi_b = CENTER + [0.0, -0.01, -0.01], CENTER + [0.05, 0.04, 0.04]
    obj, hand = box_sdf(lo_a, hi_a), box_sdf(lo_b, hi_b)
    overlap_cm3 = 0.02 * 0.04 * 0.03 * 1e6  # 24 cm³
    assert interpenetration_volume_cm3(obj, hand, PLACEMENT) == pytest.approx(overlap_cm3)
    # Sub-voxel samples see the trilinear SDF, which rounds the box edges a little.
    assert interpenetration_volume_cm3(obj, hand, PLACEMENT, supersample=2) == pytest.approx(
        overlap_cm3, rel=1e-3
    )
    # Off-lattice faces: supersampling with trilinear SDFs approaches the analytic volume.
    shift = np.array([0.0011, 0.0007, -0.0013])
    hand = box_sdf(lo_b + shift, hi_b + shift)
    size = np.minimum(hi_a, hi_b + shift) - np.maximum(lo_a, lo_b + shift)
    exact = float(np.prod(size)) * 1e6
    err_1 = abs(interpenetration_volume_cm3(obj, hand, PLACEMENT) - exact)
    err_4 = abs(interpenetration_volume_cm3(obj, hand, PLACEMENT, supersample=4) - exact)
    assert err_4 < 0.03 * exact and err_4 < err_1
    # Apart: nothing.
    far = box_sdf(CENTER + [0.05, 0.05, 0.05], CENTER + [0.07, 0.07, 0.07])
    assert interpenetration_volume_cm3(obj, far, PLACEMENT) == 0.0
    with pytest.raises(ValueError, match="resolution"):
        interpenetration_volume_cm3(obj[:32, :32, :32], far[:32, :32, :32], PLACEMENT)
    with pytest.raises(ValueError, match="supersample"):
        interpenetration_volume_cm3(obj, far, PLACEMENT, supersample=0)


def test_contact_residual_against_a_plane():
    # Plane y = c_y + 0.2 · half-extent: S(u) = u_y − 0.2, linear, so trilinear is exact.
    u = PLACEMENT.normalized_points()
    plane = (u[..., 1] - 0.2).astype(np.float32)
    rng = np.random.default_rng(4)
    contacts = PLACEMENT.normalized_to_metric(rng.uniform(-0.9, 0.9, size=(20, 3)))
    expected = np.abs(contacts[:, 1] - (CENTER[1] + 0.2 * 0.08)) * 1000.0
    assert contact_residuals_mm(plane, contacts, PLACEMENT) == pytest.approx(expected, abs=1e-4)
    assert mean_contact_residual_mm(plane, contacts, PLACEMENT) == pytest.approx(
        expected.mean(), abs=1e-4
    )
    with pytest.raises(ValueError, match="outside"):
        contact_residuals_mm(plane, CENTER + [[0.0, 0.0, 0.2]], PLACEMENT)
    with pytest.raises(ValueError, match="at least 1"):
        contact_residuals_mm(plane, np.zeros((0, 3)), PLACEMENT)
