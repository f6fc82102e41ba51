"""Sprite placement: the canvas matches the grid footprint; image and masks stay aligned."""

import numpy as np
import pytest

from physgen_ros.inference.conditioning import (
    build_conditioning,
    fit_sprite,
    footprint_box_px,
    place_mask,
)


def scene(h=120, w=160):
    """A 40 × 20 px object (rows 30:70, cols 50:70) with a 10 px hand band over its top."""
    rgb = np.zeros((h, w, 3), np.uint8)
    obj = np.zeros((h, w), np.uint8)
    hand = np.zeros((h, w), np.uint8)
    obj[30:70, 50:70] = 255
    rgb[30:70, 50:70] = (200, 40, 10)
    hand[25:40, 45:75] = 255
    obj[hand > 0] = 0
    rgb[25:40, 45:75] = (90, 90, 90)
    return rgb, obj, hand


def test_footprint_maps_omega_onto_the_canvas():
    u = np.array([[-1.0, -1.0, 0.3], [1.0, 0.0, -0.2]])
    assert footprint_box_px(u, 128) == (0.0, 0.0, 128.0, 64.0)
    with pytest.raises(ValueError, match="non-empty"):
        footprint_box_px(np.zeros((0, 3)), 128)


def test_fit_sprite_keeps_aspect_and_centres_in_box():
    alpha = np.zeros((100, 100))
    alpha[10:50, 20:40] = 1  # 40 × 20 sprite
    p = fit_sprite(alpha, (10.0, 20.0, 70.0, 60.0), 128)  # 60 wide × 40 high box
    assert p.crop == (10, 50, 20, 40)
    assert p.size == (40, 20)  # height-limited: scale 1
    assert p.offset == (20, 30)  # centred: rows 20..60, cols 30..50
    mask = place_mask(p, alpha)
    rows, cols = np.nonzero(mask)
    assert (rows.min(), rows.max() + 1, cols.min(), cols.max() + 1) == (20, 60, 30, 50)


def test_conditioning_images_are_aligned_and_premultiplied():
    rgb, obj, hand = scene()
    cond = build_conditioning(rgb, obj, hand, (32.0, 16.0, 96.0, 112.0), canvas=128)
    assert cond.image.shape == (128, 128, 3) and cond.object_mask.shape == (128, 128)
    for m in (cond.object_mask, cond.hand_mask):
        assert set(np.unique(m)) <= {0.0, 1.0}
    assert not (cond.object_mask * cond.hand_mask).any()
    # I is black outside the hand ∪ object sprite, I_o is black outside M_o
    union = np.maximum(cond.object_mask, cond.hand_mask)
    assert (cond.image[union == 0] == 0).all()
    assert (cond.visible_image[cond.object_mask == 0] == 0).all()
    # inside the object, away from edges, the colour is the object's (Lanczos keeps flat areas)
    core = (
        (cond.object_mask > 0)
        & np.roll(cond.object_mask > 0, 3, 0)
        & np.roll(cond.object_mask > 0, -3, 0)
    )
    np.testing.assert_allclose(
        cond.visible_image[core].mean(0), [200 / 255, 40 / 255, 10 / 255], atol=0.02
    )
    # the sprite (30 wide × 45 high) fills the box's height (96 px) and is centred in it
    rows, cols = np.nonzero(union)
    assert rows.min() == 16 and rows.max() + 1 == 112
    assert abs(0.5 * (cols.min() + cols.max() + 1) - 64) <= 1


def test_bad_inputs_raise():
    rgb, obj, hand = scene()
    box = (0.0, 0.0, 64.0, 64.0)
    with pytest.raises(ValueError, match="object mask is empty"):
        build_conditioning(rgb, np.zeros_like(obj), hand, box)
    with pytest.raises(ValueError, match="does not match the image"):
        build_conditioning(rgb, obj[:-1], hand, box)
    with pytest.raises(ValueError, match="hand mask shape"):
        build_conditioning(rgb, obj, hand[:, :-1], box)
    with pytest.raises(ValueError, match=r"rgb must be \(H, W, 3\)"):
        build_conditioning(rgb[..., 0], obj, hand, box)
    with pytest.raises(ValueError, match="degenerate"):
        build_conditioning(rgb, obj, hand, (10.0, 10.0, 10.5, 40.0))
