"""Structure-VAE over 64³ SDF grids (paper: "Structure-VAE for SDF Reconstruction").

Shape as in TRELLIS's sparse-structure VAE (REFERENCE.md): a 3D-conv encoder with
channel-LayerNorm residual blocks and two stride-2 downsamples (64 → 16), two middle blocks,
then LayerNorm + SiLU + conv to 2 × C latent channels (mean and log-variance of a diagonal
Gaussian); the decoder mirrors it with 3D pixel-shuffle upsampling (conv to 8× channels, then
rearranged). The second conv of every residual block is zero-initialised, so each block starts
as the identity. Input and output are SDFs in normalised grid units, ``(N, 1, R, R, R)``
laid out [z, y, x]; the latent is ``(N, C, R/4, R/4, R/4)``.

The same encoder maps the posed hand SDF to the hand latent x_{0,h}.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F
from torch import nn

from physgen_ros.models.fast_conv import Conv3d


@dataclass(frozen=True)
class VAEConfig:
    """Structure-VAE sizes.

    ``channels`` and ``blocks`` are per level, at resolutions R, R/2, R/4 (TRELLIS: channels
    (32, 128, 512), two blocks each). Blocks at full resolution dominate the cost on a CPU, so
    the small preset has none there.
    """

    resolution: int = 64
    latent_channels: int = 8
    channels: tuple[int, int, int] = (8, 32, 64)
    blocks: tuple[int, int, int] = (0, 1, 1)
    middle_blocks: int = 2

    def __post_init__(self) -> None:
        if self.resolution % 4:
            raise ValueError(f"resolution must be divisible by 4, got {self.resolution}")
        if len(self.channels) != 3 or min(self.channels) < 1:
            raise ValueError(f"channels must be three positive ints, got {self.channels}")
        if len(self.blocks) != 3 or min(self.blocks) < 0:
            raise ValueError(f"blocks must be three non-negative ints, got {self.blocks}")
        object.__setattr__(self, "channels", tuple(int(c) for c in self.channels))
        object.__setattr__(self, "blocks", tuple(int(b) for b in self.blocks))

    def to_dict(self) -> dict:
        return asdict(self)


def vae_tiny() -> VAEConfig:
    """Seconds-scale tests."""
    return VAEConfig(channels=(4, 8, 8), blocks=(1, 1, 1), middle_blocks=1)


def vae_small() -> VAEConfig:
    """The CPU-trainable default."""
    return VAEConfig(channels=(8, 32, 64), blocks=(0, 1, 1), middle_blocks=2)


def vae_base() -> VAEConfig:
    """TRELLIS's widths, for a GPU."""
    return VAEConfig(channels=(32, 128, 512), blocks=(2, 2, 2), middle_blocks=2)


VAE_PRESETS = {"tiny": vae_tiny, "small": vae_small, "base": vae_base}


