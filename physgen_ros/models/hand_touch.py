"""Hand/touch stream of the flow transformer (paper eq. fuse_hand_touch).

The hand latent x_{0,h} = E_φ(S_h) ``(N, C, R', R', R')`` (the frozen VAE encoder applied to the
posed hand SDF) is fused with the touch tensor T = [C, D] ``(N, 2, R, R, R)``
(``physgen_ros.touch.contacts.touch_tensor``) encoded by a small 3D CNN g_ψ down to the latent
grid:

    x̃_{0,h} = Conv_{1×1×1}([x_{0,h}, g_ψ(T)]),

then patchified into tokens with fixed 3D sin-cos positions on the same lattice as the
flow's latent tokens (the hand and the object share the grid frame).

The 1×1×1 conv starts as the identity on the x_{0,h} channels and zero on the g_ψ channels,
so x̃_{0,h} = x_{0,h} exactly when finetuning starts. "Touch off" — the no-touch ablation, or
a call without a touch tensor — skips g_ψ and the conv: x̃_{0,h} = x_{0,h}. The contact-only
and distance-only ablations feed g_ψ one channel of T.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import torch
from torch import nn

from physgen_ros.models.fast_conv import Conv3d
from physgen_ros.models.layers import patchify_3d, sincos_grid

TOUCH_MODES = ("both", "contact", "distance", "none")
# touch.NO_CONTACT_DISTANCE: the grid diagonal 2√3, the largest value D takes; dividing by it
# puts D in [0, 1] like C.
DEFAULT_DISTANCE_SCALE = 2.0 * math.sqrt(3.0)


@dataclass(frozen=True)
class HandTouchConfig:
    """Hand/touch stream switches and sizes.

    ``enabled=False`` is the vision-only ablation (no stream, no parameters). ``touch``:
    ``"both"`` ([C, D]), ``"contact"`` (C only), ``"distance"`` (D only), ``"none"`` (hand
    only, the no-touch ablation).
    """

    enabled: bool = True
    touch: str = "both"
    touch_resolution: int = 64
    touch_channels: int = 16
    patch_size: int = 2
    width: int = 128
    distance_scale: float = DEFAULT_DISTANCE_SCALE

    def __post_init__(self) -> None:
        if self.touch not in TOUCH_MODES:
            raise ValueError(f"touch must be one of {TOUCH_MODES}, got {self.touch!r}")
        if self.distance_scale <= 0:
            raise ValueError(f"distance_scale must be positive, got {self.distance_scale}")

    @property
    def reads_touch(self) -> bool:
        """Whether a model of this config reads touch at all (a stream with a touch encoder):
        a model that does not must see contacts through no other input either (the lifted
        depth prior is then anchored at the fingertips, in training as at inference)."""
        return self.enabled and self.touch != "none"

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> HandTouchConfig:
        unknown = set(d) - {f.name for f in fields(cls)}
        if unknown:
            raise ValueError(f"unknown HandTouchConfig keys: {sorted(unknown)}")
        return cls(**d)


class TouchEncoder(nn.Module):
    """g_ψ: touch channels ``(N, k, R, R, R)`` → features ``(N, c, R', R', R')``.

    Stride-2 3×3×3 convs (log2(R/R') of them) with norm + SiLU, then a 3×3×3 conv.
    """

    def __init__(self, in_channels: int, channels: int, downsample: int) -> None:
        super().__init__()
        steps = int(math.log2(downsample))
        layers: list[nn.Module] = []
        c_in = in_channels
        for _ in range(steps):
            layers += [
                Conv3d(c_in, channels, 3, stride=2, padding=1),
                nn.GroupNorm(1, channels),
                nn.SiLU(),
            ]
            c_in = channels
        layers.append(Conv3d(c_in, channels, 3, padding=1))
        self.body = nn.Sequential(*layers)

    def forward(self, touch: torch.Tensor) -> torch.Tensor:
        return self.body(touch)


class HandTouchEncoder(nn.Module):
    """x_{0,h} (+ T) → fused volume x̃_{0,h} → positioned hand tokens ``(N, L, width)``."""

    def __init__(self, cfg: HandTouchConfig, latent_channels: int, latent_resolution: int) -> None:
        super().__init__()
        if not cfg.enabled:
            raise ValueError("HandTouchEncoder built with enabled=False (vision-only config)")
        res, p = cfg.touch_resolution, cfg.patch_size
        if res % latent_resolution or (res // latent_resolution) & (res // latent_resolution - 1):
            raise ValueError(
                f"touch_resolution {res} must be a power-of-two multiple of the latent "
                f"resolution {latent_resolution}"
            )
        if latent_resolution % p:
            raise ValueError(f"latent resolution {latent_resolution} not divisible by patch {p}")
        self.cfg = cfg
        self.latent_channels = latent_channels
        self.latent_resolution = latent_resolution
        if cfg.touch == "none":
            self.touch_encoder, self.fuse_conv = None, None
        else:
            k = 2 if cfg.touch == "both" else 1
            self.touch_encoder = TouchEncoder(k, cfg.touch_channels, res // latent_resolution)
            self.fuse_conv = Conv3d(latent_channels + cfg.touch_channels, latent_channels, 1)
        self.embed = nn.Linear(latent_channels * p**3, cfg.width)
        grid = latent_resolution // p
        self.register_buffer("pos", sincos_grid((grid, grid, grid), cfg.width), persistent=False)
        self.num_tokens = grid**3
        self.init_weights()

    def init_weights(self) -> None:
        """Fusion conv = identity on x_{0,h}, zero on g_ψ(T): x̃_{0,h} = x_{0,h} at init."""
        if self.fuse_conv is not None:
            c = self.latent_channels
            with torch.no_grad():
                self.fuse_conv.weight.zero_()
                self.fuse_conv.weight[:, :c, 0, 0, 0].copy_(torch.eye(c))
                self.fuse_conv.bias.zero_()

    def _touch_channels(self, touch: torch.Tensor) -> torch.Tensor:
        """Select (and scale) the channels of T = [C, D] this ablation uses."""
        contact, distance = touch[:, :1], touch[:, 1:2] / self.cfg.distance_scale
        if self.cfg.touch == "contact":
            return contact
        if self.cfg.touch == "distance":
            return distance
        return torch.cat([contact, distance], dim=1)

    def fuse(self, hand_latent: torch.Tensor, touch: torch.Tensor | None = None) -> torch.Tensor:
        """Eq. fuse_hand_touch: ``(N, C, R', R', R')``; x_{0,h} itself when touch is off."""
        c, r = self.latent_channels, self.latent_resolution
        if hand_latent.ndim != 5 or tuple(hand_latent.shape[1:]) != (c, r, r, r):
            raise ValueError(
                f"hand_latent must be (N, {c}, {r}, {r}, {r}), got {tuple(hand_latent.shape)}"
            )
        if touch is None or self.fuse_conv is None:
            return hand_latent
        t = self.cfg.touch_resolution
        if touch.ndim != 5 or tuple(touch.shape[1:]) != (2, t, t, t):
            raise ValueError(f"touch must be (N, 2, {t}, {t}, {t}) = [C, D], got "
                             f"{tuple(touch.shape)}")
        if touch.shape[0] != hand_latent.shape[0]:
            raise ValueError(f"touch batch {touch.shape[0]} != hand_latent batch "
                             f"{hand_latent.shape[0]}")
        feats = self.touch_encoder(self._touch_channels(touch.to(hand_latent.dtype)))
        return self.fuse_conv(torch.cat([hand_latent, feats], dim=1))  # (N, C, R', R', R')

    def forward(self, hand_latent: torch.Tensor, touch: torch.Tensor | None = None) -> torch.Tensor:
        fused = self.fuse(hand_latent, touch)  # (N, C, R', R', R')
        tokens = patchify_3d(fused, self.cfg.patch_size)  # (N, L, C·p³)
        return self.embed(tokens) + self.pos  # (N, L, width)
