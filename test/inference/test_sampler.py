"""Guided Euler sampler on tiny models: the time grid, determinism, guidance lowers the energy."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from physgen_ros.geometry.grid import voxel_centers
from physgen_ros.inference.sampler import PhysicsTargets, physics_energy, sample
from physgen_ros.inference.sampler_config import GuidanceConfig, SamplerConfig, time_grid
from physgen_ros.models.flow import FlowTransformer
from physgen_ros.models.flow_config import flow_tiny
from physgen_ros.models.vae import StructureVAE, vae_tiny


@pytest.fixture(scope="module")
def models():
    torch.manual_seed(0)
    torch.set_num_threads(1)
    flow = FlowTransformer(flow_tiny()).eval()
    # the zero-initialised output layer would make v ≡ 0; give the untrained model a field
    with torch.no_grad():
        flow.out_layer.weight.normal_(0, 0.05)
    vae = StructureVAE(vae_tiny()).eval()
    canvas = flow.cfg.image.canvas
    image = torch.rand(1, 3, canvas, canvas, generator=torch.Generator().manual_seed(1))
    mask = torch.ones(1, 1, canvas, canvas)
    hand_latent = torch.randn(1, 8, 16, 16, 16, generator=torch.Generator().manual_seed(2))
    with torch.no_grad():
        cond = flow.encode(image, mask, 1 - mask, hand_latent, torch.zeros(1, 2, 64, 64, 64))
    pts = torch.from_numpy(voxel_centers(64).astype(np.float32))
    hand = (torch.linalg.norm(pts - torch.tensor([0.3, 0.0, 0.0]), dim=-1) - 0.4)[None, None]
    contacts = torch.zeros(1, 1, 64, 64, 64)
    contacts[0, 0, 32, 32, 10:14] = 1
    return flow, vae, cond, PhysicsTargets(hand, contacts)


def test_time_grid_is_warped_from_one_to_zero():
    ts = time_grid(25, 3.0)
    assert ts[0] == 1.0 and ts[-1] == 0.0 and len(ts) == 26
    assert (ts[1:] < ts[:-1]).all()
    t = 1 - 5 / 25
    assert float(ts[5]) == pytest.approx(3 * t / (1 + 2 * t))


def test_same_seed_same_sample_whatever_k(models):
    flow, vae, cond, targets = models
    cfg = SamplerConfig(steps=6, guidance=GuidanceConfig(start_step=2))
    a = sample(flow, vae, cond, cfg, [7], targets)
    b = sample(flow, vae, cond, cfg, [7], targets)
    c = sample(flow, vae, cond, cfg, [7, 8], targets)
    torch.testing.assert_close(a.latents, b.latents, rtol=0, atol=0)
    torch.testing.assert_close(a.latents[0], c.latents[0], rtol=1e-5, atol=1e-5)
    assert not torch.allclose(c.latents[0], c.latents[1])
    assert c.best == int(torch.argmin(c.energy)) and c.energy.shape == (2,)


def test_early_selection_finishes_the_seed_with_the_lowest_first_estimate(models):
    """select = early: the K first-gradient energies rank the seeds, the lowest runs on alone
    and ends exactly where its own K = 1 run ends; final ranks all K at the end."""
    flow, vae, cond, targets = models
    g = GuidanceConfig(start_step=2, eta=3e-3, rho=0.05, interval=2, select="early")
    cfg = SamplerConfig(steps=6, guidance=g)
    seeds = [11, 12, 13]
    early = sample(flow, vae, cond, cfg, seeds, targets)
    alone = [sample(flow, vae, cond, cfg, [s], targets) for s in seeds]
    first = torch.tensor([a.history[0]["energy"] for a in alone])
    assert early.ranked_energy.shape == (3,)
    torch.testing.assert_close(early.ranked_energy, first, rtol=1e-4, atol=1e-7)
    j = int(torch.argmin(first))
    assert early.best == j and early.kept == (j,) and early.latents.shape[0] == 1
    torch.testing.assert_close(early.latents, alone[j].latents, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(early.best_sdf(), alone[j].sdf[0], rtol=1e-4, atol=1e-5)
    final = sample(flow, vae, cond, SamplerConfig(steps=6, guidance=GuidanceConfig(
        **{**g.__dict__, "select": "final"})), seeds, targets)
    assert final.kept == (0, 1, 2) and final.latents.shape[0] == 3
    assert final.best == int(torch.argmin(final.energy))
    torch.testing.assert_close(final.best_sdf(), final.sdf[final.best], rtol=0, atol=0)
    # nothing to rank on without targets: every seed runs to the end
    plain = sample(flow, vae, cond, cfg, seeds, None)
    assert plain.latents.shape[0] == 3 and plain.best == 0
    with pytest.raises(ValueError, match="select"):
        GuidanceConfig(select="middle")


def test_region_decode_samples_what_the_full_decode_does(models):
    """Guidance through the box decode (the default) follows the paper's full-decode path."""
    flow, vae, cond, targets = models
    base = GuidanceConfig(start_step=1, eta=3e-3, rho=0.05)
    runs = {
        region: sample(flow, vae, cond, SamplerConfig(steps=5, guidance=GuidanceConfig(
            **{**base.__dict__, "region_decode": region})), [3], targets)
        for region in (True, False)
    }
    assert len(runs[True].history) == 4
    torch.testing.assert_close(runs[True].latents, runs[False].latents, rtol=1e-4, atol=1e-5)
    for a, b in zip(runs[True].history, runs[False].history, strict=True):
        assert a["energy"] == pytest.approx(b["energy"], rel=1e-4)


