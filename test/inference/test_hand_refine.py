"""Hand-pose refinement against closed forms: a known offset is recovered, resampling is exact."""

import itertools

import numpy as np
import pytest
import torch

from physgen_ros.geometry.grid import GridPlacement, voxel_centers
from physgen_ros.inference.hand_refine import HandPoseRefiner, HandRefineConfig, sample_grid

R = 32
PLACE = GridPlacement(center=np.array([0.02, -0.01, 0.4]), half_extent=0.1, resolution=R)


def sphere(radius, center=(0.0, 0.0, 0.0)):
    pts = voxel_centers(R)
    d = np.linalg.norm(pts - np.asarray(center), axis=-1) - radius
    return torch.from_numpy(d.astype(np.float32))[None, None]


def surface_points(radius, n=40, seed=0):
    """Points on a cap (x > 0) of a sphere about the grid centre, camera frame [m]."""
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(n, 3))
    v[:, 0] = np.abs(v[:, 0]) + 0.5
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return PLACE.normalized_to_metric(radius * v)


def test_sample_grid_is_trilinear_on_a_linear_field():
    pts = voxel_centers(R)
    field = torch.from_numpy(pts[..., 0] * 0.7 - pts[..., 2] * 0.2).float()[None, None]
    q = torch.tensor([[0.1, 0.2, -0.3], [-0.5, 0.0, 0.25]])
    got = sample_grid(field, q)[0]
    np.testing.assert_allclose(got.numpy(), 0.7 * q[:, 0] - 0.2 * q[:, 2], atol=1e-5)


def test_recovers_a_contact_offset():
    obj = sphere(0.3)
    offset_m = np.array([0.004, 0.0, 0.0])  # 4 mm calibration error along camera x
    contacts = surface_points(0.3) + offset_m
    hand = sphere(0.05, center=(0.8, 0.8, 0.8))  # far from the object: no NI term
    cfg = HandRefineConfig(enabled=True, translation_step_m=0.001, rotation_step_rad=0.0)
    ref = HandPoseRefiner(hand, contacts, PLACE, cfg, lambda_ni=1.0, lambda_c=1.0)
    e0 = float(ref.energy(obj))
    for i in range(30):
        ref.step(obj, i / 30)
    rep = ref.report()
    assert rep["energy_end"] < 0.25 * e0
    np.testing.assert_allclose(rep["translation_m"], -offset_m, atol=0.0012)
    # the corrected contacts lie on the sphere again (within a fraction of a voxel)
    moved = PLACE.metric_to_normalized(ref.contacts_moved_m())
    assert np.abs(np.linalg.norm(moved, axis=1) - 0.3).max() < 0.5 * 2 / R


def test_bounds_hold_and_a_bad_step_is_not_taken():
    obj = sphere(0.3)
    contacts = surface_points(0.3) + np.array([0.05, 0.0, 0.0])  # 5 cm off: beyond the bound
    cfg = HandRefineConfig(enabled=True, max_translation_m=0.01, translation_step_m=0.004)
    ref = HandPoseRefiner(sphere(0.05, (0.8, 0.8, 0.8)), contacts, PLACE, cfg)
    energies = []
    for i in range(20):
        ref.step(obj, i / 20)
        energies.append(ref.energy_last)
    rep = ref.report()
    assert rep["translation_mm"] <= 10.0 + 1e-6
    assert rep["rotation_deg"] <= np.degrees(cfg.max_rotation_rad) + 1e-6
    assert all(b <= a + 1e-12 for a, b in itertools.pairwise(energies))


def test_interpenetration_pushes_the_hand_out():
    obj = sphere(0.3)
    hand = sphere(0.1, center=(0.3, 0.0, 0.0))  # a fingertip sunk 1 cm (0.1) into the object
    cfg = HandRefineConfig(enabled=True, max_translation_m=0.02, translation_step_m=0.002)
    ref = HandPoseRefiner(hand, np.zeros((0, 3)), PLACE, cfg)
    for i in range(20):
        ref.step(obj, i / 20)
    t = np.asarray(ref.report()["translation_m"])
    assert t[0] > 0.006  # moved away from the object along +x
    assert np.abs(t[1:]).max() < 0.5 * t[0]
    assert ref.report()["energy_end"] < 0.3 * ref.report()["energy_start"]


def test_moved_hand_sdf_and_correction_are_consistent():
    hand = sphere(0.2, center=(0.1, 0.0, 0.0))
    ref = HandPoseRefiner(hand, surface_points(0.3, 5), PLACE, HandRefineConfig(enabled=True))
    ref.xi = torch.tensor([0.05, -0.02, 0.0, 0.0, 0.0, 0.3], dtype=torch.float64)
    moved = ref.hand_sdf_moved()
    # closed form: the sphere's centre goes to R c + t
    rz = np.array([[np.cos(0.3), -np.sin(0.3), 0], [np.sin(0.3), np.cos(0.3), 0], [0, 0, 1]])
    c = rz @ np.array([0.1, 0.0, 0.0]) + np.array([0.05, -0.02, 0.0])
    expected = sphere(0.2, center=c)
    band = expected.abs() < 0.15
    assert (moved - expected).abs()[band].max() < 0.01
    # the camera-frame correction moves a point as the grid motion does
    p = PLACE.normalized_to_metric(np.array([0.3, -0.2, 0.1]))
    q = ref.correction() @ np.append(p, 1.0)
    u = rz @ np.array([0.3, -0.2, 0.1]) + np.array([0.05, -0.02, 0.0])
    np.testing.assert_allclose(q[:3], PLACE.normalized_to_metric(u), atol=1e-9)
    with pytest.raises(ValueError, match="bounds"):
        HandRefineConfig(max_translation_m=-1.0)
