"""Structure-VAE shapes and gradients, and its loss terms against closed forms."""

import numpy as np
import pytest
import torch

from physgen_ros.geometry.grid import voxel_centers
from physgen_ros.models.vae import VAE_PRESETS, StructureVAE, VAEConfig, vae_tiny
from physgen_ros.models.vae_loss import (
    VAELossConfig,
    eikonal_loss,
    kl_loss,
    normal_loss,
    sdf_gradient,
    truncated_l1,
    vae_loss,
)

R = 32


def sphere(radius=0.5, center=(0.05, -0.1, 0.0), res=R):
    pts = voxel_centers(res)
    d = np.linalg.norm(pts - np.asarray(center), axis=-1) - radius
    return torch.from_numpy(d.astype(np.float32))[None, None]


def test_tiny_vae_shapes_and_backward():
    torch.manual_seed(0)
    cfg = VAEConfig(resolution=R, channels=(4, 8, 8), blocks=(1, 1, 1), middle_blocks=1)
    vae = StructureVAE(cfg)
    x = torch.cat([sphere(), sphere(0.3)])
    recon, mean, logvar = vae(x)
    assert recon.shape == x.shape
    assert mean.shape == logvar.shape == (2, 8, R // 4, R // 4, R // 4)
    loss, terms = vae_loss(recon, x, mean, logvar, VAELossConfig())
    loss.backward()
    grads = [p.grad for p in vae.parameters() if p.requires_grad]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)
    assert set(terms) == {"l1", "eikonal", "normal", "kl"}


def test_presets_build_and_latent_is_8x16():
    vae = StructureVAE(vae_tiny())
    mean, _ = vae.encoder(torch.zeros(1, 1, 64, 64, 64))
    assert mean.shape == (1, 8, 16, 16, 16)
    assert set(VAE_PRESETS) == {"tiny", "small", "base"}


def test_residual_blocks_start_as_identity():
    vae = StructureVAE(vae_tiny())
    block = vae.encoder.body[1]
    x = torch.randn(1, 4, 8, 8, 8)
    torch.testing.assert_close(block(x), x)


def test_encode_without_sampling_is_deterministic():
    vae = StructureVAE(vae_tiny())
    x = sphere(res=64)
    z1, mean, _ = vae.encode(x, sample=False)
    z2, _, _ = vae.encode(x, sample=False)
    torch.testing.assert_close(z1, mean)
    torch.testing.assert_close(z1, z2)
    g1, g2 = torch.Generator().manual_seed(3), torch.Generator().manual_seed(3)
    torch.testing.assert_close(vae.encode(x, generator=g1)[0], vae.encode(x, generator=g2)[0])
    with pytest.raises(ValueError, match=r"\(N, 1, 64, 64, 64\)"):
        vae.encode(torch.zeros(1, 1, 32, 32, 32))


def test_gradient_stencil_of_a_linear_field():
    pts = torch.from_numpy(voxel_centers(R).astype(np.float32))
    field = (0.3 * pts[..., 0] - 0.2 * pts[..., 1] + 0.9 * pts[..., 2])[None, None]
    g = sdf_gradient(field)
    assert g.shape == (1, 3, R - 2, R - 2, R - 2)
    torch.testing.assert_close(g.mean(dim=(2, 3, 4))[0], torch.tensor([0.3, -0.2, 0.9]))


def test_eikonal_of_exact_sphere_sdf_is_near_zero():
    assert eikonal_loss(sphere()) < 2e-3
    # a field that is twice too steep is penalised by (2 − 1)² = 1
    assert eikonal_loss(2 * sphere()) == pytest.approx(1.0, abs=0.01)


