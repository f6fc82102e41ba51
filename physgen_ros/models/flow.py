"""Conditional flow-matching transformer f_θ(x_t, τ; cond) in the Structure-VAE latent space.

Paper: "Flow Model Pre-train" and "Finetuning with Occlusion, Proprioception, and Touch".
Layout as TRELLIS's sparse-structure flow (REFERENCE.md): the latent ``(N, 8, 16, 16, 16)`` is
patchified (patch p: (16/p)³ tokens; TRELLIS p = 1, our CPU presets p = 2 → 512 tokens),
linearly embedded, given fixed 3D sin-cos positions, and run through blocks of

    adaLN-zero self-attention (QK RMS norm)
    → cross-attention to image tokens (affine LayerNorm on the query, residual, unmodulated,
      Amodal3R mask-weight bias on the logits)
    → cross-attention to hand/touch tokens (same form; skipped when there are none)
    → adaLN-zero MLP (tanh GELU),

with, when ``lifted`` is on (beyond the paper; ``physgen_ros.geometry.lifted``), the lifted mask
evidence ``(N, 4, 64, 64, 64)`` encoded by a small 3D CNN down to the latent lattice,
patchified like the latents and added to the input tokens through a zero-initialised linear.
Choice: an additive, voxel-aligned stream rather than a third cross-attention — each latent
token is told what the image says about its own voxels, at the cost of two strided convs
per observation (no attention FLOPs per sampler step). ``lifted: false`` is the paper's model.

then a parameter-free LayerNorm and a zero-initialised linear back to patches. Modulation is
from the timestep only: τ = α·t (α = 1000) → 256-dim sinusoid → MLP. At init the output is
exactly zero, and the hand/touch branch (zero output projection) contributes nothing, so an
image-only pretrained model is unchanged when finetuning starts.

Conditions are encoded once per sample (:meth:`FlowTransformer.encode` → :class:`FlowCondition`)
and reused at every sampler step (:meth:`FlowTransformer.velocity`). Classifier-free guidance:
``models/flow_condition.py`` (null and dropped conditions), :func:`guided_velocity` (cond and
uncond in one batched call).
"""

from __future__ import annotations

import math
from dataclasses import replace

import torch
import torch.nn.functional as F
from torch import nn

from physgen_ros.models.flow_condition import FlowCondition, cat_conditions
from physgen_ros.models.flow_config import FlowConfig
from physgen_ros.models.hand_touch import HandTouchEncoder, TouchEncoder
from physgen_ros.models.image_encoder import ImageEncoder
from physgen_ros.models.layers import (
    CrossAttention,
    FeedForward,
    SelfAttention,
    key_bias_mask,
    patchify_3d,
    sincos_grid,
    unpatchify_3d,
)


class TimestepEmbedder(nn.Module):
    """τ = α·t → sinusoid (``freq_dim``) → Linear → SiLU → Linear (width)."""

    def __init__(self, width: int, freq_dim: int, scale: float) -> None:
        super().__init__()
        self.freq_dim = freq_dim
        self.scale = scale
        self.mlp = nn.Sequential(nn.Linear(freq_dim, width), nn.SiLU(), nn.Linear(width, width))

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        half = self.freq_dim // 2
        freqs = torch.exp(-math.log(10000.0) * torch.arange(half, device=t.device) / half)
        args = (self.scale * t.float())[:, None] * freqs[None]  # (N, half)
        return self.mlp(torch.cat([torch.cos(args), torch.sin(args)], dim=1))  # (N, width)


