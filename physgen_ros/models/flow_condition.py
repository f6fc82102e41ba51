"""The flow model's encoded conditions (:class:`FlowCondition`) and what classifier-free
guidance does to them: :func:`null_condition` (zero tokens, as TRELLIS), :func:`drop_condition`
(training, p = 0.1), :func:`cat_conditions` (cond and uncond in one batch). The transformer
that reads them is ``models/flow.py``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

P_UNCOND = 0.1  # TRELLIS / Amodal3R condition dropout


@dataclass(frozen=True, eq=False)  # tensors: no elementwise ==
class FlowCondition:
    """Encoded conditions, reused across sampler steps.

    ``image`` ``(N, L_i, C_i)`` tokens and ``image_bias`` ``(N, L_i)`` additive logit bias
    (log of the visible fraction, 0 for global and mask tokens); ``hand`` ``(N, L_h, C_h)``
    tokens or ``None`` (no hand input: that cross-attention is skipped); ``lifted``
    ``(N, L, W)`` lifted-evidence tokens or ``None``. The lifted evidence comes from the masks,
    so it is dropped and nulled with the image.
    """

    image: torch.Tensor
    image_bias: torch.Tensor
    hand: torch.Tensor | None = None
    lifted: torch.Tensor | None = None  # (N, L, W) tokens added to the latent tokens
    # rows from this index on are null_condition's (zero image tokens and bias; zero hand
    # tokens): their cross-attention is a constant the blocks skip (FlowBlock); None: none
    null_image_from: int | None = None
    null_hand_from: int | None = None
    # per block, the image and hand cross-attentions' K/V projections of the live rows
    # (FlowTransformer.with_kv_cache): constant over the sampler's steps, so computed once
    kv_cache: tuple[tuple[torch.Tensor, torch.Tensor | None], ...] | None = None

    @property
    def batch(self) -> int:
        return self.image.shape[0]


def null_condition(cond: FlowCondition, keep_hand: bool = False) -> FlowCondition:
    """The unconditional branch: zero tokens (TRELLIS) and zero bias.

    With every image-stream token zero, all keys and values are equal, so the bias would not
    change the attention output anyway; it is zeroed for clarity. ``keep_hand=True`` keeps
    the hand/touch tokens (guidance on the image only).
    """
    hand = cond.hand
    null_hand = None
    if hand is not None and not keep_hand:
        hand, null_hand = torch.zeros_like(hand), 0
    lifted = None if cond.lifted is None else torch.zeros_like(cond.lifted)
    return FlowCondition(
        torch.zeros_like(cond.image), torch.zeros_like(cond.image_bias), hand, lifted,
        null_image_from=0, null_hand_from=null_hand,
    )


def drop_condition(
    cond: FlowCondition, generator: torch.Generator, p: float = P_UNCOND, keep_hand: bool = False
) -> FlowCondition:
    """Per-sample condition dropout for CFG training: each sample → null with probability p."""
    if not 0.0 <= p <= 1.0:
        raise ValueError(f"dropout probability must be in [0, 1], got {p}")
    drop = torch.rand(cond.batch, generator=generator, device=cond.image.device) < p  # (N,)
    # where, not multiply by a 0/1 mask: a -inf bias times 0 would be NaN
    hand = cond.hand
    if hand is not None and not keep_hand:
        hand = torch.where(drop[:, None, None], 0.0, hand)
    lifted = None if cond.lifted is None else torch.where(drop[:, None, None], 0.0, cond.lifted)
    return FlowCondition(torch.where(drop[:, None, None], 0.0, cond.image),
                         torch.where(drop[:, None], 0.0, cond.image_bias), hand, lifted)


def cat_conditions(a: FlowCondition, b: FlowCondition) -> FlowCondition:
    """Stack two conditions along the batch (for one cond + uncond forward)."""
    if (a.hand is None) != (b.hand is None) or (a.lifted is None) != (b.lifted is None):
        raise ValueError(
            "cannot stack a condition with hand tokens (or lifted tokens) and one without"
        )
    hand = None if a.hand is None else torch.cat([a.hand, b.hand])
    lifted = None if a.lifted is None else torch.cat([a.lifted, b.lifted])
    null_image = _null_rows(a.null_image_from, b.null_image_from, a.batch)
    null_hand = _null_rows(a.null_hand_from, b.null_hand_from, a.batch)
    # a's cache covers [a; b]'s live rows when b is all null (cond then uncond)
    live_is_a = null_image == a.batch and (hand is None or null_hand == a.batch)
    return FlowCondition(torch.cat([a.image, b.image]), torch.cat([a.image_bias, b.image_bias]),
                         hand, lifted, null_image_from=null_image, null_hand_from=null_hand,
                         kv_cache=a.kv_cache if live_is_a else None)


def _null_rows(a_from: int | None, b_from: int | None, a_batch: int) -> int | None:
    """Where the null rows of [a; b] start, if they are its tail (cond then uncond)."""
    if a_from is None:
        return None if b_from is None else a_batch + b_from
    return a_from if b_from == 0 else None  # null rows in the middle: computed as any other