def test_normal_term_closed_forms():
    s = sphere()
    assert normal_loss(s, s) == pytest.approx(0.0, abs=1e-6)
    assert normal_loss(-s, s) == pytest.approx(2.0, abs=1e-5)  # opposite normals
    # scaling does not change directions (above the floor on the predicted gradient)
    assert normal_loss(3 * s, s) == pytest.approx(0.0, abs=1e-6)
    assert normal_loss(0.2 * s, s) == pytest.approx(0.0, abs=1e-6)
    # below it, a flat prediction's cosine is damped linearly: ‖∇Ŝ‖ / floor = 0.5 at 0.05·s
    assert normal_loss(0.05 * s, s) == pytest.approx(0.5, abs=0.01)  # FD norms are ≈ 0.99


def test_normal_term_gradient_is_bounded_on_a_flat_prediction():
    # A flat prediction with tiny noise (what random weights under truncation give): the
    # plain cosine's derivative grows as 1/‖∇Ŝ‖; the floored one stays bounded.
    s = sphere()
    torch.manual_seed(0)
    flat = (1e-6 * torch.randn_like(s)).requires_grad_(True)
    normal_loss(flat, s).backward()
    band_voxels = int((s.abs() < 2 * 2.0 / R).sum())
    # |∂/∂Ŝ| per voxel ≤ (stencil weight 0.5 / h) · (1 / floor) · 6 neighbours / band size
    bound = 6 * 0.5 / (2.0 / R) / 0.1 / band_voxels
    assert float(flat.grad.abs().max()) <= bound * 1.01


def test_kl_closed_form():
    assert kl_loss(torch.zeros(2, 8, 4, 4, 4), torch.zeros(2, 8, 4, 4, 4)) == 0
    mean = torch.full((1, 1, 1, 1, 2), 2.0)
    assert kl_loss(mean, torch.zeros_like(mean)) == pytest.approx(4.0)  # 2 · ½ · 2²


def test_truncated_l1_ignores_far_field_distances_but_not_signs():
    s = sphere()
    delta = 4 * 2.0 / R
    far = s.abs() > delta
    # far-field distances off by a lot, same side of the surface: no loss
    off = torch.where(far, s * 3.0, s)
    assert truncated_l1(off, s, delta) == 0.0
    assert truncated_l1(off, s, 0.0) > 0.01  # untruncated: penalised
    # a wrong sign far outside costs 2δ per flipped voxel
    flipped = torch.where(far & (s > 0), -s, s)
    expected = (2 * delta) * float((far & (s > 0)).float().mean())
    assert truncated_l1(flipped, s, delta) == pytest.approx(expected, rel=1e-4)


def test_truncated_eikonal_only_counts_the_band():
    s = sphere()
    delta = 4 * 2.0 / R
    # a field that is exact in the band and flat (truncated) outside: no eikonal penalty there
    flat = s.clamp(-delta, delta)
    cfg = VAELossConfig(truncation_voxels=4.0)
    m = torch.zeros(1, 8, 2, 2, 2)
    _, terms = vae_loss(flat, s, m, m, cfg)
    assert terms["l1"] == 0.0
    assert terms["eikonal"] < 0.05
    _, plain = vae_loss(flat, s, m, m, VAELossConfig())
    assert plain["eikonal"] > 0.3  # untruncated, the flat far field violates |∇S| = 1
    with pytest.raises(ValueError, match="truncation_voxels"):
        VAELossConfig(truncation_voxels=-1.0)


def test_bf16_objective_is_close_to_fp32():
    from physgen_ros.train.vae import VAEObjective

    torch.manual_seed(0)
    vae = StructureVAE(vae_tiny())
    for p in vae.parameters():  # non-trivial residual branches
        torch.nn.init.normal_(p, std=0.05) if p.ndim > 1 else None
    x = torch.cat([sphere(), sphere(0.3)])
    x = torch.nn.functional.interpolate(x, size=64, mode="trilinear")
    with torch.no_grad():
        loss32, _ = VAEObjective(vae, VAELossConfig(), "fp32").eval()(x)
        loss16, _ = VAEObjective(vae, VAELossConfig(), "bf16").eval()(x)
    assert loss16.dtype == torch.float32
    assert float(loss16) == pytest.approx(float(loss32), rel=0.05)
    with pytest.raises(ValueError, match="precision"):
        VAEObjective(vae, VAELossConfig(), "fp8")
