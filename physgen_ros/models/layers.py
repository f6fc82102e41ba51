"""Transformer pieces shared by the flow transformer and its condition encoders.

Fixed sin-cos positional embeddings (1D/2D/3D), 3D patchify/unpatchify of ``(N, C, D, H, W)``
grids laid out [z, y, x], multi-head RMS norm (TRELLIS's QK norm), self- and cross-attention
over ``torch.nn.functional.scaled_dot_product_attention`` with additive float masks, and the
tanh-GELU MLP. Tokens of a grid are flattened row-major over (z, y, x), the grid's own order.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn


def sincos_1d(positions: torch.Tensor, dim: int, max_period: float = 10000.0) -> torch.Tensor:
    """Sin-cos features ``(L, dim)`` of positions ``(L,)``; ``dim`` must be even."""
    if dim % 2:
        raise ValueError(f"sin-cos dim must be even, got {dim}")
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, dtype=torch.float64) / half)
    args = positions.to(torch.float64)[:, None] * freqs[None]
    return torch.cat([torch.sin(args), torch.cos(args)], dim=1).to(torch.float32)


def sincos_grid(
    shape: tuple[int, ...], dim: int, spacing: float = 1.0, offset: float = 0.0
) -> torch.Tensor:
    """Fixed sin-cos embedding ``(prod(shape), dim)`` of a lattice, row-major.

    Lattice point i sits at ``i·spacing + offset`` on every axis, so lattices of different
    pitch (image patches and mask patches) can share one coordinate frame. Each axis gets the
    same even number of channels (``dim // (2·ndim) · 2``); channels left over when ``dim``
    is not a multiple of 2·ndim are zero, as TRELLIS pads them.
    """
    per_axis = dim // (2 * len(shape)) * 2
    if per_axis == 0:
        raise ValueError(f"embedding dim {dim} too small for a {len(shape)}-D grid")
    axes = torch.meshgrid(*[torch.arange(n, dtype=torch.float64) for n in shape], indexing="ij")
    feats = [sincos_1d(a.reshape(-1) * spacing + offset, per_axis) for a in axes]
    out = torch.cat(feats, dim=1)
    return F.pad(out, (0, dim - out.shape[1]))


def patchify_3d(x: torch.Tensor, patch: int) -> torch.Tensor:
    """``(N, C, D, H, W)`` → tokens ``(N, (D/p)(H/p)(W/p), C·p³)``, row-major over (z, y, x)."""
    n, c, d, h, w = x.shape
    if d % patch or h % patch or w % patch:
        raise ValueError(f"grid {(d, h, w)} is not divisible by patch size {patch}")
    x = x.reshape(n, c, d // patch, patch, h // patch, patch, w // patch, patch)
    x = x.permute(0, 2, 4, 6, 1, 3, 5, 7)  # (N, D/p, H/p, W/p, C, p, p, p)
    return x.reshape(n, (d // patch) * (h // patch) * (w // patch), c * patch**3)


def unpatchify_3d(tokens: torch.Tensor, channels: int, grid: int, patch: int) -> torch.Tensor:
    """Inverse of :func:`patchify_3d` for a cubic grid of ``grid³`` patches."""
    n = tokens.shape[0]
    x = tokens.reshape(n, grid, grid, grid, channels, patch, patch, patch)
    x = x.permute(0, 4, 1, 5, 2, 6, 3, 7)  # (N, C, D/p, p, H/p, p, W/p, p)
    return x.reshape(n, channels, grid * patch, grid * patch, grid * patch)


def key_bias_mask(bias: torch.Tensor | None) -> torch.Tensor | None:
    """Per-sample key bias ``(N, L)`` → SDPA additive mask ``(N, 1, 1, L)`` (heads, queries)."""
    return None if bias is None else bias[:, None, None, :]


class MultiHeadRMSNorm(nn.Module):
    """RMS norm over each head's channels with a learned per-head gain (QK norm)."""

    def __init__(self, heads: int, head_dim: int) -> None:
        super().__init__()
        self.gamma = nn.Parameter(torch.ones(heads, 1, head_dim))
        self.scale = head_dim**0.5

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # x: (N, heads, L, head_dim); normalise in float32 so the gain is what changes scale
        return (F.normalize(x.float(), dim=-1) * self.gamma * self.scale).to(x.dtype)


class SelfAttention(nn.Module):
    """Multi-head self-attention with optional QK RMS norm."""

    def __init__(self, dim: int, heads: int, qk_norm: bool = True) -> None:
        super().__init__()
        if dim % heads:
            raise ValueError(f"width {dim} is not divisible by {heads} heads")
        self.heads = heads
        self.qkv = nn.Linear(dim, 3 * dim)
        self.q_norm = MultiHeadRMSNorm(heads, dim // heads) if qk_norm else nn.Identity()
        self.k_norm = MultiHeadRMSNorm(heads, dim // heads) if qk_norm else nn.Identity()
        self.proj = nn.Linear(dim, dim)

    def forward(self, x: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        n, length, dim = x.shape
        qkv = self.qkv(x).reshape(n, length, 3, self.heads, dim // self.heads)
        q, k, v = qkv.permute(2, 0, 3, 1, 4)  # each (N, heads, L, head_dim)
        h = F.scaled_dot_product_attention(self.q_norm(q), self.k_norm(k), v, attn_mask=mask)
        return self.proj(h.transpose(1, 2).reshape(n, length, dim))  # (N, L, dim)


class CrossAttention(nn.Module):
    """Multi-head attention from ``dim``-wide queries to ``context_dim``-wide tokens."""

    def __init__(self, dim: int, context_dim: int, heads: int) -> None:
        super().__init__()
        if dim % heads:
            raise ValueError(f"width {dim} is not divisible by {heads} heads")
        self.heads = heads
        self.q = nn.Linear(dim, dim)
        self.kv = nn.Linear(context_dim, 2 * dim)
        self.proj = nn.Linear(dim, dim)

    def forward(
        self,
        x: torch.Tensor,
        context: torch.Tensor,
        mask: torch.Tensor | None = None,
        kv: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """``kv``: ``self.kv(context)`` computed beforehand (a condition constant over the
        sampler's steps: FlowTransformer.with_kv_cache); None computes it here."""
        n, lq, dim = x.shape
        lk = context.shape[1]
        hd = dim // self.heads
        q = self.q(x).reshape(n, lq, self.heads, hd).transpose(1, 2)  # (N, heads, Lq, hd)
        kv = (self.kv(context) if kv is None else kv).reshape(n, lk, 2, self.heads, hd)
        k, v = kv.permute(2, 0, 3, 1, 4)  # each (N, heads, Lk, hd)
        h = F.scaled_dot_product_attention(q, k, v, attn_mask=mask)
        return self.proj(h.transpose(1, 2).reshape(n, lq, dim))  # (N, Lq, dim)

    def null_output(self) -> torch.Tensor:
        """``(dim,)``: the output for every query when every context token is zero (and the
        mask is zero): each key is the key bias, so the softmax is uniform and the output is
        the projected value bias — whatever the queries."""
        dim = self.q.out_features
        v = self.kv.bias[dim:] if self.kv.bias is not None else self.kv.weight.new_zeros(dim)
        # F.linear, not self.proj(v): torch's module tracker (the FLOP counter) cannot hook a
        # module whose input is a view of a parameter taken under no_grad
        return F.linear(v, self.proj.weight, self.proj.bias)


class FeedForward(nn.Module):
    """Linear → tanh-GELU → linear, hidden width ``ratio · dim``."""

    def __init__(self, dim: int, ratio: float = 4.0) -> None:
        super().__init__()
        hidden = int(dim * ratio)
        self.fc1 = nn.Linear(dim, hidden)
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(F.gelu(self.fc1(x), approximate="tanh"))


class EncoderBlock(nn.Module):
    """Pre-norm transformer block (self-attention + MLP) for the condition encoders."""

    def __init__(self, dim: int, heads: int, mlp_ratio: float = 4.0) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim)
        self.attn = SelfAttention(dim, heads, qk_norm=False)
        self.norm2 = nn.LayerNorm(dim)
        self.mlp = FeedForward(dim, mlp_ratio)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + self.attn(self.norm1(x))  # (N, L, dim)
        return x + self.mlp(self.norm2(x))