def test_a_distilled_decoder_guides_and_only_when_given(models):
    """guidance.decoder = distilled runs the energy through the given decoder: one equal to
    the VAE's guides exactly as the VAE's; without one it is an error, and the final decode
    stays the VAE's."""
    from physgen_ros.models.vae import Decoder

    flow, vae, cond, targets = models
    guide = Decoder(vae.cfg)
    guide.load_state_dict(vae.decoder.state_dict())
    g = GuidanceConfig(start_step=1, eta=3e-3, rho=0.05, interval=2)
    # fp32: the check below decodes in fp32 (auto is bf16 on a bf16 CPU)
    full = sample(flow, vae, cond, SamplerConfig(steps=4, guidance=g, precision="fp32"), [5],
                  targets)
    cfg = SamplerConfig(steps=4, precision="fp32",
                        guidance=GuidanceConfig(**{**g.__dict__, "decoder": "distilled"}))
    same = sample(flow, vae, cond, cfg, [5], targets, guide=guide)
    torch.testing.assert_close(same.latents, full.latents, rtol=0, atol=0)
    with torch.no_grad():
        for p in guide.parameters():
            p.mul_(0.5)
    other = sample(flow, vae, cond, cfg, [5], targets, guide=guide)
    assert not torch.allclose(other.latents, full.latents)
    with torch.no_grad():
        torch.testing.assert_close(other.sdf, vae.decode(other.latents), rtol=0, atol=1e-6)
    with pytest.raises(ValueError, match="no guidance decoder"):
        sample(flow, vae, cond, cfg, [5], targets)
    with pytest.raises(ValueError, match="guidance decoder must be one of"):
        GuidanceConfig(decoder="tiny")


class PointMassFlow:
    """The exact flow-matching velocity of a data distribution concentrated at ``x_star``.

    Unguided Euler sampling then lands on ``x_star`` whatever the seed, which makes the effect
    of guidance measurable against a known outcome.
    """

    def __init__(self, x_star, cfg):
        self.x_star, self.cfg = x_star, cfg

    def with_kv_cache(self, cond):  # no cross-attention: nothing to cache
        return cond

    def velocity(self, x_t, t, cond):
        t = torch.as_tensor(t, dtype=x_t.dtype).reshape(-1, 1, 1, 1, 1)
        sigma = 1e-5 + (1 - 1e-5) * t
        eps = (x_t - (1 - t) * self.x_star) / sigma
        return (1 - 1e-5) * eps - self.x_star


def test_guidance_lowers_interpenetration_and_contact_energy(models):
    flow, vae, cond, targets = models
    # the data: the latent of an object that overlaps the hand and misses the contacts
    pts = torch.from_numpy(voxel_centers(64).astype(np.float32))
    obj = (torch.linalg.norm(pts - torch.tensor([0.1, 0.0, 0.0]), dim=-1) - 0.35)[None, None]
    with torch.no_grad():
        x_star = vae.encode(obj, sample=False)[0]
    exact = PointMassFlow(x_star, flow.cfg)
    seeds = [0, 1]
    # step sizes for this untrained, sharply curved decoder (unit-RMS gradients)
    on = SamplerConfig(
        steps=8,
        guidance=GuidanceConfig(start_step=0, eta=3e-3, rho=0.05, beta=0.5, lambda_ni=5.0),
    )
    off = SamplerConfig(steps=8, guidance=GuidanceConfig(enabled=False))
    guided = sample(exact, vae, cond, on, seeds, targets)
    plain = sample(exact, vae, cond, off, seeds, targets)
    torch.testing.assert_close(plain.latents, x_star.expand(2, -1, -1, -1, -1), atol=1e-3, rtol=0)
    assert (guided.ni < plain.ni).all() and (guided.contact < plain.contact).all()
    assert guided.history and not plain.history
    # the trust region holds at every guided step (the projection may add a little)
    assert all(h["theta_over_v"] <= 0.05 * 1.05 for h in guided.history)


def test_energy_closed_form_and_errors(models):
    flow, vae, cond, targets = models
    obj = targets.hand_sdf.clone()  # the object exactly filling the hand
    e, ni, c = physics_energy(obj, targets, GuidanceConfig(lambda_ni=2.0, lambda_c=0.5))
    inside = obj < 0
    assert ni[0] == pytest.approx(float((0.1 * torch.tanh(-obj[inside] / 0.1)).mean()), rel=1e-5)
    assert c[0] == pytest.approx(float(obj.abs()[targets.contacts > 0].mean()), rel=1e-5)
    assert e[0] == pytest.approx(float(2.0 * ni[0] + 0.5 * c[0]), rel=1e-6)
    with pytest.raises(ValueError, match="at least one seed"):
        sample(flow, vae, cond, SamplerConfig(steps=2), [], targets)
    with pytest.raises(ValueError, match="steps must be ≥ 1"):
        SamplerConfig(steps=0)


