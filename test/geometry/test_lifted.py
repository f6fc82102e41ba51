"""Lifted mask evidence against closed forms: a sphere's silhouette cone, a voxel behind the
hand, voxels outside the image, the depth-prior band of a square silhouette."""

import numpy as np
import pytest
from closed_forms import sphere_mask

from physgen_ros.geometry.camera import Intrinsics
from physgen_ros.geometry.grid import GridPlacement
from physgen_ros.geometry.lifted import (
    LIFTED_CHANNELS,
    PIXEL_FREE,
    PIXEL_HIDDEN,
    PIXEL_VISIBLE,
    depth_anchor,
    depth_prior_band,
    lifted_evidence,
)

INTR = Intrinsics.from_fov(160, 120, 60.0)
CENTRE = np.array([0.01, -0.005, 0.4])
RADIUS = 0.05


def _cone_angle(points: np.ndarray) -> np.ndarray:
    """Angle between each point's ray and the ray to the sphere centre [rad]."""
    c = CENTRE / np.linalg.norm(CENTRE)
    p = points / np.linalg.norm(points, axis=-1, keepdims=True)
    return np.arccos(np.clip(p @ c, -1.0, 1.0))


def test_a_spheres_silhouette_lifts_to_its_viewing_cone():
    placement = GridPlacement(CENTRE, 0.08, np.eye(3), 32)
    lifted = lifted_evidence(sphere_mask(INTR, CENTRE, RADIUS), None, INTR, placement)
    assert lifted.shape == (4, 32, 32, 32) and lifted.dtype == np.float32
    pts = placement.metric_points()
    half_angle = np.arcsin(RADIUS / np.linalg.norm(CENTRE))
    angle = _cone_angle(pts)
    # away from the cone's boundary by more than a pixel's angle (nearest-pixel lookup)
    pixel = 1.0 / INTR.fx
    inside_cone, outside_cone = angle < half_angle - pixel, angle > half_angle + pixel
    assert inside_cone.sum() > 1000 and outside_cone.sum() > 1000
    visible, hidden, free, outside = lifted
    assert (visible[inside_cone] == 1).all() and (visible[outside_cone] == 0).all()
    assert (free[inside_cone] == 0).all() and (free[outside_cone] == 1).all()
    assert (hidden == 0).all() and (outside == 0).all()  # no hand; the grid is in view
    # the cone is a cone, not a sphere: the whole depth column behind a visible pixel
    assert visible[:, 16, 16].all()


def test_a_voxel_behind_the_hand_is_hidden_and_one_outside_the_hull_has_no_evidence():
    placement = GridPlacement(CENTRE, 0.08, np.eye(3), 32)
    sphere = sphere_mask(INTR, CENTRE, RADIUS)
    u0 = INTR.project(CENTRE)[0]
    hand = np.zeros_like(sphere)
    hand[:, int(u0) - 3 : int(u0) + 4] = True  # a finger across the sphere, top to bottom
    mo = sphere & ~hand
    lifted = lifted_evidence(mo, hand, INTR, placement)

    def at(point: np.ndarray) -> np.ndarray:
        idx = np.round(placement.metric_to_index(point[None])[0]).astype(int)
        return lifted[:, idx[2], idx[1], idx[0]]

    # the sphere centre's ray runs through the band, inside the hull of what is visible
    behind = CENTRE + np.array([0.0, 0.0, 0.03])
    assert at(behind).tolist() == [0, 1, 0, 0]
    # in the band below the sphere: hand outside the hull of M_o, no channel
    below = CENTRE + np.array([0.0, 0.07, 0.0])
    assert at(below).tolist() == [0, 0, 0, 0]
    left = CENTRE + np.array([-0.03, 0.0, 0.0])  # left of the band, on the sphere
    assert at(left).tolist() == [1, 0, 0, 0]
    assert at(CENTRE + np.array([-0.07, 0.0, 0.0])).tolist() == [0, 0, 1, 0]
    # the hand's own pixels never count as object, even where a mask says both
    both = lifted_evidence(sphere, hand, INTR, placement)
    assert np.array_equal(both[0], lifted_evidence(sphere, None, INTR, placement)[0])
    assert (lifted.sum(0) <= 1).all()


