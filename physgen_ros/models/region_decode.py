"""Exact decoding of a box of the Structure-VAE's output (issue 15: the guidance's FLOPs).

The physics energies read the decoded object SDF Ŝ_o only at the hand's interior voxels
(L_NI) and at the contact voxels (L_C), yet a full decode computes all 64³. The decoder's
16³ trunk (input conv, middle and 16³ blocks: 7 convs, a receptive field of ~8 of the 16
latent cells) has to run whole, but everything after it — the upsampling conv into 32³, the
32³ blocks, the upsampling conv into 64³, the 64³ blocks and the output conv, ~2/3 of a
decode's FLOPs — is local: every op is a 3³ convolution with zero padding, a 1³ skip, a
per-voxel LayerNorm over channels or a SiLU. So an output box needs only its input box
dilated by each op's radius, and the values inside it are *the same* as the full decode's
(to float rounding): where the crop meets the grid boundary, the crop's zero padding is the
full grid's; elsewhere the margin holds every voxel the box depends on.

``decode_boxes`` runs the trunk once for the batch and the rest per sample on its own crop.
The paper decodes the full grid; ``GuidanceConfig.region_decode = False`` (sampler.py) and
``FlowLossConfig.region_decode = False`` (training) keep that path.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

from physgen_ros.models.vae import ChannelLayerNorm3d, Decoder, ResBlock3d, Upsample3d


@dataclass(frozen=True)
class Box:
    """A half-open voxel box ``[lo, hi)`` per axis, (z, y, x), at one grid resolution."""

    lo: tuple[int, int, int]
    hi: tuple[int, int, int]

    def __post_init__(self) -> None:
        if any(h <= lo for lo, h in zip(self.lo, self.hi, strict=True)):
            raise ValueError(f"empty box {self.lo} – {self.hi}")

    @property
    def slices(self) -> tuple[slice, slice, slice]:
        return tuple(slice(lo, h) for lo, h in zip(self.lo, self.hi, strict=True))

    @property
    def volume(self) -> int:
        return math.prod(h - lo for lo, h in zip(self.lo, self.hi, strict=True))

    def dilate(self, r: int, res: int) -> Box:
        return Box(tuple(max(0, v - r) for v in self.lo), tuple(min(res, v + r) for v in self.hi))

    def coarsen(self) -> Box:
        """The cells at half the resolution whose ×2 upsampling covers this box."""
        return Box(tuple(v // 2 for v in self.lo), tuple((v + 1) // 2 for v in self.hi))

    def refine(self) -> Box:
        """The same region at twice the resolution."""
        return Box(tuple(2 * v for v in self.lo), tuple(2 * v for v in self.hi))


def bounding_box(mask: torch.Tensor) -> Box | None:
    """The smallest box holding every true voxel of a ``(D, H, W)`` mask; None if none is."""
    if mask.ndim != 3:
        raise ValueError(f"mask must be (D, H, W), got {tuple(mask.shape)}")
    idx = torch.nonzero(mask)
    if idx.numel() == 0:
        return None
    lo = idx.min(dim=0).values.tolist()
    hi = (idx.max(dim=0).values + 1).tolist()
    return Box(tuple(lo), tuple(hi))


def _split(decoder: Decoder) -> tuple[nn.Sequential, list[nn.Module]]:
    """The decoder's trunk (before the first upsampling) and its local head."""
    layers = list(decoder.body)
    first_up = next(i for i, m in enumerate(layers) if isinstance(m, Upsample3d))
    head = layers[first_up:] + [decoder.out_norm, nn.SiLU(), decoder.out]
    return nn.Sequential(*layers[:first_up]), head


def _input_box(op: nn.Module, box: Box, res: int) -> tuple[Box, int]:
    """The box of ``op``'s input (and its resolution) that ``box`` of its output needs."""
    if isinstance(op, Upsample3d):
        return box.coarsen().dilate(1, res // 2), res // 2
    if isinstance(op, ResBlock3d):
        return box.dilate(2, res), res
    if isinstance(op, nn.Conv3d):
        if op.kernel_size != (3, 3, 3) or op.padding != (1, 1, 1) or op.stride != (1, 1, 1):
            raise ValueError(f"region decode handles 3³ stride-1 convs only, got {op}")
        return box.dilate(1, res), res
    if isinstance(op, ChannelLayerNorm3d | nn.SiLU):
        return box, res
    raise ValueError(f"region decode cannot see through {type(op).__name__}")


def trunk_box(decoder: Decoder, box: Box, resolution: int) -> Box:
    """The box of the 16³ trunk's output that ``box`` of the decoded grid needs."""
    _, head = _split(decoder)
    res = resolution
    for op in reversed(head):
        box, res = _input_box(op, box, res)
    return box


def decode_boxes(
    decoder: Decoder, z: torch.Tensor, boxes: list[Box | None], resolution: int
) -> list[torch.Tensor | None]:
    """Sample i's decoded SDF on ``boxes[i]`` ``(1, 1, *extent)``, equal to the full decode's.

    ``z`` is ``(N, C, r, r, r)``; ``resolution`` the decoded grid's (4 r). A None box gives
    None (nothing to decode). The trunk runs batched, the head per sample on its crop.
    """
    if len(boxes) != z.shape[0]:
        raise ValueError(f"{len(boxes)} boxes for a batch of {z.shape[0]}")
    trunk, head = _split(decoder)
    h = trunk(z)
    out: list[torch.Tensor | None] = []
    for i, box in enumerate(boxes):
        if box is None:
            out.append(None)
            continue
        crop = trunk_box(decoder, box, resolution)
        x = h[i : i + 1][(slice(None), slice(None), *crop.slices)]
        for op in head:
            x = op(x)
            if isinstance(op, Upsample3d):
                crop = crop.refine()
        # x covers `crop` at full resolution; the requested box lies inside it
        rel = tuple(slice(b_lo - c_lo, b_hi - c_lo) for b_lo, b_hi, c_lo in
                    zip(box.lo, box.hi, crop.lo, strict=True))
        out.append(x[(slice(None), slice(None), *rel)])
    return out


def decode_box(decoder: Decoder, z: torch.Tensor, box: Box, resolution: int) -> torch.Tensor:
    """One sample's (``z`` of batch 1) decoded SDF on ``box``."""
    result = decode_boxes(decoder, z, [box], resolution)[0]
    assert result is not None
    return result


__all__ = ["Box", "bounding_box", "decode_box", "decode_boxes", "trunk_box"]