class LiftedEncoder(nn.Module):
    """Lifted evidence ``(N, 4 or 5, R, R, R)`` → tokens ``(N, L, width)`` on the latent-token
    lattice (``cfg.lifted_in_channels``: the depth-prior channel is the fifth).

    Strided 3D convs down to the latent resolution (``TouchEncoder``'s form), patchified like
    the latents, then a zero-initialised linear: at init the tokens are exactly zero.
    """

    def __init__(self, cfg: FlowConfig, in_channels: int | None = None) -> None:
        super().__init__()
        down = cfg.lifted_resolution // cfg.latent_resolution
        if cfg.lifted_resolution % cfg.latent_resolution or down & (down - 1):
            raise ValueError(
                f"lifted_resolution {cfg.lifted_resolution} must be a power-of-two multiple of "
                f"the latent resolution {cfg.latent_resolution}"
            )
        self.cfg = cfg
        self.in_channels = cfg.lifted_in_channels if in_channels is None else in_channels
        self.body = TouchEncoder(self.in_channels, cfg.lifted_channels, down)
        self.proj = nn.Linear(cfg.lifted_channels * cfg.patch_size**3, cfg.width)

    def init_weights(self) -> None:
        nn.init.zeros_(self.proj.weight)
        nn.init.zeros_(self.proj.bias)

    def forward(self, lifted: torch.Tensor) -> torch.Tensor:
        r = self.cfg.lifted_resolution
        if lifted.ndim != 5 or tuple(lifted.shape[1:]) != (self.in_channels, r, r, r):
            raise ValueError(
                f"lifted evidence must be (N, {self.in_channels}, {r}, {r}, {r}), got "
                f"{tuple(lifted.shape)}"
            )
        feats = self.body(lifted)  # (N, c, r', r', r')
        return self.proj(patchify_3d(feats, self.cfg.patch_size))  # (N, L, W)


class FlowBlock(nn.Module):
    """adaLN-zero self-attn → image cross-attn → hand cross-attn → adaLN-zero MLP."""

    def __init__(self, cfg: FlowConfig, image_dim: int, hand_dim: int | None) -> None:
        super().__init__()
        w = cfg.width
        self.norm1 = nn.LayerNorm(w, elementwise_affine=False, eps=1e-6)
        self.attn = SelfAttention(w, cfg.heads, qk_norm=cfg.qk_norm)
        self.image_norm = nn.LayerNorm(w, eps=1e-6)
        self.image_attn = CrossAttention(w, image_dim, cfg.heads)
        if hand_dim is not None:
            self.hand_norm = nn.LayerNorm(w, eps=1e-6)
            self.hand_attn = CrossAttention(w, hand_dim, cfg.heads)
        else:
            self.hand_norm, self.hand_attn = None, None
        self.norm2 = nn.LayerNorm(w, elementwise_affine=False, eps=1e-6)
        self.mlp = FeedForward(w, cfg.mlp_ratio)
        self.modulation = nn.Sequential(nn.SiLU(), nn.Linear(w, 6 * w))

    def forward(
        self,
        x: torch.Tensor,
        temb: torch.Tensor,
        image: torch.Tensor,
        image_mask: torch.Tensor | None,
        hand: torch.Tensor | None,
        null_image_from: int | None = None,
        null_hand_from: int | None = None,
        kv_cache: tuple[torch.Tensor, torch.Tensor | None] | None = None,
    ) -> torch.Tensor:
        mod = self.modulation(temb)[:, None]  # (N, 1, 6W)
        shift1, scale1, gate1, shift2, scale2, gate2 = mod.chunk(6, dim=-1)
        x = x + gate1 * self.attn(self.norm1(x) * (1 + scale1) + shift1)  # (N, L, W)
        image_kv = hand_kv = None
        if kv_cache is not None:
            image_kv, hand_kv = kv_cache
        x = x + _cross(self.image_attn, self.image_norm, x, image, image_mask, null_image_from,
                       image_kv)
        if hand is not None and self.hand_attn is not None:
            x = x + _cross(self.hand_attn, self.hand_norm, x, hand, None, null_hand_from,
                           hand_kv)
        return x + gate2 * self.mlp(self.norm2(x) * (1 + scale2) + shift2)