class TwoPointFlow:
    """The exact flow-matching velocity of data at ``+a`` or ``-a`` (equal weights): its
    ODE paths bend while the posterior over the two points is undecided, so solvers differ."""

    def __init__(self, a, cfg):
        self.a, self.cfg = a, cfg

    def with_kv_cache(self, cond):  # no cross-attention: nothing to cache
        return cond

    def velocity(self, x_t, t, cond):
        t = torch.as_tensor(t, dtype=x_t.dtype).reshape(-1, 1, 1, 1, 1)
        sigma = 1e-5 + (1 - 1e-5) * t
        logits = [-((x_t - (1 - t) * c) ** 2).flatten(1).sum(1) / (2 * sigma.flatten() ** 2)
                  for c in (self.a, -self.a)]
        w = torch.softmax(torch.stack(logits), dim=0).reshape(2, -1, 1, 1, 1, 1)
        return sum(w[i] * ((1 - 1e-5) * (x_t - (1 - t) * c) / sigma - c)
                   for i, c in enumerate((self.a, -self.a)))


def test_heun_is_closer_to_the_exact_path_than_euler_at_the_same_cost(models):
    flow, vae, cond, _ = models
    # two points 3 apart along one latent coordinate: the noise along it decides late
    a = torch.zeros((1, flow.cfg.latent_channels) + (flow.cfg.latent_resolution,) * 3)
    a[0, 0, 0, 0, 0] = 1.5
    exact_flow = TwoPointFlow(a, flow.cfg)

    def run(steps, solver):
        cfg = SamplerConfig(steps=steps, cfg_strength=0.0, solver=solver,
                            guidance=GuidanceConfig(enabled=False))
        return sample(exact_flow, vae, cond, cfg, [0, 1], None).latents

    reference = run(2000, "euler")

    def error(steps, solver):
        return float((run(steps, solver) - reference).abs().max())

    # equal transformer calls: Heun 8 steps = 15 calls, Heun 13 = 25 (the shipped Euler's)
    assert error(8, "heun") < 0.5 * error(15, "euler")
    assert error(13, "heun") < 0.5 * error(25, "euler")
    # its last step is a plain Euler step to t = 0: on a coarse grid that step dominates
    # (measured: Heun 4 is worse than Euler 8 here), so fewer steps need the study
    assert error(200, "heun") < 1e-4
    with pytest.raises(ValueError, match="solver"):
        SamplerConfig(solver="rk4")


def test_final_contact_correction_lowers_the_contact_energy_and_is_off_by_default(models):
    """The Polyak steps on the final latent (sampler docstring, "Final contact correction"):
    L_C falls with each step, the first step removes about γ of it (first order), the cap
    bounds each step, and 0 steps (the default) is the paper's sampler unchanged."""
    from physgen_ros.inference.physics import contact_loss_per_sample
    from physgen_ros.inference.sampler import _contact_correction

    flow, vae, cond, targets = models
    base = GuidanceConfig(start_step=2, eta=3e-3, rho=0.05)
    assert base.final_contact_steps == 0
    plain = sample(flow, vae, cond, SamplerConfig(steps=4, guidance=base), [3], targets)
    x = plain.latents

    def l_c(z):
        with torch.no_grad():
            return float(contact_loss_per_sample(vae.decode(z), targets.contacts)[0])

    before = l_c(x)
    one = _contact_correction(vae.decoder, x, targets,
                              GuidanceConfig(final_contact_steps=1, final_contact_gamma=0.5,
                                             final_contact_max=10.0))
    # a small step (γ = 0.5 of L_C to first order) on a smooth decoder: close to the line
    assert before * 0.3 < l_c(one) < before * 0.8
    three = _contact_correction(vae.decoder, x, targets,
                                GuidanceConfig(final_contact_steps=3, final_contact_max=10.0))
    assert l_c(three) < l_c(one)
    capped = _contact_correction(vae.decoder, x, targets,
                                 GuidanceConfig(final_contact_steps=1, final_contact_max=1e-3))
    rms = lambda t: float(t.pow(2).mean().sqrt())  # noqa: E731
    assert rms(capped - x) == pytest.approx(1e-3 * rms(x), rel=1e-3)
    # no contacts: nothing moves
    untouched = PhysicsTargets(targets.hand_sdf, torch.zeros_like(targets.contacts))
    none = _contact_correction(vae.decoder, x, untouched, GuidanceConfig(final_contact_steps=2))
    assert torch.equal(none, x)
    # through sample(): the same seed, then corrected
    cfg = SamplerConfig(steps=4, guidance=replace(base, final_contact_steps=2))
    fixed = sample(flow, vae, cond, cfg, [3], targets)
    assert float(fixed.contact[0]) < float(plain.contact[0])
    with pytest.raises(ValueError, match="final_contact"):
        GuidanceConfig(final_contact_steps=-1)