def test_voxels_outside_the_image_or_behind_the_camera_are_outside():
    # a grid from 0.1 m behind the camera to 0.5 m in front, 1.2 m wide: much of it is out
    placement = GridPlacement(np.array([0.0, 0.0, 0.2]), 0.3, np.eye(3), 24)
    mo = np.zeros((INTR.height, INTR.width), bool)
    mo[50:70, 70:90] = True
    lifted = lifted_evidence(mo, None, INTR, placement)
    pts = placement.metric_points()
    z = pts[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = INTR.fx * pts[..., 0] / z + INTR.cx
        v = INTR.fy * pts[..., 1] / z + INTR.cy
    margin = 1.0  # pixels, for the rounding at the image border
    in_view = (z > 1e-3) & (u > -0.5 + margin) & (u < INTR.width - 0.5 - margin)
    in_view &= (v > -0.5 + margin) & (v < INTR.height - 0.5 - margin)
    out_view = (z <= 1e-3) | (u < -0.5 - margin) | (u > INTR.width - 0.5 + margin)
    out_view |= (v < -0.5 - margin) | (v > INTR.height - 0.5 + margin)
    assert (lifted[3][out_view] == 1).all() and (lifted[3][in_view] == 0).all()
    assert (lifted[:3].sum(0)[in_view] == 1).all() and (lifted[:3][:, out_view] == 0).all()
    assert (z <= 0).sum() > 0 and (lifted[3][z <= 0] == 1).all()


def test_bad_masks_are_refused():
    placement = GridPlacement(CENTRE, 0.08, np.eye(3), 16)
    good = np.zeros((INTR.height, INTR.width), bool)
    with pytest.raises(ValueError, match="object mask"):
        lifted_evidence(np.zeros((10, 10)), None, INTR, placement)
    with pytest.raises(ValueError, match="hand mask"):
        lifted_evidence(good, np.zeros((10, 10)), INTR, placement)
    assert len(LIFTED_CHANNELS) == 4


def test_the_depth_prior_is_a_slab_as_deep_as_the_silhouette_is_wide():
    # a 20-px-wide, 12-px-tall object region (visible + hidden pixels) and an anchor at
    # z_c = 0.4 m: the band is |z - z_c| <= 0.5 * 20 / fx * z_c, whatever x and y are
    classes = np.full((INTR.height, INTR.width), PIXEL_FREE, np.uint8)
    classes[50:62, 70:85] = PIXEL_VISIBLE
    classes[50:62, 85:90] = PIXEL_HIDDEN
    anchor = np.array([[0.0, 0.0, 0.38], [0.01, 0.0, 0.42]])
    placement = GridPlacement(CENTRE, 0.08, np.eye(3), 32)
    band = depth_prior_band(classes, INTR, placement, anchor)
    z = placement.metric_points()[..., 2]
    half = 0.5 * 20 / INTR.fx * 0.4
    assert band.shape == (32, 32, 32) and band.dtype == bool
    np.testing.assert_array_equal(band, np.abs(z - 0.4) <= half)
    assert 0 < band.sum() < band.size  # the grid reaches past the slab on both sides
    # depth_ratio scales it; the hand outside the hull adds no width
    np.testing.assert_array_equal(depth_prior_band(classes, INTR, placement, anchor, 2.0),
                                  np.abs(z - 0.4) <= 2 * half)


def test_the_depth_anchor_is_the_contacts_else_the_fingertips():
    contacts, tips = np.array([[0.0, 0.0, 0.4]]), np.array([[0.0, 0.0, 0.5], [0, 0, 0.6]])
    np.testing.assert_array_equal(depth_anchor(contacts, tips), contacts)
    np.testing.assert_array_equal(depth_anchor(np.zeros((0, 3)), tips), tips)
    np.testing.assert_array_equal(depth_anchor(None, tips), tips)
    with pytest.raises(ValueError, match="neither"):
        depth_anchor(np.zeros((0, 3)), None)
    with pytest.raises(ValueError, match="behind the camera"):
        depth_anchor(np.array([[0.0, 0.0, -0.3]]))
    with pytest.raises(ValueError, match="non-finite"):
        depth_anchor(np.array([[0.0, np.nan, 0.3]]))


def test_with_an_anchor_the_lifted_volume_gains_the_depth_prior_channel():
    placement = GridPlacement(CENTRE, 0.08, np.eye(3), 32)
    sphere = sphere_mask(INTR, CENTRE, RADIUS)
    four = lifted_evidence(sphere, None, INTR, placement)
    five = lifted_evidence(sphere, None, INTR, placement, anchor=CENTRE[None])
    assert five.shape == (5, 32, 32, 32) and five.dtype == np.float32
    np.testing.assert_array_equal(five[:4], four)
    # the sphere's silhouette, back-projected at its centre's depth, is about its diameter
    z = placement.metric_points()[..., 2]
    inside = np.abs(z - CENTRE[2]) < RADIUS * 0.9
    outside = np.abs(z - CENTRE[2]) > RADIUS * 1.15
    assert (five[4][inside] == 1).all() and (five[4][outside] == 0).all()
    with pytest.raises(ValueError, match="empty"):
        lifted_evidence(np.zeros_like(sphere), None, INTR, placement, anchor=CENTRE[None])