def _cross(attn: CrossAttention, norm: nn.Module, x: torch.Tensor, context: torch.Tensor,
           mask: torch.Tensor | None, null_from: int | None,
           kv: torch.Tensor | None = None) -> torch.Tensor:
    """``attn(norm(x), context, mask)``, with the rows from ``null_from`` on taken as the
    constant a null context gives (CrossAttention.null_output): the same values to float
    rounding, without their projections and attention (issue 15: CFG's unconditional half
    spent ~2.2 GFLOP a call there with the small preset). ``kv``: the live rows' K/V
    projections, precomputed (cat_conditions keeps a cache only when it covers exactly the
    live rows)."""
    n = x.shape[0]
    live_n = n if null_from is None else min(null_from, n)
    if live_n == n:
        return attn(norm(x), context, mask, kv)
    null = attn.null_output()
    if live_n == 0:
        return null.expand(n, x.shape[1], -1)
    live = attn(norm(x[:live_n]), context[:live_n], None if mask is None else mask[:live_n], kv)
    return torch.cat([live, null.to(live.dtype).expand(n - live_n, x.shape[1], -1)])


class FlowTransformer(nn.Module):
    """f_θ(x_t, τ; cond) with its image and hand/touch condition encoders."""

    def __init__(self, cfg: FlowConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.image_encoder = ImageEncoder(cfg.image)
        self.hand_encoder = (
            HandTouchEncoder(cfg.hand, cfg.latent_channels, cfg.latent_resolution)
            if cfg.hand.enabled
            else None
        )
        self.lifted_encoder = LiftedEncoder(cfg) if cfg.lifted else None
        hand_dim = cfg.hand.width if cfg.hand.enabled else None
        patch_dim = cfg.latent_channels * cfg.patch_size**3
        self.grid = cfg.latent_resolution // cfg.patch_size
        self.input_layer = nn.Linear(patch_dim, cfg.width)
        self.register_buffer("pos", sincos_grid((self.grid,) * 3, cfg.width), persistent=False)
        self.time_embed = TimestepEmbedder(cfg.width, cfg.time_embed_dim, cfg.time_scale)
        self.blocks = nn.ModuleList(
            FlowBlock(cfg, self.image_encoder.dim, hand_dim) for _ in range(cfg.depth)
        )
        self.out_layer = nn.Linear(cfg.width, patch_dim)
        self.init_weights()

    def init_weights(self) -> None:
        """TRELLIS init: xavier linears, zero biases; N(0, 0.02) time MLP and learned tokens;
        zero adaLN, output layer and hand cross-attention output (the zero-init guarantees);
        the hand fusion conv as identity on x_{0,h}."""
        backbone = self.image_encoder.backbone
        # a loaded (frozen) DINOv2 keeps its weights
        skip = {id(m) for m in backbone.modules()} if getattr(backbone, "frozen", False) else set()
        for module in self.modules():
            if isinstance(module, nn.Linear) and id(module) not in skip:
                nn.init.xavier_uniform_(module.weight)
                if module.bias is not None:
                    nn.init.zeros_(module.bias)
        for layer in (self.time_embed.mlp[0], self.time_embed.mlp[2]):
            nn.init.normal_(layer.weight, std=0.02)
        if hasattr(backbone, "global_token"):
            nn.init.normal_(backbone.global_token, std=0.02)
        if self.image_encoder.masks is not None:
            nn.init.normal_(self.image_encoder.masks.type_embed, std=0.02)
        for block in self.blocks:
            nn.init.zeros_(block.modulation[1].weight)
            nn.init.zeros_(block.modulation[1].bias)
            if block.hand_attn is not None:
                nn.init.zeros_(block.hand_attn.proj.weight)
                nn.init.zeros_(block.hand_attn.proj.bias)
        nn.init.zeros_(self.out_layer.weight)
        nn.init.zeros_(self.out_layer.bias)
        if self.hand_encoder is not None:
            self.hand_encoder.init_weights()
        if self.lifted_encoder is not None:
            self.lifted_encoder.init_weights()

    def encode(
        self,
        image: torch.Tensor,
        object_mask: torch.Tensor | None = None,
        hand_mask: torch.Tensor | None = None,
        hand_latent: torch.Tensor | None = None,
        touch: torch.Tensor | None = None,
        lifted: torch.Tensor | None = None,
    ) -> FlowCondition:
        """Raw conditions → :class:`FlowCondition` (run once per observation).

        ``image`` ``(N, 3, H, W)`` in [0, 1] (I or I_o); masks ``(N, 1, H, W)``; ``hand_latent``
        x_{0,h} ``(N, 8, 16, 16, 16)``; ``touch`` T = [C, D] ``(N, 2, 64, 64, 64)``. Streams a
        config disables (vision-only, no-touch) ignore their inputs, so one data pipeline
        serves every ablation; ``hand_latent=None`` skips the hand stream, ``touch=None`` uses
        x_{0,h} alone. ``lifted`` ``(N, 4 or 5, 64, 64, 64)`` (``physgen_ros.geometry.lifted``;
        ``cfg.lifted_in_channels``) is required by a model with the lifted stream and ignored
        by one without.
        """
        tokens, bias = self.image_encoder(image, object_mask, hand_mask)  # (N, Li, Ci), (N, Li)
        hand = None
        if self.hand_encoder is not None and hand_latent is not None:
            if hand_latent.shape[0] != image.shape[0]:
                raise ValueError(f"hand_latent batch {hand_latent.shape[0]} != image batch "
                                 f"{image.shape[0]}")
            hand = self.hand_encoder(hand_latent, touch)  # (N, Lh, Ch)
        lifted_tokens = None
        if self.lifted_encoder is not None:
            if lifted is None:
                raise ValueError("this model has the lifted-evidence stream: pass lifted")
            if lifted.shape[0] != image.shape[0]:
                raise ValueError(f"lifted batch {lifted.shape[0]} != image batch {image.shape[0]}")
            lifted_tokens = self.lifted_encoder(lifted.to(image.dtype))  # (N, L, W)
        return FlowCondition(tokens, bias, hand, lifted_tokens)

    def with_kv_cache(self, cond: FlowCondition) -> FlowCondition:
        """``cond`` with its cross-attention K/V projections computed once (issue 15: they
        were recomputed at every sampler step, ~0.34 GFLOP a call with the small preset).
        For a condition of live rows only (not null_condition's); the same velocities."""
        if cond.null_image_from is not None or cond.null_hand_from is not None:
            raise ValueError("with_kv_cache takes a condition without null rows")
        hand = cond.hand
        cache = tuple(
            (block.image_attn.kv(cond.image),
             None if hand is None or block.hand_attn is None else block.hand_attn.kv(hand))
            for block in self.blocks
        )
        return replace(cond, kv_cache=cache)

    def _check(self, x_t: torch.Tensor, t: torch.Tensor | float, cond: FlowCondition
               ) -> torch.Tensor:
        c, r = self.cfg.latent_channels, self.cfg.latent_resolution
        if x_t.ndim != 5 or tuple(x_t.shape[1:]) != (c, r, r, r):
            raise ValueError(f"x_t must be (N, {c}, {r}, {r}, {r}), got {tuple(x_t.shape)}")
        n = x_t.shape[0]
        t = torch.as_tensor(t, dtype=x_t.dtype, device=x_t.device)
        if t.ndim == 0:
            t = t.expand(n)
        if t.shape != (n,):
            raise ValueError(f"t must be a scalar or ({n},), got {tuple(t.shape)}")
        if cond.batch != n or cond.image_bias.shape != cond.image.shape[:2]:
            raise ValueError(f"condition batch/bias {tuple(cond.image.shape)}, "
                             f"{tuple(cond.image_bias.shape)} do not match x_t batch {n}")
        if cond.hand is not None and (self.hand_encoder is None or cond.hand.shape[0] != n):
            raise ValueError("hand tokens given to a model without a hand stream, or with a "
                             "different batch")
        if cond.lifted is not None and tuple(cond.lifted.shape) != (
            n, self.cfg.num_tokens, self.cfg.width
        ):
            raise ValueError(f"lifted tokens {tuple(cond.lifted.shape)} do not fit "
                             f"({n}, {self.cfg.num_tokens}, {self.cfg.width})")
        return t

    def velocity(self, x_t: torch.Tensor, t: torch.Tensor | float, cond: FlowCondition
                 ) -> torch.Tensor:
        """v̂ = f_θ(x_t, α·t; cond), ``(N, 8, 16, 16, 16)``; ``t`` ∈ [0, 1] (1 = noise)."""
        t = self._check(x_t, t, cond)
        h = self.input_layer(patchify_3d(x_t, self.cfg.patch_size)) + self.pos  # (N, L, W)
        if cond.lifted is not None:
            h = h + cond.lifted.to(h.dtype)
        temb = self.time_embed(t)  # (N, W)
        image_mask = key_bias_mask(cond.image_bias)  # (N, 1, 1, Li)
        caches = cond.kv_cache or (None,) * len(self.blocks)
        for block, cache in zip(self.blocks, caches, strict=True):
            h = block(h, temb, cond.image, image_mask, cond.hand, cond.null_image_from,
                      cond.null_hand_from, cache)
        h = self.out_layer(F.layer_norm(h, h.shape[-1:]))  # (N, L, C·p³)
        return unpatchify_3d(h, self.cfg.latent_channels, self.grid, self.cfg.patch_size)

    def forward(self, x_t: torch.Tensor, t: torch.Tensor | float, cond: FlowCondition
                ) -> torch.Tensor:
        return self.velocity(x_t, t, cond)


def guided_velocity(
    model: FlowTransformer,
    x_t: torch.Tensor,
    t: torch.Tensor | float,
    cond: FlowCondition,
    uncond: FlowCondition,
    weight: float,
) -> torch.Tensor:
    """Classifier-free guidance (TRELLIS form): (1 + w)·v_cond − w·v_uncond, one batched call.

    ``weight = 0`` returns the conditional velocity without the extra forward.
    """
    if weight == 0:
        return model.velocity(x_t, t, cond)
    n = x_t.shape[0]
    t = torch.as_tensor(t, dtype=x_t.dtype, device=x_t.device).expand(n)
    v = model.velocity(torch.cat([x_t, x_t]), torch.cat([t, t]), cat_conditions(cond, uncond))
    v_cond, v_uncond = v[:n], v[n:]
    return (1.0 + weight) * v_cond - weight * v_uncond


LIFTED_FIRST_CONV = "lifted_encoder.body.body.0.weight"


def widen_lifted_inputs(model: FlowTransformer, state: dict[str, torch.Tensor]) -> dict:
    """``state`` with its lifted encoder's first conv given zero weights for the input channels
    ``model`` reads beyond the state's (a four-channel model loaded into one with the depth
    prior): the widened model then computes exactly what the state's did, and the new
    channel's weights learn from there (their gradient is not zero). Other states unchanged.
    """
    old = state.get(LIFTED_FIRST_CONV)
    if old is None or model.lifted_encoder is None:
        return state
    want = model.lifted_encoder.in_channels
    if old.shape[1] > want:
        raise ValueError(f"the state's lifted encoder reads {old.shape[1]} channels, this model "
                         f"{want}: a depth-prior model cannot start a model without it")
    if old.shape[1] == want:
        return state
    pad = old.new_zeros((old.shape[0], want - old.shape[1], *old.shape[2:]))
    return {**state, LIFTED_FIRST_CONV: torch.cat([old, pad], dim=1)}


def is_hand_stream_key(key: str) -> bool:
    """Whether a state-dict key belongs to the hand/touch stream (its encoder and the
    transformer's hand cross-attention)."""
    return key.startswith("hand_encoder.") or ".hand_attn." in key or ".hand_norm." in key


def is_lifted_stream_key(key: str) -> bool:
    """Whether a state-dict key belongs to the lifted mask-evidence stream."""
    return key.startswith("lifted_encoder.")


def load_image_stream_state(model: FlowTransformer, state: dict[str, torch.Tensor]) -> None:
    """Load an image-only (vision-only or pretrain) state dict into a model with a hand stream.

    Only the hand stream's parameters (and the lifted stream's, for a model without one) may
    be missing: they keep their zero/identity init, so the loaded model computes exactly what
    the pretrained one did; anything else missing or unexpected raises ValueError.
    """
    result = model.load_state_dict(state, strict=False)

    def is_hand(k: str) -> bool:
        return is_hand_stream_key(k) or is_lifted_stream_key(k)

    bad_missing = [k for k in result.missing_keys if not is_hand(k)]
    if bad_missing or result.unexpected_keys:
        raise ValueError(f"state dict does not match the image stream: missing "
                         f"{bad_missing[:8]}, unexpected {result.unexpected_keys[:8]}")
