"""Pose-consistent conditioning images (paper, supplementary "Image Processing").

The conditioning canvas is a square H × W image that looks at the grid along its z axis:
canvas pixel coordinates are ``(u + 1) / 2 · W`` for normalised grid coordinates ``u`` (x →
columns, y → rows), i.e. ``s_px = W / R`` pixels per voxel. A rendered (or live) image is
turned into the canvas by

1. a tight sprite crop around the alpha (the pixels that belong to the scene),
2. one uniform, aspect-preserving resize that fits the sprite inside the target pixel box —
   the footprint of the posed scene in the grid's x–y plane — with a Lanczos filter,
3. a paste centred in that box,

and the *same* crop, resize (nearest neighbour) and paste for every mask, so image and masks
stay pixel-aligned. The RGB is premultiplied by alpha over black, and the visible-object
image is ``I_o = I ⊙ M_o``.

Which pixels are the sprite: for a clean pretraining render, the object; for a grasp scene or a
live observation, the hand ∪ object union, whose footprint is the whole canonicalised scene
(choice: this is what keeps the hand's projected extent consistent with its extent in the
union mask, as the paper's real-world placement requires).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from PIL import Image

DEFAULT_CANVAS = 128


@dataclass(frozen=True)
class SpritePlacement:
    """One crop → resize → paste, shared by an image and its masks.

    Attributes
    ----------
    crop : (row0, row1, col0, col1)
        Source-pixel window (half-open) of the sprite.
    size : (height, width)
        Size of the resized sprite [px].
    offset : (row, col)
        Top-left canvas pixel where the resized sprite is pasted.
    canvas : int
        Side of the square canvas [px].
    """

    crop: tuple[int, int, int, int]
    size: tuple[int, int]
    offset: tuple[int, int]
    canvas: int

    @property
    def scale(self) -> float:
        """Canvas pixels per source pixel."""
        return self.size[0] / (self.crop[1] - self.crop[0])


def footprint_box_px(points_normalized: Any, canvas: int) -> tuple[float, float, float, float]:
    """Canvas pixel box ``(x0, y0, x1, y1)`` of points' x–y footprint in the grid.

    Parameters
    ----------
    points_normalized : (N, 3) array_like
        Surface points (e.g. mesh vertices) in normalised grid coordinates.
    canvas : int
        Canvas side W [px].
    """
    u = np.asarray(points_normalized, dtype=np.float64).reshape(-1, 3)
    if len(u) == 0 or not np.isfinite(u).all():
        raise ValueError("footprint needs a non-empty set of finite points")
    px = (np.clip(u[:, :2], -1.0, 1.0) + 1.0) * 0.5 * canvas
    x0, y0 = px.min(axis=0)
    x1, y1 = px.max(axis=0)
    return float(x0), float(y0), float(x1), float(y1)


def fit_sprite(
    alpha: Any, box_px: tuple[float, float, float, float], canvas: int
) -> SpritePlacement:
    """Plan the crop, uniform resize and centred paste of the sprite whose pixels are ``alpha``.

    Parameters
    ----------
    alpha : (H, W) array_like
        Non-zero where the sprite is.
    box_px : (x0, y0, x1, y1)
        Target box on the canvas [px] (see :func:`footprint_box_px`).
    canvas : int
        Canvas side [px].
    """
    a = np.asarray(alpha)
    if a.ndim != 2:
        raise ValueError(f"alpha must be a 2-D mask, got shape {a.shape}")
    if canvas < 2:
        raise ValueError(f"canvas must be at least 2 px, got {canvas}")
    rows, cols = np.nonzero(a)
    if len(rows) == 0:
        raise ValueError("the sprite mask is empty: nothing to place on the canvas")
    x0, y0, x1, y1 = (float(v) for v in box_px)
    if not np.isfinite([x0, y0, x1, y1]).all() or x1 - x0 < 1.0 or y1 - y0 < 1.0:
        raise ValueError(f"target box {box_px} is degenerate (needs ≥ 1 px on each side)")
    crop = (int(rows.min()), int(rows.max()) + 1, int(cols.min()), int(cols.max()) + 1)
    h, w = crop[1] - crop[0], crop[3] - crop[2]
    scale = min((y1 - y0) / h, (x1 - x0) / w)
    size = (max(1, round(h * scale)), max(1, round(w * scale)))
    top = round(0.5 * (y0 + y1) - 0.5 * size[0])
    left = round(0.5 * (x0 + x1) - 0.5 * size[1])
    return SpritePlacement(crop=crop, size=size, offset=(top, left), canvas=int(canvas))


def _paste(canvas: np.ndarray, sprite: np.ndarray, offset: tuple[int, int]) -> np.ndarray:
    """Paste ``sprite`` at ``offset``, clipping whatever falls off the canvas."""
    top, left = offset
    side = canvas.shape[0]
    r0, c0 = max(top, 0), max(left, 0)
    r1, c1 = min(top + sprite.shape[0], side), min(left + sprite.shape[1], side)
    if r1 > r0 and c1 > c0:
        canvas[r0:r1, c0:c1] = sprite[r0 - top : r1 - top, c0 - left : c1 - left]
    return canvas


def place_image(placement: SpritePlacement, image: Any) -> np.ndarray:
    """Apply the placement to an RGB(A) image with a Lanczos resize; float32 in [0, 1].

    ``image`` is ``(H, W, C)`` uint8 (0–255) or float (0–1). Returns ``(canvas, canvas, C)``.
    """
    img = np.asarray(image)
    if img.ndim != 3:
        raise ValueError(f"image must be (H, W, C), got shape {img.shape}")
    if img.dtype != np.uint8:
        img = (np.clip(img.astype(np.float64), 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    r0, r1, c0, c1 = placement.crop
    channels = [
        np.asarray(
            Image.fromarray(np.ascontiguousarray(img[r0:r1, c0:c1, k])).resize(
                (placement.size[1], placement.size[0]), Image.Resampling.LANCZOS
            )
        )
        for k in range(img.shape[2])
    ]
    sprite = np.stack(channels, axis=-1).astype(np.float32) / 255.0
    out = np.zeros((placement.canvas, placement.canvas, img.shape[2]), np.float32)
    return _paste(out, sprite, placement.offset)


def place_mask(placement: SpritePlacement, mask: Any) -> np.ndarray:
    """Apply the placement to a mask with nearest-neighbour resizing; float32 in {0, 1}."""
    m = np.asarray(mask)
    if m.ndim != 2:
        raise ValueError(f"mask must be 2-D, got shape {m.shape}")
    r0, r1, c0, c1 = placement.crop
    crop = Image.fromarray((m[r0:r1, c0:c1] > 0).astype(np.uint8) * 255)
    sprite = np.asarray(
        crop.resize((placement.size[1], placement.size[0]), Image.Resampling.NEAREST)
    )
    out = np.zeros((placement.canvas, placement.canvas), np.float32)
    return _paste(out, (sprite > 127).astype(np.float32), placement.offset)


@dataclass(frozen=True)
class ConditioningImages:
    """Canvas-aligned model inputs (all float32, ``(canvas, canvas[, 3])``, values in [0, 1]).

    ``image`` is I = RGB ⊙ alpha; ``visible_image`` is I_o = I ⊙ M_o.
    """

    image: np.ndarray
    visible_image: np.ndarray
    object_mask: np.ndarray
    hand_mask: np.ndarray
    placement: SpritePlacement


def build_conditioning(
    rgb: Any,
    object_mask: Any,
    hand_mask: Any | None,
    box_px: tuple[float, float, float, float],
    canvas: int = DEFAULT_CANVAS,
) -> ConditioningImages:
    """The paper's conditioning inputs from one view.

    Parameters
    ----------
    rgb : (H, W, 3) array_like
        uint8 or float image.
    object_mask, hand_mask : (H, W) array_like
        Visible object pixels M_o and hand/occluder pixels M_h (``None``: no hand, as in
        pretraining renders).
    box_px : (x0, y0, x1, y1)
        Footprint of the posed scene on the canvas (:func:`footprint_box_px`).
    canvas : int
        Canvas side [px].
    """
    img = np.asarray(rgb)
    mo = np.asarray(object_mask)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"rgb must be (H, W, 3), got shape {img.shape}")
    if mo.shape != img.shape[:2]:
        raise ValueError(f"object mask shape {mo.shape} does not match the image {img.shape[:2]}")
    mh = np.zeros_like(mo) if hand_mask is None else np.asarray(hand_mask)
    if mh.shape != img.shape[:2]:
        raise ValueError(f"hand mask shape {mh.shape} does not match the image {img.shape[:2]}")
    if not (mo > 0).any():
        raise ValueError("the object mask is empty: no visible object pixels")
    alpha = (mo > 0) | (mh > 0)
    placement = fit_sprite(alpha, box_px, canvas)
    rgb_c = place_image(placement, img)
    alpha_c = place_mask(placement, alpha)
    image = rgb_c * alpha_c[..., None]
    mo_c = place_mask(placement, mo)
    return ConditioningImages(
        image=image,
        visible_image=image * mo_c[..., None],
        object_mask=mo_c,
        hand_mask=place_mask(placement, mh),
        placement=placement,
    )
