"""Geometric baseline: occupancy → SDF closed form, carving, hand removal, contacts kept."""

import numpy as np
import pytest
import trimesh

from physgen_ros.eval.baseline import geometric_baseline, occupancy_to_sdf
from physgen_ros.geometry.camera import Intrinsics
from physgen_ros.geometry.grid import GridPlacement
from physgen_ros.geometry.render import SceneItem, render


def test_occupancy_to_sdf_of_a_box():
    occ = np.zeros((32, 32, 32), bool)
    occ[8:24, 8:24, 8:24] = True
    sdf = occupancy_to_sdf(occ)
    assert np.array_equal(sdf < 0, occ)
    # the zero level lies half a voxel outside the outermost occupied centres
    v = 2 / 32
    assert sdf[16, 16, 7] == pytest.approx(0.5 * v) and sdf[16, 16, 8] == pytest.approx(-0.5 * v)
    assert occupancy_to_sdf(np.zeros((8, 8, 8), bool)).min() > 0


@pytest.fixture(scope="module")
def scene():
    intr = Intrinsics.from_fov(160, 120, 60.0)
    sphere = trimesh.creation.icosphere(4, radius=0.04)
    centre = np.array([0.0, 0.0, 0.4])
    pose = np.eye(4)
    pose[:3, 3] = centre
    shot = render(intr, [SceneItem(sphere, pose, "object")])
    placement = GridPlacement(center=centre, half_extent=0.08, resolution=64)
    return intr, shot, placement, centre


def test_baseline_recovers_a_sphere_and_respects_hand_and_contacts(scene):
    intr, shot, placement, centre = scene
    pts = placement.metric_points()
    no_hand = np.ones((64, 64, 64), np.float32)
    contact = centre + [0.04, 0.0, 0.0]
    sdf = geometric_baseline(
        shot.object_mask,
        np.zeros_like(shot.object_mask),
        intr,
        placement,
        no_hand,
        contact[None],
        contact[None],
    )
    truth = np.linalg.norm(pts - centre, axis=-1) < 0.04
    pred = sdf < 0
    iou = (pred & truth).sum() / (pred | truth).sum()
    assert iou > 0.5  # a cylinder-like hull around a sphere
    ix, iy, iz = np.round(placement.metric_to_index(contact)).astype(int)
    assert sdf[iz, iy, ix] < 0  # the contact is kept
    # a "hand" filling the left half removes those voxels
    hand = (pts[..., 0] - centre[0]).astype(np.float32)  # negative for x < centre
    carved = geometric_baseline(
        shot.object_mask,
        np.zeros_like(shot.object_mask),
        intr,
        placement,
        hand,
        np.zeros((0, 3)),
        centre[None],
    )
    assert not (carved < 0)[hand < -placement.voxel_size_normalized].any()
    assert (carved < 0).any()


def test_baseline_errors(scene):
    intr, shot, placement, centre = scene
    with pytest.raises(ValueError, match="empty"):
        geometric_baseline(
            np.zeros_like(shot.object_mask),
            shot.hand_mask,
            intr,
            placement,
            np.ones((64,) * 3),
            np.zeros((0, 3)),
            centre[None],
        )
    with pytest.raises(ValueError, match="image size"):
        geometric_baseline(
            shot.object_mask[:-1],
            shot.hand_mask,
            intr,
            placement,
            np.ones((64,) * 3),
            np.zeros((0, 3)),
            centre[None],
        )