class ChannelLayerNorm3d(nn.Module):
    """LayerNorm over the channel axis of ``(N, C, D, H, W)`` at every voxel."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.norm(x.permute(0, 2, 3, 4, 1)).permute(0, 4, 1, 2, 3)


class ResBlock3d(nn.Module):
    """Norm → SiLU → conv → norm → SiLU → conv (zero-initialised) plus a skip."""

    def __init__(self, c_in: int, c_out: int) -> None:
        super().__init__()
        self.norm1 = ChannelLayerNorm3d(c_in)
        self.conv1 = Conv3d(c_in, c_out, 3, padding=1)
        self.norm2 = ChannelLayerNorm3d(c_out)
        self.conv2 = Conv3d(c_out, c_out, 3, padding=1)
        self.skip = Conv3d(c_in, c_out, 1) if c_in != c_out else nn.Identity()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.conv1(F.silu(self.norm1(x)))
        h = self.conv2(F.silu(self.norm2(h)))
        return self.skip(x) + h


class Upsample3d(nn.Module):
    """×2 upsampling: conv to 8× channels, then 3D pixel shuffle."""

    def __init__(self, c_in: int, c_out: int) -> None:
        super().__init__()
        self.conv = Conv3d(c_in, 8 * c_out, 3, padding=1)
        self.c_out = c_out

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        n, _, d, h, w = x.shape
        y = self.conv(x).reshape(n, self.c_out, 2, 2, 2, d, h, w)
        # (N, C, 2, 2, 2, D, H, W) → (N, C, D, 2, H, 2, W, 2) → (N, C, 2D, 2H, 2W)
        return y.permute(0, 1, 5, 2, 6, 3, 7, 4).reshape(n, self.c_out, 2 * d, 2 * h, 2 * w)


def _level(c_in: int, c_out: int, blocks: int) -> list[nn.Module]:
    return [ResBlock3d(c_in, c_out) if i == 0 else ResBlock3d(c_out, c_out) for i in range(blocks)]


class Encoder(nn.Module):
    """SDF ``(N, 1, R, R, R)`` → (mean, logvar), each ``(N, C, R/4, R/4, R/4)``."""

    def __init__(self, cfg: VAEConfig) -> None:
        super().__init__()
        c0, c1, c2 = cfg.channels
        b0, b1, b2 = cfg.blocks
        layers: list[nn.Module] = [Conv3d(1, c0, 3, padding=1)]
        layers += _level(c0, c0, b0)
        layers += [Conv3d(c0, c1, 3, stride=2, padding=1)]
        layers += _level(c1, c1, b1)
        layers += [Conv3d(c1, c2, 3, stride=2, padding=1)]
        layers += _level(c2, c2, b2)
        layers += _level(c2, c2, cfg.middle_blocks)
        self.body = nn.Sequential(*layers)
        self.out_norm = ChannelLayerNorm3d(c2)
        self.out = Conv3d(c2, 2 * cfg.latent_channels, 3, padding=1)

    def forward(self, sdf: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.out(F.silu(self.out_norm(self.body(sdf))))  # (N, 2C, R/4, R/4, R/4)
        mean, logvar = h.chunk(2, dim=1)
        return mean, logvar.clamp(-30.0, 20.0)


class Decoder(nn.Module):
    """Latent ``(N, C, R/4, R/4, R/4)`` → SDF ``(N, 1, R, R, R)``."""

    def __init__(self, cfg: VAEConfig) -> None:
        super().__init__()
        self.cfg = cfg  # a decoder alone is a checkpoint kind too (the guidance's student)
        c0, c1, c2 = cfg.channels
        b0, b1, b2 = cfg.blocks
        layers: list[nn.Module] = [Conv3d(cfg.latent_channels, c2, 3, padding=1)]
        layers += _level(c2, c2, cfg.middle_blocks)
        layers += _level(c2, c2, b2)
        layers += [Upsample3d(c2, c1)]
        layers += _level(c1, c1, b1)
        layers += [Upsample3d(c1, c0)]
        layers += _level(c0, c0, b0)
        self.body = nn.Sequential(*layers)
        self.out_norm = ChannelLayerNorm3d(c0)
        self.out = Conv3d(c0, 1, 3, padding=1)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return self.out(F.silu(self.out_norm(self.body(z))))  # (N, 1, R, R, R)


class StructureVAE(nn.Module):
    """Encoder + decoder with a diagonal Gaussian posterior (eqs. vae_reparam, vae_decode)."""

    def __init__(self, cfg: VAEConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.encoder = Encoder(cfg)
        self.decoder = Decoder(cfg)
        self.init_weights()

    def init_weights(self) -> None:
        """Default conv init; the second conv of each residual block starts at zero."""
        for module in self.modules():
            if isinstance(module, ResBlock3d):
                nn.init.zeros_(module.conv2.weight)
                nn.init.zeros_(module.conv2.bias)

    def _check(self, sdf: torch.Tensor) -> None:
        r = self.cfg.resolution
        if sdf.ndim != 5 or tuple(sdf.shape[1:]) != (1, r, r, r):
            raise ValueError(f"SDF batch must be (N, 1, {r}, {r}, {r}), got {tuple(sdf.shape)}")

    def encode(
        self, sdf: torch.Tensor, sample: bool = True, generator: torch.Generator | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """SDF → (z, mean, logvar); ``sample=False`` returns z = mean."""
        self._check(sdf)
        mean, logvar = self.encoder(sdf)
        if not sample:
            return mean, mean, logvar
        eps = torch.randn(mean.shape, generator=generator, dtype=mean.dtype, device=mean.device)
        return mean + torch.exp(0.5 * logvar) * eps, mean, logvar

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        """Latent → SDF."""
        return self.decoder(z)

    def forward(self, sdf: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """SDF → (reconstruction, mean, logvar)."""
        z, mean, logvar = self.encode(sdf)
        return self.decode(z), mean, logvar
