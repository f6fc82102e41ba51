"""Input noise of the robustness runs: magnitudes, determinism, clean inputs left alone."""

from dataclasses import replace

import numpy as np
import pytest

from physgen_ros.data.samples import sample_observation
from physgen_ros.eval.noise import NoiseSpec, noise_rng, perturb_mask, perturb_observation
from physgen_ros.eval.predict import HandCache, predict_baseline
from physgen_ros.geometry.grid import GridPlacement


@pytest.fixture(scope="module")
def obs(grasp_sample):
    _, _, arrays, meta = grasp_sample
    return sample_observation(arrays, meta)


def test_noise_specs_are_validated():
    assert NoiseSpec.from_dict({"name": "m", "kind": "mask", "magnitude": 2}).unit == "px"
    for bad in (
        {"name": "x", "kind": "depth", "magnitude": 1.0},
        {"name": "x", "kind": "tactile", "magnitude": 0.0},
        {"name": "clean", "kind": "tactile", "magnitude": 0.003},
        {"name": "x", "kind": "mask", "magnitude": 1.5},
        {"name": "x", "kind": "mask", "magnitude": 2, "extra": 1},
    ):
        with pytest.raises(ValueError):
            NoiseSpec.from_dict(bad)


def test_noise_is_deterministic_per_sample_and_seed(obs):
    spec = NoiseSpec("tactile_3mm", "tactile", 0.003)
    before = obs.contact_points.copy()
    a, _ = perturb_observation(obs, spec, noise_rng(spec, 3, 42))
    b, _ = perturb_observation(obs, spec, noise_rng(spec, 3, 42))
    c, _ = perturb_observation(obs, spec, noise_rng(spec, 3, 43))
    d, _ = perturb_observation(obs, spec, noise_rng(spec, 4, 42))
    np.testing.assert_array_equal(a.contact_points, b.contact_points)
    assert not np.array_equal(a.contact_points, c.contact_points)
    assert not np.array_equal(a.contact_points, d.contact_points)
    np.testing.assert_array_equal(obs.contact_points, before)  # the clean input is untouched
    # another setting's name gives another stream, whatever the order in the config
    other = NoiseSpec("tactile_5mm", "tactile", 0.003)
    e, _ = perturb_observation(obs, other, noise_rng(other, 3, 42))
    assert not np.array_equal(a.contact_points, e.contact_points)


def test_tactile_noise_has_the_given_std(obs):
    spec = NoiseSpec("t", "tactile", 0.003)
    many = replace(obs, contact_points=np.tile([0.0, 0.0, 0.4], (4000, 1)))
    noisy, draw = perturb_observation(many, spec, noise_rng(spec, 0, 0))
    delta = noisy.contact_points - many.contact_points
    assert draw["contacts"] == 4000
    assert delta.std(axis=0) == pytest.approx([0.003] * 3, rel=0.05)
    assert abs(delta.mean()) < 2e-4
    np.testing.assert_array_equal(noisy.camera_T_root, obs.camera_T_root)


def test_hand_eye_noise_is_a_translation_of_the_exact_norm(obs):
    spec = NoiseSpec("he", "hand_eye", 0.005)
    directions = []
    for seed in range(20):
        noisy, draw = perturb_observation(obs, spec, noise_rng(spec, 0, seed))
        t = noisy.camera_T_root[:3, 3] - obs.camera_T_root[:3, 3]
        assert np.linalg.norm(t) == pytest.approx(0.005, abs=1e-12)
        np.testing.assert_allclose(t, draw["offset_m"], atol=1e-15)
        # no rotation; the FK-derived contacts move with the hand
        np.testing.assert_array_equal(noisy.camera_T_root[:3, :3], obs.camera_T_root[:3, :3])
        np.testing.assert_allclose(
            noisy.contact_points - obs.contact_points,
            np.broadcast_to(t, obs.contact_points.shape),
            atol=1e-12,
        )
        np.testing.assert_array_equal(noisy.object_mask, obs.object_mask)
        directions.append(t / 0.005)
    assert np.linalg.norm(np.mean(directions, axis=0)) < 0.6  # not one fixed direction


def test_mask_noise_erodes_or_dilates_and_shifts():
    mask = np.zeros((60, 80), bool)
    mask[20:40, 25:55] = True
    ops, areas = set(), {"erode": [], "dilate": []}
    for seed in range(16):
        noisy, draw = perturb_mask(mask, 2, np.random.default_rng(seed))
        dx, dy = draw["shift_px"]
        assert abs(dx) <= 2 and abs(dy) <= 2
        ops.add(draw["op"])
        areas[draw["op"]].append(noisy.sum())
        # the shift is exact: undo it and compare with the plain morphology
        back = np.roll(noisy, (-dy, -dx), axis=(0, 1))
        rows, cols = np.nonzero(back)
        if draw["op"] == "erode":
            assert (rows.min(), rows.max(), cols.min(), cols.max()) == (22, 37, 27, 52)
        else:
            assert (rows.min(), rows.max(), cols.min(), cols.max()) == (18, 41, 23, 56)
    assert ops == {"erode", "dilate"}
    assert max(areas["erode"]) < mask.sum() < min(areas["dilate"])
    a, _ = perturb_mask(mask, 2, np.random.default_rng(5))
    b, _ = perturb_mask(mask, 2, np.random.default_rng(5))
    np.testing.assert_array_equal(a, b)


def test_the_baseline_sees_the_same_noise(grasp_sample, obs):
    hand, _, arrays, meta = grasp_sample
    hands = HandCache()
    clean = predict_baseline(obs, arrays, meta, hands)
    np.testing.assert_array_equal(clean.true_hand_sdf, arrays["hand_sdf"].astype(np.float32))
    spec = NoiseSpec("he", "hand_eye", 0.01)
    noisy_obs, _ = perturb_observation(obs, spec, noise_rng(spec, 0, 0))
    noisy = predict_baseline(noisy_obs, arrays, meta, hands)
    assert not np.array_equal(noisy.sdf, clean.sdf)
    # its prediction carves the hand posed with the noisy camera_T_root; the truth stays clean
    placement = GridPlacement.from_dict(meta["placement"])
    hand_noisy = hand.posed_sdf_numpy(meta["joints"], placement, noisy_obs.camera_T_root)
    assert ((noisy.sdf < 0) & (hand_noisy < -0.05)).sum() == 0
    np.testing.assert_array_equal(noisy.true_hand_sdf, clean.true_hand_sdf)
