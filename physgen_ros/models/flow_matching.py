"""Flow-matching objective (paper eq. flow_loss_pretrain_compact, TRELLIS convention).

Time runs from data to noise: t = 0 is data, t = 1 is noise (DESIGN.md). With σ_min the
minimum noise level and s(t) = σ_min + (1 − σ_min)·t,

    x_t = (1 − t)·x0 + s(t)·ε,        v = dx_t/dt = (1 − σ_min)·ε − x0.

Inverting the pair (x_t, v) for x0 and ε is exact and division-free (derivation: substitute
ε = (v + x0)/(1 − σ_min) into x_t; the x0 coefficient collapses to 1/(1 − σ_min)):

    x̂0 = (1 − σ_min)·x_t − s(t)·v,     ε̂ = x_t + (1 − t)·v.

x̂0 is the one-step clean estimate the physics losses decode and guidance differentiates.
Every random draw takes an explicit ``torch.Generator``.
"""

from __future__ import annotations

import torch

SIGMA_MIN = 1e-5
# TRELLIS's logit-normal time distribution: mean 1 puts most mass at the noisy end (t ≈ 0.73).
TIME_MEAN = 1.0
TIME_STD = 1.0


def _broadcast_time(t: torch.Tensor | float, like: torch.Tensor) -> torch.Tensor:
    """Per-sample times ``(N,)`` (or a scalar) → ``(N, 1, …, 1)`` against ``like``."""
    t = torch.as_tensor(t, dtype=like.dtype, device=like.device)
    if t.ndim == 0:
        return t
    if t.shape != like.shape[:1]:
        raise ValueError(f"times must be a scalar or ({like.shape[0]},), got {tuple(t.shape)}")
    return t.reshape(-1, *([1] * (like.ndim - 1)))


def noise_scale(t: torch.Tensor | float, sigma_min: float = SIGMA_MIN) -> torch.Tensor | float:
    """s(t) = σ_min + (1 − σ_min)·t, the noise coefficient of x_t."""
    return sigma_min + (1.0 - sigma_min) * t


def interpolate(
    x0: torch.Tensor, eps: torch.Tensor, t: torch.Tensor | float, sigma_min: float = SIGMA_MIN
) -> torch.Tensor:
    """x_t = (1 − t)·x0 + s(t)·ε for per-sample times ``t`` ``(N,)`` or a scalar."""
    if x0.shape != eps.shape:
        raise ValueError(f"data {tuple(x0.shape)} and noise {tuple(eps.shape)} differ")
    tb = _broadcast_time(t, x0)
    return (1.0 - tb) * x0 + noise_scale(tb, sigma_min) * eps


def velocity_target(
    x0: torch.Tensor, eps: torch.Tensor, sigma_min: float = SIGMA_MIN
) -> torch.Tensor:
    """v = (1 − σ_min)·ε − x0, the regression target."""
    if x0.shape != eps.shape:
        raise ValueError(f"data {tuple(x0.shape)} and noise {tuple(eps.shape)} differ")
    return (1.0 - sigma_min) * eps - x0


def estimate_x0(
    x_t: torch.Tensor, v: torch.Tensor, t: torch.Tensor | float, sigma_min: float = SIGMA_MIN
) -> torch.Tensor:
    """One-step clean estimate x̂0 = (1 − σ_min)·x_t − s(t)·v (exact inverse of the above)."""
    if x_t.shape != v.shape:
        raise ValueError(f"x_t {tuple(x_t.shape)} and velocity {tuple(v.shape)} differ")
    tb = _broadcast_time(t, x_t)
    return (1.0 - sigma_min) * x_t - noise_scale(tb, sigma_min) * v


def estimate_noise(x_t: torch.Tensor, v: torch.Tensor, t: torch.Tensor | float) -> torch.Tensor:
    """ε̂ = x_t + (1 − t)·v (independent of σ_min)."""
    if x_t.shape != v.shape:
        raise ValueError(f"x_t {tuple(x_t.shape)} and velocity {tuple(v.shape)} differ")
    return x_t + (1.0 - _broadcast_time(t, x_t)) * v


def sample_time(
    n: int,
    generator: torch.Generator,
    mean: float = TIME_MEAN,
    std: float = TIME_STD,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """Logit-normal times ``(n,)``: t = sigmoid(mean + std·z), z ~ N(0, 1)."""
    if generator is None:
        raise ValueError("sample_time needs an explicit torch.Generator (seeded)")
    z = torch.randn(n, generator=generator, device=device)
    return torch.sigmoid(mean + std * z)


def sample_noise(
    shape: tuple[int, ...], generator: torch.Generator, device: torch.device | str | None = None
) -> torch.Tensor:
    """Standard normal ε of ``shape`` from an explicit generator."""
    if generator is None:
        raise ValueError("sample_noise needs an explicit torch.Generator (seeded)")
    return torch.randn(shape, generator=generator, device=device)


def flow_loss_per_sample(v_pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean squared velocity error per sample ``(N,)`` (for time-weighted reductions)."""
    if v_pred.shape != target.shape:
        raise ValueError(
            f"prediction {tuple(v_pred.shape)} and target {tuple(target.shape)} differ"
        )
    return (v_pred - target).pow(2).flatten(1).mean(dim=1)


def flow_loss(v_pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """L_FM: mean squared velocity error over batch and elements (TRELLIS's MSE)."""
    return flow_loss_per_sample(v_pred, target).mean()


def training_pair(
    x0: torch.Tensor,
    generator: torch.Generator,
    sigma_min: float = SIGMA_MIN,
    mean: float = TIME_MEAN,
    std: float = TIME_STD,
    eps: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Draw (t, ε) for a batch of latents and return ``(x_t, t, target, ε)``.

    Times are drawn before noise, so one seed fixes both in a fixed order. ``eps``: the noise
    paired with ``x0`` (reflow, ``train/reflow.py``) instead of a fresh draw.
    """
    t = sample_time(x0.shape[0], generator, mean, std, device=x0.device).to(x0.dtype)
    if eps is None:
        eps = sample_noise(tuple(x0.shape), generator, device=x0.device).to(x0.dtype)
    elif eps.shape != x0.shape:
        raise ValueError(f"paired noise {tuple(eps.shape)} does not match x0 {tuple(x0.shape)}")
    return interpolate(x0, eps, t, sigma_min), t, velocity_target(x0, eps, sigma_min), eps
