"""Grid placement: exact inverse transforms, voxel convention, canonicalisation, augmentation."""

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from physgen_ros.geometry.grid import GridPlacement, voxel_centers
from physgen_ros.geometry.placement import canonical_placement, sample_similarity, usable_limit


@pytest.fixture
def placement():
    rot = Rotation.from_euler("xyz", [0.3, -0.7, 1.1]).as_matrix()
    return GridPlacement(center=[0.05, -0.02, 0.45], half_extent=0.12, rotation=rot)


def test_transforms_are_exact_inverses_numpy(placement):
    rng = np.random.default_rng(0)
    p = rng.normal(size=(100, 3)) * 0.1 + placement.center
    np.testing.assert_allclose(placement.normalized_to_metric(placement.metric_to_normalized(p)), p)
    np.testing.assert_allclose(placement.index_to_metric(placement.metric_to_index(p)), p)
    u = rng.uniform(-1, 1, size=(7, 5, 3))
    np.testing.assert_allclose(placement.index_to_normalized(placement.normalized_to_index(u)), u)
    np.testing.assert_allclose(
        placement.normalized_to_canonical(placement.canonical_to_normalized(u)), u, atol=1e-12
    )


def test_transforms_torch_match_numpy_and_carry_gradients(placement):
    p = torch.tensor([[0.1, 0.0, 0.5], [0.0, -0.1, 0.4]], dtype=torch.float64, requires_grad=True)
    idx = placement.metric_to_index(p)
    assert isinstance(idx, torch.Tensor) and idx.dtype == torch.float64
    np.testing.assert_allclose(idx.detach().numpy(), placement.metric_to_index(p.detach().numpy()))
    idx.sum().backward()
    # d index / d metre = R / (2 half_extent) on every axis
    np.testing.assert_allclose(p.grad.numpy(), np.full((2, 3), 64 / (2 * 0.12)))


def test_voxel_centres_are_cell_centred_and_zyx():
    res = 8
    pts = voxel_centers(res)
    assert pts.shape == (res, res, res, 3)
    np.testing.assert_allclose(pts[0, 0, 0], [-1 + 1 / res] * 3)
    np.testing.assert_allclose(pts[-1, -1, -1], [1 - 1 / res] * 3)
    # [z, y, x] layout with (x, y, z) in the last axis
    np.testing.assert_allclose(pts[2, 3, 5], (np.array([5, 3, 2]) + 0.5) * 2 / res - 1)
    g = GridPlacement(center=[0, 0, 1], half_extent=0.5, resolution=res)
    np.testing.assert_allclose(g.normalized_to_index(pts[2, 3, 5]), [5, 3, 2])
    assert g.voxel_size == pytest.approx(1.0 / res)


def test_metric_points_and_contains(placement):
    pts = placement.metric_points()
    assert pts.shape == (64, 64, 64, 3)
    assert placement.contains(pts).all()
    assert not placement.contains(placement.center + [0.2, 0, 0])
    edge = placement.center + [0.119, 0, 0]
    assert placement.contains(edge) and not placement.contains(edge, margin_voxels=2)


def test_to_dict_round_trip(placement):
    again = GridPlacement.from_dict(placement.to_dict())
    assert again == placement
    with pytest.raises(ValueError, match="unknown GridPlacement keys"):
        GridPlacement.from_dict({**placement.to_dict(), "scale": 1})


def test_canonical_placement_padding_and_centring():
    rng = np.random.default_rng(1)
    scene = rng.uniform([-0.1, -0.05, 0.3], [0.08, 0.09, 0.55], size=(500, 3))
    tips = rng.uniform([-0.02, 0, 0.38], [0.02, 0.03, 0.42], size=(5, 3))
    g = canonical_placement(scene, tips, resolution=64, padding_voxels=2)
    u = g.metric_to_normalized(scene)
    # the farthest point sits exactly p = 2 voxels from the boundary
    assert np.abs(u).max() == pytest.approx(1 - 2 * 2 / 64)
    # the scene's x–y bounding box is centred; the fingertip centroid is centred along z
    np.testing.assert_allclose((u[:, :2].min(0) + u[:, :2].max(0)) / 2, 0, atol=1e-12)
    assert g.metric_to_normalized(tips)[:, 2].mean() == pytest.approx(0, abs=1e-12)


def test_sample_similarity_keeps_surface_inside_and_is_deterministic():
    rng_pts = np.random.default_rng(2)
    pts = rng_pts.uniform(-0.9, 0.9, size=(300, 3)) * [1.0, 0.4, 0.7]
    rot = Rotation.from_euler("zyx", [0.4, 0.9, -0.3]).as_matrix()
    limit = usable_limit(64, 2)
    for seed in range(20):
        s, t = sample_similarity(np.random.default_rng(seed), pts, rot)
        s2, t2 = sample_similarity(np.random.default_rng(seed), pts, rot)
        assert s == s2 and np.array_equal(t, t2)
        assert 0 < s <= 1.0
        posed = s * pts @ rot.T + t
        assert np.abs(posed).max() <= limit + 1e-9
        # centred along z
        assert posed[:, 2].min() + posed[:, 2].max() == pytest.approx(0, abs=1e-9)
    # a large object gets its scale clipped below the sampling range
    big = np.array([[-1.0, -1, -1], [1, 1, 1]])
    s, _ = sample_similarity(np.random.default_rng(0), big, np.eye(3), scale_range=(0.95, 1.0))
    assert s == pytest.approx(limit)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"center": [0, 0, 1], "half_extent": 0.0}, "half_extent must be a positive"),
        ({"center": [0, 0, 1], "half_extent": -1.0}, "half_extent must be a positive"),
        ({"center": [0, np.nan, 1], "half_extent": 0.1}, "center contains NaN"),
        ({"center": [0, 1], "half_extent": 0.1}, r"center must have shape \(3,\)"),
        ({"center": [0, 0, 1], "half_extent": 0.1, "rotation": np.eye(2)}, "3x3"),
        ({"center": [0, 0, 1], "half_extent": 0.1, "rotation": 2 * np.eye(3)}, "not a proper"),
        ({"center": [0, 0, 1], "half_extent": 0.1, "resolution": 1}, "resolution"),
    ],
)
def test_bad_placement_raises(kwargs, message):
    with pytest.raises(ValueError, match=message):
        GridPlacement(**kwargs)


def test_bad_points_raise(placement):
    with pytest.raises(ValueError, match=r"shape \(\.\.\., 3\)"):
        placement.metric_to_normalized(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="NaN"):
        placement.metric_to_normalized([np.nan, 0, 0])
    with pytest.raises(ValueError, match="NaN"):
        placement.metric_to_index(torch.tensor([0.0, float("inf"), 0.0]))
    with pytest.raises(ValueError, match="empty"):
        canonical_placement(np.zeros((0, 3)), np.zeros((1, 3)))
    with pytest.raises(ValueError, match="no extent"):
        canonical_placement(np.ones((4, 3)), np.ones((1, 3)))
    with pytest.raises(ValueError, match="no room"):
        usable_limit(64, 32)
