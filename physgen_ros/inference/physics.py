"""Physics terms on decoded SDFs: non-interpenetration L_NI, contact L_C, time weight w(t).

Shared by physics-aware finetuning (eqs. ni_loss, contact_loss_method, time_weight) and by
guidance at inference (eq. oc_energy). All SDFs are ``(N, 1, R, R, R)`` in normalised grid
units, negative inside; the contact grid C is ``(N, 1, R, R, R)`` in {0, 1}.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from physgen_ros.models.region_decode import Box, bounding_box, decode_boxes
from physgen_ros.models.vae import Decoder

DEFAULT_TAU = 0.1


def saturate(s: torch.Tensor, tau: float = DEFAULT_TAU) -> torch.Tensor:
    """Eq. (saturation): ψ_τ(s) = τ · tanh(ReLU(s) / τ)."""
    return tau * torch.tanh(F.relu(s) / tau)


def hand_volume_mask(hand_sdf: torch.Tensor) -> torch.Tensor:
    """M_h = 1[ψ_τ(−S_h) > 0], i.e. the voxels inside the hand."""
    return (hand_sdf < 0).to(hand_sdf.dtype)


def ni_loss_per_sample(
    object_sdf: torch.Tensor, hand_sdf: torch.Tensor, tau: float = DEFAULT_TAU
) -> torch.Tensor:
    """Eq. (ni_loss) before the batch mean: saturated object interior mass inside the hand.

    Returns ``(N,)``: Σ A_o M_h / max(1, Σ M_h) with A_o = ψ_τ(−Ŝ_o).
    """
    if object_sdf.shape != hand_sdf.shape:
        raise ValueError(
            f"object SDF {tuple(object_sdf.shape)} and hand SDF {tuple(hand_sdf.shape)} differ"
        )
    mask = hand_volume_mask(hand_sdf)
    mass = (saturate(-object_sdf, tau) * mask).flatten(1).sum(dim=1)
    return mass / mask.flatten(1).sum(dim=1).clamp(min=1.0)


def contact_loss_per_sample(object_sdf: torch.Tensor, contacts: torch.Tensor) -> torch.Tensor:
    """Eq. (contact_loss_method) before the batch mean: mean |Ŝ_o| over contact voxels.

    Returns ``(N,)``; zero for a sample without contacts.
    """
    if object_sdf.shape != contacts.shape:
        raise ValueError(
            f"object SDF {tuple(object_sdf.shape)} and contact grid {tuple(contacts.shape)} differ"
        )
    total = (contacts * object_sdf.abs()).flatten(1).sum(dim=1)
    return total / contacts.flatten(1).sum(dim=1).clamp(min=1.0)


def time_weight(t: torch.Tensor) -> torch.Tensor:
    """Eq. (time_weight): w(t) = (1 − t)²; t = 1 is noise, so noisy estimates count little."""
    return (1.0 - t) ** 2


def time_weighted_mean(per_sample: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """The paper's "time-weighted batch reduction": (1/B) Σ_b w(t_b) · L_b.

    Choice: divide by B, not by Σ w, so a batch of noisy samples contributes little (dividing
    by Σ w would undo the down-weighting whenever a whole batch is noisy).
    """
    if per_sample.shape != t.shape:
        raise ValueError(f"losses {tuple(per_sample.shape)} and times {tuple(t.shape)} differ")
    return (time_weight(t) * per_sample).mean()


def physics_boxes(hand_sdf: torch.Tensor, contacts: torch.Tensor) -> list[Box | None]:
    """Per sample, the box of the voxels the physics terms read: inside the hand or touched."""
    needed = (hand_sdf < 0) | (contacts > 0)  # (N, 1, R, R, R)
    return [bounding_box(m[0]) for m in needed]


def _terms_on_boxes(
    decoder: Decoder, z: torch.Tensor, boxes: list[Box | None], hand_sdf: torch.Tensor,
    contacts: torch.Tensor, tau: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """(L_NI, L_C) per sample of ``decoder(z)`` decoded on ``boxes[i]`` only, each term over
    the voxels inside its sample's box; zeros for a None box."""
    crops = decode_boxes(decoder, z, boxes, hand_sdf.shape[-1])
    zero = z.new_zeros(())
    ni, c = [], []
    for i, (box, crop) in enumerate(zip(boxes, crops, strict=True)):
        if box is None:
            ni.append(zero)
            c.append(zero)
            continue
        where = (slice(i, i + 1), slice(None), *box.slices)
        crop = crop.float()
        ni.append(ni_loss_per_sample(crop, hand_sdf[where], tau)[0])
        c.append(contact_loss_per_sample(crop, contacts[where])[0])
    return torch.stack(ni), torch.stack(c)


def decoded_contact_terms(
    decoder: Decoder, z: torch.Tensor, contacts: torch.Tensor, hand_sdf: torch.Tensor,
    tau: float = DEFAULT_TAU,
) -> tuple[torch.Tensor, torch.Tensor]:
    """(L_C, L_NI on the box) per sample, each ``(N,)``, of the SDF ``decoder`` makes of ``z``,
    decoding only the box of each sample's contact voxels (models/region_decode.py: the same
    values as the full decode's). L_C is the full term; L_NI is :func:`ni_loss_per_sample`
    over the hand-interior voxels inside that box only (the fingertips around the contacts),
    for free since they are decoded anyway. Zeros for a sample without contacts. The final
    contact correction's terms (sampler.py), far cheaper than :func:`decoded_physics_terms`,
    whose box spans the whole hand."""
    boxes = [bounding_box(m[0] > 0) for m in contacts]
    l_ni, l_c = _terms_on_boxes(decoder, z, boxes, hand_sdf, contacts, tau)
    return l_c, l_ni


def decoded_physics_terms(
    decoder: Decoder,
    z: torch.Tensor,
    hand_sdf: torch.Tensor,
    contacts: torch.Tensor,
    tau: float = DEFAULT_TAU,
    region: bool = True,
) -> tuple[torch.Tensor, torch.Tensor]:
    """(L_NI, L_C) per sample, each ``(N,)``, of the SDF the frozen ``decoder`` makes of ``z``.

    ``region``: decode only each sample's box of hand-interior and contact voxels
    (models/region_decode.py) — the same values as the full decode (the terms read nothing
    else, and their normalisers count voxels inside the box), ~20 % fewer FLOPs with the
    shipped VAE. ``region=False`` is the paper's full 64³ decode.
    """
    if not region:
        sdf = decoder(z).float()
        return ni_loss_per_sample(sdf, hand_sdf, tau), contact_loss_per_sample(sdf, contacts)
    # a None box: no hand voxel and no contact, both terms are zero
    return _terms_on_boxes(decoder, z, physics_boxes(hand_sdf, contacts), hand_sdf, contacts, tau)
