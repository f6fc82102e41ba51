"""Image stream of the flow transformer: canvas → image tokens, mask tokens, mask-weight bias.

The conditioning canvas (``physgen_ros.inference.conditioning``: I for clean renders, I_o = I ⊙ M_o
for grasp scenes) is encoded by a backbone into one or more global tokens plus a grid of patch
tokens. By default the backbone is a small conv-stem ViT trained with the flow model (nothing
downloaded); optionally a frozen DINOv2 read from a local weights file
(:mod:`physgen_ros.models.dinov2`).

Occlusion awareness follows Amodal3R, with one fix:

- Mask weighting: w = each image patch's visible fraction (M_o averaged over the patch); the
  cross-attention adds log(w + 1e-6) to that patch token's logits, so patches of background or
  occluder are all but ignored; global and mask tokens get w = 1 (bias 0).
- Mask tokens: [M_o, M_h] are patch-embedded into tokens appended to the image tokens. Unlike
  Amodal3R's they carry 2D sin-cos positions, in image-patch units so the two lattices share
  one frame (Amodal3R's position-free mask tokens are a known weakness, REFERENCE.md).

Token order: ``[global tokens, image patches (row-major), mask patches (row-major)]``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import torch
import torch.nn.functional as F
from torch import nn

from physgen_ros.models.layers import EncoderBlock, sincos_grid

MASK_EPS = 1e-6


@dataclass(frozen=True)
class ImageEncoderConfig:
    """Image-stream sizes.

    ``patch_size`` must be a power of two (the conv stem halves the canvas log2(p) times).
    ``dinov2_weights``: a local ``.pth``/``.safetensors`` DINOv2 state dict; when set, a frozen
    DINOv2 replaces the trained backbone (``width``/``depth``/``heads``/``patch_size`` then
    unused; the canvas is resized to ``dinov2_resolution``, a multiple of 14).
    """

    canvas: int = 128
    patch_size: int = 8
    width: int = 128
    depth: int = 2
    heads: int = 4
    mlp_ratio: float = 4.0
    mask_tokens: bool = True
    mask_patch_size: int = 16
    mask_weighting: bool = True
    dinov2_weights: str | None = None
    dinov2_resolution: int = 224

    def __post_init__(self) -> None:
        p = self.patch_size
        if p < 2 or p & (p - 1):
            raise ValueError(f"image patch_size must be a power of two ≥ 2, got {p}")
        if self.canvas % p or self.canvas % self.mask_patch_size:
            raise ValueError(
                f"canvas {self.canvas} must be divisible by patch_size {p} and "
                f"mask_patch_size {self.mask_patch_size}"
            )
        if self.width % self.heads:
            raise ValueError(f"image width {self.width} not divisible by {self.heads} heads")
        if self.dinov2_resolution % 14:
            raise ValueError(f"dinov2_resolution must be a multiple of 14, got "
                             f"{self.dinov2_resolution}")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> ImageEncoderConfig:
        unknown = set(d) - {f.name for f in fields(cls)}
        if unknown:
            raise ValueError(f"unknown ImageEncoderConfig keys: {sorted(unknown)}")
        return cls(**d)


class ConvStem(nn.Module):
    """(N, 3, H, W) → (N, width, H/p, W/p): log2(p) stride-2 3×3 convs with norm + GELU.

    Convolutions before the first attention give small-data ViTs the locality prior a linear
    patchify lacks.
    """

    def __init__(self, patch: int, width: int) -> None:
        super().__init__()
        steps = int(math.log2(patch))
        chans = [3] + [max(width >> (steps - 1 - i), 8) for i in range(steps - 1)] + [width]
        layers: list[nn.Module] = []
        for i in range(steps):
            layers.append(nn.Conv2d(chans[i], chans[i + 1], 3, stride=2, padding=1))
            if i < steps - 1:
                layers += [nn.GroupNorm(1, chans[i + 1]), nn.GELU()]
        self.body = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.body(x)


class TrainedBackbone(nn.Module):
    """Conv stem + 2D sin-cos positions + a learned global token + pre-norm blocks + LayerNorm."""

    def __init__(self, cfg: ImageEncoderConfig) -> None:
        super().__init__()
        self.dim = cfg.width
        self.grid = cfg.canvas // cfg.patch_size
        self.num_global = 1
        self.stem = ConvStem(cfg.patch_size, cfg.width)
        self.register_buffer("pos", sincos_grid((self.grid, self.grid), cfg.width),
                             persistent=False)
        self.global_token = nn.Parameter(torch.zeros(1, 1, cfg.width))
        self.blocks = nn.ModuleList(
            EncoderBlock(cfg.width, cfg.heads, cfg.mlp_ratio) for _ in range(cfg.depth)
        )
        self.norm = nn.LayerNorm(cfg.width)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        h = self.stem(image * 2.0 - 1.0)  # (N, C, G, G); inputs centred on 0
        h = h.flatten(2).transpose(1, 2) + self.pos  # (N, G², C)
        h = torch.cat([self.global_token.expand(h.shape[0], -1, -1), h], dim=1)  # (N, 1+G², C)
        for block in self.blocks:
            h = block(h)
        return self.norm(h)  # normalised tokens, as TRELLIS feeds DINOv2's


class MaskTokenizer(nn.Module):
    """[M_o, M_h] ``(N, 2, H, W)`` → positioned mask tokens ``(N, (H/q)(W/q), dim)``."""

    def __init__(self, canvas: int, mask_patch: int, image_patch: float, dim: int) -> None:
        super().__init__()
        self.embed = nn.Conv2d(2, dim, mask_patch, stride=mask_patch)
        g = canvas // mask_patch
        # mask patch centres in image-patch index units: shares the image tokens' frame
        ratio = mask_patch / image_patch
        pos = sincos_grid((g, g), dim, spacing=ratio, offset=0.5 * ratio - 0.5)
        self.register_buffer("pos", pos, persistent=False)
        self.type_embed = nn.Parameter(torch.zeros(1, 1, dim))
        self.norm = nn.LayerNorm(dim)

    def forward(self, masks: torch.Tensor) -> torch.Tensor:
        h = self.embed(masks * 2.0 - 1.0).flatten(2).transpose(1, 2)  # (N, G², dim)
        return self.norm(h + self.pos + self.type_embed)


def _as_mask(m: torch.Tensor | None, n: int, canvas: int, name: str, fill: float,
             like: torch.Tensor) -> torch.Tensor:
    """Validate a mask ``(N, 1, H, W)`` or ``(N, H, W)``; ``None`` → constant ``fill``."""
    if m is None:
        return torch.full((n, 1, canvas, canvas), fill, dtype=like.dtype, device=like.device)
    if m.ndim == 3:
        m = m[:, None]
    if m.ndim != 4 or tuple(m.shape) != (n, 1, canvas, canvas):
        raise ValueError(
            f"{name} must be ({n}, 1, {canvas}, {canvas}) or ({n}, {canvas}, {canvas}), "
            f"got {tuple(m.shape)}"
        )
    return m.to(like.dtype)


def mask_weight_bias(object_mask: torch.Tensor, grid: int) -> torch.Tensor:
    """log(w + 1e-6) per image patch ``(N, grid²)``, w = visible fraction of the patch.

    ``object_mask`` ``(N, 1, H, W)`` in [0, 1]; with H divisible by ``grid`` the pooling is
    an exact per-patch mean.
    """
    w = F.adaptive_avg_pool2d(object_mask, grid).flatten(1)  # (N, G²)
    return torch.log(w + MASK_EPS)


class ImageEncoder(nn.Module):
    """Canvas and masks → image-stream tokens ``(N, L, C)`` and their key bias ``(N, L)``."""

    def __init__(self, cfg: ImageEncoderConfig) -> None:
        super().__init__()
        self.cfg = cfg
        if cfg.dinov2_weights is None:
            self.backbone: nn.Module = TrainedBackbone(cfg)
        else:
            from physgen_ros.models.dinov2 import load_frozen_dinov2

            self.backbone = load_frozen_dinov2(cfg.dinov2_weights, cfg.dinov2_resolution)
        self.dim = self.backbone.dim
        grid = self.backbone.grid
        self.masks = (
            MaskTokenizer(cfg.canvas, cfg.mask_patch_size, cfg.canvas / grid, self.dim)
            if cfg.mask_tokens
            else None
        )
        mask_grid = cfg.canvas // cfg.mask_patch_size
        self.num_tokens = (
            self.backbone.num_global + grid**2 + (mask_grid**2 if cfg.mask_tokens else 0)
        )

    def forward(
        self,
        image: torch.Tensor,
        object_mask: torch.Tensor | None = None,
        hand_mask: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Return ``(tokens (N, L, C), bias (N, L))``.

        ``image`` ``(N, 3, H, W)`` in [0, 1], H = W = canvas. ``object_mask`` M_o and
        ``hand_mask`` M_h ``(N, 1, H, W)`` or ``(N, H, W)`` in [0, 1]; ``None`` means all
        visible (no weighting) and no occluder, respectively.
        """
        c = self.cfg.canvas
        if image.ndim != 4 or image.shape[1] != 3 or tuple(image.shape[2:]) != (c, c):
            raise ValueError(f"image must be (N, 3, {c}, {c}), got {tuple(image.shape)}")
        n = image.shape[0]
        m_o = _as_mask(object_mask, n, c, "object_mask", 1.0, image)
        m_h = _as_mask(hand_mask, n, c, "hand_mask", 0.0, image)
        tokens = self.backbone(image)  # (N, G0 + G², C)
        g0, grid = self.backbone.num_global, self.backbone.grid
        if self.cfg.mask_weighting:
            patch_bias = mask_weight_bias(m_o, grid)  # (N, G²)
        else:
            patch_bias = tokens.new_zeros(n, grid**2)
        parts_bias = [tokens.new_zeros(n, g0), patch_bias]
        if self.masks is not None:
            mask_tokens = self.masks(torch.cat([m_o, m_h], dim=1))  # (N, Gm², C)
            tokens = torch.cat([tokens, mask_tokens], dim=1)
            parts_bias.append(tokens.new_zeros(n, mask_tokens.shape[1]))
        return tokens, torch.cat(parts_bias, dim=1)  # (N, L, C), (N, L)
