"""The Structure-VAE objective (eq. total_geom_vae): L1 + eikonal + normal consistency + KL.

Gradients come from a fixed 3×3×3 central-difference stencil (eqs. eikonal_loss, normal_loss),
applied without padding, so they exist only on the interior: the one-voxel rim is dropped, as
the paper does to avoid padding artefacts. SDFs are in normalised grid units and the stencil
divides by the voxel size h = 2/R, so an exact SDF has ‖∇S‖ = 1.

Truncation (``truncation_voxels`` = δ/h, 0 turns it off): the data engine stores full-grid
SDFs, but the objects fill ~2 % of the grid, so an untruncated L1 spends the model's capacity on
the far field while the occupancy (and every physics term: L_NI saturates at τ = 0.1, L_C looks
at the surface) depends only on the band near the surface. With δ > 0 the L1 compares
``clamp(Ŝ, −δ, δ)`` with ``clamp(S, −δ, δ)`` (DeepSDF's clamped L1: the sign is still enforced
everywhere, distances only within δ) and the eikonal term is taken where |S| < δ, the only
place the truncated target is a distance field. The shipped `small` preset uses δ = 4 voxels
(0.125 in grid units, above τ = 0.1 so interior saturation is unaffected).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F


@dataclass(frozen=True)
class VAELossConfig:
    """Weights of eq. (total_geom_vae); ``band_voxels`` is the 2h of the normal term."""

    l1: float = 1.0
    eikonal: float = 0.1
    normal: float = 0.1
    kl: float = 1e-6
    band_voxels: float = 2.0
    truncation_voxels: float = 0.0

    def __post_init__(self) -> None:
        if self.truncation_voxels < 0 or self.band_voxels <= 0:
            raise ValueError(
                f"band_voxels must be > 0 and truncation_voxels ≥ 0, got {self.band_voxels}, "
                f"{self.truncation_voxels}"
            )

    def to_dict(self) -> dict:
        return asdict(self)


def _stencil(dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """(3, 1, 3, 3, 3) central differences along x, y, z of a [z, y, x] volume."""
    k = torch.zeros(3, 1, 3, 3, 3, dtype=dtype, device=device)
    k[0, 0, 1, 1, 2], k[0, 0, 1, 1, 0] = 0.5, -0.5  # d/dx (last axis)
    k[1, 0, 1, 2, 1], k[1, 0, 1, 0, 1] = 0.5, -0.5  # d/dy
    k[2, 0, 2, 1, 1], k[2, 0, 0, 1, 1] = 0.5, -0.5  # d/dz
    return k


def sdf_gradient(sdf: torch.Tensor) -> torch.Tensor:
    """Interior finite-difference gradient.

    Parameters
    ----------
    sdf : (N, 1, R, R, R) tensor
        SDF in normalised units, [z, y, x].

    Returns
    -------
    (N, 3, R-2, R-2, R-2) tensor: (∂x, ∂y, ∂z) per unit of normalised length.
    """
    if sdf.ndim != 5 or sdf.shape[1] != 1:
        raise ValueError(f"sdf must be (N, 1, R, R, R), got {tuple(sdf.shape)}")
    h = 2.0 / sdf.shape[-1]
    return F.conv3d(sdf, _stencil(sdf.dtype, sdf.device)) / h


def interior(x: torch.Tensor) -> torch.Tensor:
    """Drop the one-voxel rim of ``(N, C, R, R, R)`` to match :func:`sdf_gradient`."""
    return x[..., 1:-1, 1:-1, 1:-1]


def eikonal_loss(pred: torch.Tensor, where: torch.Tensor | None = None) -> torch.Tensor:
    """Eq. (eikonal_loss): mean over interior voxels of (‖∇Ŝ‖ − 1)², or over the interior
    voxels where the boolean ``(N, R-2, R-2, R-2)`` mask ``where`` holds."""
    err = (sdf_gradient(pred).norm(dim=1) - 1.0) ** 2
    if where is None:
        return err.mean()
    if not where.any():
        return pred.sum() * 0.0
    return err[where].mean()


def truncated_l1(pred: torch.Tensor, target: torch.Tensor, delta: float) -> torch.Tensor:
    """Mean |clamp(Ŝ, −δ, δ) − clamp(S, −δ, δ)|; plain L1 when ``delta`` is 0."""
    if delta <= 0:
        return (pred - target).abs().mean()
    return (pred.clamp(-delta, delta) - target.clamp(-delta, delta)).abs().mean()


#: Floor on the predicted gradient's norm in the normal term's cosine (an exact SDF has 1).
#: Without it the cosine's derivative grows as 1/‖∇Ŝ‖ where the prediction is flat: from
#: random weights under the truncated objective the prediction is flat (clamped at ±δ) almost
#: everywhere, the gradient norm reached 3–4·10⁴ and, clipped to 1, the normal term stayed
#: at 1.0 for 100 steps; with the floor the norm is ~1 and it falls (0.86 at
#: step 100). Only flat predictions see it: for ‖∇Ŝ‖ ≥ 0.1 this is the plain cosine.
NORMAL_GRAD_FLOOR = 0.1


def normal_loss(pred: torch.Tensor, target: torch.Tensor, band_voxels: float = 2.0) -> torch.Tensor:
    """Eq. (normal_loss): mean of 1 − cos(∇Ŝ, ∇S) over interior voxels with |S| < band
    (the predicted gradient's norm floored at :data:`NORMAL_GRAD_FLOOR` in the cosine)."""
    gp, gt = sdf_gradient(pred), sdf_gradient(target)
    band = interior(target).abs()[:, 0] < band_voxels * 2.0 / target.shape[-1]
    norms = gp.norm(dim=1).clamp(min=NORMAL_GRAD_FLOOR) * gt.norm(dim=1).clamp(min=1e-8)
    cos = (gp * gt).sum(dim=1) / norms
    if not band.any():
        return pred.sum() * 0.0
    return (1.0 - cos)[band].mean()


def kl_loss(mean: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
    """KL(N(μ, σ²) ‖ N(0, I)), summed over latent entries, averaged over the batch."""
    kl = 0.5 * (mean**2 + logvar.exp() - 1.0 - logvar)
    return kl.flatten(1).sum(dim=1).mean()


def vae_loss(
    pred: torch.Tensor,
    target: torch.Tensor,
    mean: torch.Tensor,
    logvar: torch.Tensor,
    cfg: VAELossConfig,
) -> tuple[torch.Tensor, dict[str, float]]:
    """Eq. (total_geom_vae); returns the total and its terms (floats, for logging)."""
    if pred.shape != target.shape:
        raise ValueError(f"prediction {tuple(pred.shape)} and target {tuple(target.shape)} differ")
    delta = cfg.truncation_voxels * 2.0 / target.shape[-1]
    where = interior(target).abs()[:, 0] < delta if delta > 0 else None
    terms = {
        "l1": truncated_l1(pred, target, delta),
        "eikonal": eikonal_loss(pred, where),
        "normal": normal_loss(pred, target, cfg.band_voxels),
        "kl": kl_loss(mean, logvar),
    }
    total = (
        cfg.l1 * terms["l1"]
        + cfg.eikonal * terms["eikonal"]
        + cfg.normal * terms["normal"]
        + cfg.kl * terms["kl"]
    )
    return total, {k: float(v.detach()) for k, v in terms.items()}
