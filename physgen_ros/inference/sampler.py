"""Guided Stage A sampling: explicit Euler with classifier-free and physics guidance.

Paper, "Physical guidance at inference", eqs. (oc_euler), (oc_energy), (oc_theta_update):

    x_{k+1} = x_k − Δt_k (v_θ(x_k, t_k; cond) + θ_k)
    E(x_k)  = λ_NI L_NI(Ŝ_o, S_h) + λ_C L_C(Ŝ_o, T)
    θ_{k+1} = β θ_k + η g_k,  g_k = ∇_{x_k} E(x_k)

with Ŝ_o the frozen VAE decoder applied to the one-step clean estimate
x̂0 = (1 − σ_min) x_k − s(t_k) v. Choices where the paper is vague (stated once here):

- The velocity is treated as a constant when differentiating E (no backward pass through the
  transformer): ∂x̂0/∂x_k = (1 − σ_min) I, so g_k costs one decoder forward + backward.
- Gradient normalisation: g_k is scaled to unit RMS per sample before the update, so η is in
  the units of the velocity (RMS ≈ 1 for unit-variance latents).
- Trust region: ‖θ_k‖ ≤ ρ ‖v‖ per sample.
- Projection (optional): if the step direction would raise the contact energy to first order,
  i.e. (v + θ)·∇L_C < 0, the component along ∇L_C is removed so the step leaves L_C unchanged
  to first order.
- Guidance starts at step k0 (the supplementary's figure: early steps are too noisy to steer).
- Time grid: t from 1 to 0 in N uniform steps, warped by TRELLIS's t' = s t / (1 + (s − 1) t),
  s = 3; CFG (1 + w) v_c − w v_u only for t ∈ [0.5, 1] (TRELLIS).
- Best-of-K: K seeds run as one batch; each sample's final physics energy (on its decoded
  final latent) ranks them (``guidance.select = "final"``). Beyond the paper (issue 15: K = 4
  cost 2.7-3.3x K = 1, all of it linear in K): ``select = "early"`` ranks them by the energy
  of the first fresh guidance gradient's estimate x̂0, which guidance computes anyway, and
  only the lowest goes on, so K = 4 costs the K = 1 run plus 3 x (start_step transformer
  steps + one gradient), ~1.5-1.7x. At K = 1 both are the same run. An early estimate
  predicts the final energy less well than the final decode does, but the choice is never
  worse than a seed drawn at random: selection cannot make K > 1 worse in expectation than
  K = 1. Without guidance (nothing to rank on) every K runs to the end.
- Cost (beyond the paper): each fresh g_k costs a 64³ decode plus its backward, more than a
  transformer call. ``interval`` = n computes a fresh g_k every n-th guided step and reuses
  the last one in between (θ keeps its momentum update); n = 1 is the paper's scheme.
  ``region_decode`` (default) decodes only the box of hand-interior and contact voxels that
  E reads (``models/region_decode.py``): the same E and ∇E to float rounding, the decoder's
  16³ trunk in full and its local head on the box (~20 % fewer FLOPs per gradient with the
  shipped VAE); False is the paper's full 64³ decode. Two exact savings in the transformer
  (the SDF stays bit-identical): the condition's cross-attention K/V projections are computed
  once (``FlowTransformer.with_kv_cache``), and CFG's null rows skip their cross-attentions (a
  null context's output is a constant; ``models/flow.py``).
- Precision: ``precision = "auto"`` (default) runs the transformer and the decoder under
  bfloat16 autocast only where this machine does bf16 faster (``models/precision.py``: ~3×
  on AMX CPUs, 3–50× slower where it is emulated); ``"bf16"`` / ``"fp32"`` force it.
  Energies, θ and the Euler update stay float32.
- Hand-pose refinement (beyond the paper, ``physgen_ros.inference.hand_refine``): a bounded rigid
  offset of the hand optimised on the same decoded estimates; the targets follow it.
- Solver (beyond the paper, for issue 15's cost study): ``solver = "euler"`` is the paper's and
  TRELLIS's; ``"heun"`` is Heun's second-order method (Karras et al. 2022, Alg. 1 without
  churn): the velocity at the Euler proposal x' = x − Δt (v + θ), at t_{k+1}, is averaged with
  v, two transformer calls a step (one for the last step, which ends at t = 0). θ is the
  one computed at t_k and added to both velocities; the guidance schedule counts steps as
  before. Heun with N steps costs 2N − 1 transformer calls. On the exact velocity of a
  two-point distribution (test_sampler.py) Heun 8 / 13 beats Euler 15 / 25 at equal calls,
  but Heun 4 loses to Euler 8: its last step, a plain Euler step to t = 0 (the velocity at
  t = 0 is stiff), spans [0.5, 0] on the warped 4-step grid. Unchanged default: Euler.
- Final contact correction (beyond the paper, for the reflow student): a few-step sampler
  gets few fresh guidance gradients, and its surface ends ~1 voxel off the touched points
  (contact residual 5.2 mm for the 6-step student on grasp_val, 2.8 for 25 steps). With
  ``final_contact_steps`` = n > 0, n Polyak steps on the final latent x (= x̂0 at t = 0)
  follow the loop: x ← x − γ L_C / ‖∇L_C‖² ∇L_C, the step that removes the fraction γ of
  L_C to first order (L_C's minimum is 0, so Polyak's step size needs no tuning of a
  learning rate), its RMS capped at ``final_contact_max`` × RMS(x). ∇L_C goes through the
  energy decoder on the contact voxels' box only (``decoded_contact_terms``): far cheaper
  than a guidance gradient, whose box spans the hand. ``final_contact_lambda_ni`` > 0 adds
  λ L_NI over the hand-interior voxels inside that box (the fingertips, decoded anyway),
  so the pull onto the contacts does not push the object into them: E_c = L_C + λ L_NI_box
  takes L_C's place in the step.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import torch

from physgen_ros.inference.hand_refine import HandPoseRefiner
from physgen_ros.inference.physics import (
    contact_loss_per_sample,
    decoded_contact_terms,
    decoded_physics_terms,
    ni_loss_per_sample,
)
from physgen_ros.inference.sampler_config import (
    GuidanceConfig,
    SamplerConfig,
    seed_noise,
    time_grid,
)
from physgen_ros.models.flow import FlowTransformer, guided_velocity
from physgen_ros.models.flow_condition import FlowCondition, null_condition
from physgen_ros.models.flow_matching import SIGMA_MIN, estimate_x0
from physgen_ros.models.precision import autocast, resolve_precision
from physgen_ros.models.vae import Decoder, StructureVAE


@dataclass(frozen=True)
class PhysicsTargets:
    """What the energy compares the decoded object against, on the sampling grid.

    ``hand_sdf`` S_h ``(1, 1, R, R, R)`` and ``contacts`` C ``(1, 1, R, R, R)`` in {0, 1}, both
    broadcast over the K samples.
    """

    hand_sdf: torch.Tensor
    contacts: torch.Tensor


def physics_energy(
    object_sdf: torch.Tensor, targets: PhysicsTargets, cfg: GuidanceConfig
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per-sample (E, L_NI, L_C), each ``(K,)``, eq. (oc_energy)."""
    k = object_sdf.shape[0]
    hand = targets.hand_sdf.expand(k, -1, -1, -1, -1)
    contacts = targets.contacts.expand(k, -1, -1, -1, -1)
    l_ni = ni_loss_per_sample(object_sdf, hand, cfg.tau)
    l_c = contact_loss_per_sample(object_sdf, contacts)
    return cfg.lambda_ni * l_ni + cfg.lambda_c * l_c, l_ni, l_c


@dataclass(frozen=True, eq=False)
class SampleResult:
    """The sampled latents that ran to the end, their decoded SDFs and the record of the run.

    Rows of ``latents``, ``sdf``, ``energy``, ``ni`` and ``contact`` are the seeds in ``kept``
    (all K with ``select = "final"``, the chosen one with ``"early"``).
    """

    latents: torch.Tensor  # (K', C, r, r, r)
    sdf: torch.Tensor  # (K', 1, R, R, R)
    energy: torch.Tensor  # (K',) final E (NaN without targets)
    ni: torch.Tensor  # (K',)
    contact: torch.Tensor  # (K',)
    best: int  # seed index of the chosen sample (0 without targets)
    history: list[dict]  # per guided step: mean E, ‖θ‖/‖v‖
    seconds: float
    refine: dict | None = None  # HandPoseRefiner.report() when a refiner ran
    kept: tuple[int, ...] = ()  # seed indices of the rows (sample() always sets it)
    ranked_energy: torch.Tensor | None = None  # (K,) the energies the choice compared

    def row(self, seed_index: int) -> int:
        """The row of ``seed_index`` in the tensors above."""
        return self.kept.index(seed_index)

    def best_sdf(self) -> torch.Tensor:
        """``(1, R, R, R)``: the chosen sample's decoded SDF."""
        return self.sdf[self.row(self.best)]


def _rms(x: torch.Tensor) -> torch.Tensor:
    """Per-sample RMS ``(K, 1, 1, 1, 1)``."""
    return x.pow(2).flatten(1).mean(dim=1).sqrt().clamp(min=1e-12).reshape(-1, 1, 1, 1, 1)


def _guidance_grads(
    decoder: Decoder,
    x0: torch.Tensor,
    targets: PhysicsTargets,
    cfg: GuidanceConfig,
    precision: str = "fp32",
    full: bool = True,
) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor, torch.Tensor | None]:
    """∇_{x̂0} E and ∇_{x̂0} L_C (for the projection), the per-sample energy and Ŝ_o.

    ``full=False`` decodes only the box the energy reads (``cfg.region_decode``): the same
    energy and gradients, and no Ŝ_o (None).
    """
    x0 = x0.detach().requires_grad_(True)
    # .backward() into the leaf rather than autograd.grad: torch's FLOP counter (bench) cannot
    # follow autograd.grad. Callers freeze the decoder (Reconstructor does) so only x0 collects
    # gradients.
    sdf = None
    with torch.enable_grad():
        if full:
            with autocast(precision, x0.device):
                sdf = decoder(x0)
            sdf = sdf.float()
            energy, _, l_c = physics_energy(sdf, targets, cfg)
        else:
            k = x0.shape[0]
            with autocast(precision, x0.device):
                l_ni, l_c = decoded_physics_terms(
                    decoder, x0, targets.hand_sdf.expand(k, -1, -1, -1, -1),
                    targets.contacts.expand(k, -1, -1, -1, -1), cfg.tau, region=True)
            l_ni, l_c = l_ni.float(), l_c.float()
            energy = cfg.lambda_ni * l_ni + cfg.lambda_c * l_c
        if not energy.requires_grad:  # nothing to read: no hand voxel and no contact
            zero = torch.zeros_like(x0)
            return zero, (zero if cfg.project_contact else None), energy.detach(), sdf
        energy.sum().backward(retain_graph=cfg.project_contact)
        g_e, x0.grad = x0.grad, None
        g_c = None
        if cfg.project_contact:
            if l_c.requires_grad:
                l_c.sum().backward()
                g_c = x0.grad
            else:
                g_c = torch.zeros_like(x0)
    return g_e, g_c, energy.detach(), None if sdf is None else sdf.detach()


def _contact_correction(
    decoder: Decoder, x: torch.Tensor, targets: PhysicsTargets, cfg: GuidanceConfig,
    precision: str = "fp32",
) -> torch.Tensor:
    """``cfg.final_contact_steps`` Polyak steps on the final latents ``x`` (K, C, r, r, r) for
    E_c = L_C + λ L_NI on the contacts' box (module docstring, "Final contact correction")."""
    k = x.shape[0]
    contacts = targets.contacts.expand(k, -1, -1, -1, -1)
    hand = targets.hand_sdf.expand(k, -1, -1, -1, -1)
    for _ in range(cfg.final_contact_steps):
        z = x.detach().requires_grad_(True)
        with torch.enable_grad():
            with autocast(precision, x.device):
                l_c, l_ni = decoded_contact_terms(decoder, z, contacts, hand, cfg.tau)
            energy = l_c.float() + cfg.final_contact_lambda_ni * l_ni.float()
            if not energy.requires_grad:  # no contact anywhere: nothing to correct
                return x
            energy.sum().backward()
        g = z.grad.float()
        norm2 = g.pow(2).flatten(1).sum(1).clamp(min=1e-20)
        delta = (cfg.final_contact_gamma * energy.detach() / norm2).reshape(-1, 1, 1, 1, 1) * g
        cap = torch.clamp(cfg.final_contact_max * _rms(x) / _rms(delta), max=1.0)
        x = x - cap * delta
    return x


def sample(
    flow: FlowTransformer,
    vae: StructureVAE,
    cond: FlowCondition,
    cfg: SamplerConfig,
    seeds: list[int],
    targets: PhysicsTargets | None = None,
    refiner: HandPoseRefiner | None = None,
    guide: Decoder | None = None,
) -> SampleResult:
    """Sample K = len(seeds) latents for one observation (``cond`` has batch 1).

    Each seed draws its own initial noise, so sample i depends only on seeds[i] (the same seed
    gives the same result whatever K is) — except with a hand ``refiner``, whose one offset is
    fitted to all K samples. Guidance needs ``targets``; without them (or with
    ``cfg.guidance.enabled`` false) this is the plain CFG Euler sampler. The refiner (enabled
    in its own config) moves the hand between guided steps and the targets with it.
    ``guide``: the distilled guidance decoder, needed when ``cfg.guidance.decoder`` is
    "distilled".
    """
    if cond.batch != 1:
        raise ValueError(f"sample() takes one observation's condition, got batch {cond.batch}")
    if not seeds:
        raise ValueError("need at least one seed")
    t0 = time.perf_counter()
    k = len(seeds)
    c, r = flow.cfg.latent_channels, flow.cfg.latent_resolution
    x = torch.stack([seed_noise(s, (c, r, r, r)) for s in seeds])
    amp = resolve_precision(cfg.precision, x.device)  # once: auto probes the machine
    with torch.no_grad(), autocast(amp, x.device):
        cond = flow.with_kv_cache(cond)  # the condition's K/V projections, once (issue 15)
    cond_k = _repeat(cond, k)
    uncond_k = null_condition(cond_k, keep_hand=False)
    g_cfg = cfg.guidance
    guided = targets is not None and g_cfg.enabled
    energy_decoder = vae.decoder
    if guided and g_cfg.decoder == "distilled":
        if guide is None:
            raise ValueError("guidance.decoder is 'distilled' but no guidance decoder was given "
                             "(a Stage A folder without guidance_decoder/?)")
        energy_decoder = guide
    theta = torch.zeros_like(x)
    ts = time_grid(cfg.steps, cfg.time_shift)
    history: list[dict] = []
    lo, hi = cfg.cfg_interval
    refining = guided and refiner is not None and refiner.cfg.enabled
    guided_steps = max(cfg.steps - g_cfg.start_step, 1)
    g = g_c = energy = None
    kept: tuple[int, ...] = tuple(range(k))
    ranked = None  # the K energies an early selection compared
    with torch.no_grad():
        for step in range(cfg.steps):
            t, t_next = float(ts[step]), float(ts[step + 1])
            w = cfg.cfg_strength if lo <= t <= hi else 0.0
            with autocast(amp, x.device):
                v = guided_velocity(flow, x, t, cond_k, uncond_k, w)
            v = v_base = v.float()
            if guided and step >= g_cfg.start_step:
                if g is None or (step - g_cfg.start_step) % g_cfg.interval == 0:
                    x0 = estimate_x0(x, v, t)
                    g_e, g_c, energy, sdf_est = _guidance_grads(
                        energy_decoder, x0, targets, g_cfg, amp,
                        full=refining or not g_cfg.region_decode)
                    g = (1.0 - SIGMA_MIN) * g_e  # chain rule through x̂0 (v held fixed)
                    if g_cfg.normalize:
                        g = g / _rms(g)
                    if g_cfg.select == "early" and len(kept) > 1:
                        ranked = energy.clone()
                        j = int(torch.argmin(energy))
                        kept = (j,)
                        one = slice(j, j + 1)
                        x, v, v_base, theta, g = x[one], v[one], v_base[one], theta[one], g[one]
                        energy = energy[one]
                        g_c = None if g_c is None else g_c[one]
                        sdf_est = None if sdf_est is None else sdf_est[one]
                        cond_k, uncond_k = cond, null_condition(cond, keep_hand=False)
                    if refining:
                        refiner.step(sdf_est, (step - g_cfg.start_step) / guided_steps)
                        targets = replace(
                            targets,
                            hand_sdf=refiner.hand_sdf_moved(),
                            contacts=refiner.contact_grid(targets.contacts),
                        )
                theta = g_cfg.beta * theta + g_cfg.eta * g
                # trust region ‖θ‖ ≤ ρ‖v‖
                scale = torch.clamp(g_cfg.rho * _rms(v) / _rms(theta), max=1.0)
                theta = theta * scale
                if g_c is not None:
                    # descending (v + θ) must not climb L_C: (v + θ)·∇L_C ≥ 0
                    dot = ((v + theta) * g_c).flatten(1).sum(1)
                    norm2 = g_c.pow(2).flatten(1).sum(1).clamp(min=1e-20)
                    fix = torch.clamp(dot, max=0.0) / norm2
                    theta = theta - fix.reshape(-1, 1, 1, 1, 1) * g_c
                history.append(
                    {
                        "step": step,
                        "t": t,
                        "energy": float(energy.mean()),
                        "theta_over_v": float((_rms(theta) / _rms(v)).mean()),
                    }
                )
                v = v + theta
            if cfg.solver == "heun" and t_next > 0.0:
                w_next = cfg.cfg_strength if lo <= t_next <= hi else 0.0
                x_euler = x - (t - t_next) * v
                with autocast(amp, x.device):
                    v_next = guided_velocity(flow, x_euler, t_next, cond_k, uncond_k, w_next)
                added = v - v_base  # θ where it was added this step, else 0
                v = 0.5 * (v + v_next.float() + added)  # ((v + θ) + (v' + θ)) / 2
            x = x - (t - t_next) * v
        if guided and g_cfg.final_contact_steps:
            x = _contact_correction(energy_decoder, x, targets, g_cfg, amp)
        with autocast(amp, x.device):
            sdf = vae.decode(x)
        sdf = sdf.float()
    if targets is not None:
        energy, ni, contact = physics_energy(sdf, targets, g_cfg)
        best = kept[int(torch.argmin(energy))]
        if ranked is None:
            ranked = energy
    else:
        energy = ni = contact = torch.full((len(kept),), float("nan"))
        best = 0
        ranked = energy
    report = refiner.report() if refining else None
    seconds = time.perf_counter() - t0
    return SampleResult(x, sdf, energy, ni, contact, best, history, seconds, report, kept,
                        ranked)


def _repeat(cond: FlowCondition, k: int) -> FlowCondition:
    """A batch-1 condition repeated K times (its K/V cache too)."""
    hand = None if cond.hand is None else cond.hand.expand(k, -1, -1)
    lifted = None if cond.lifted is None else cond.lifted.expand(k, -1, -1)
    cache = None if cond.kv_cache is None else tuple(
        tuple(None if t is None else t.expand(k, -1, -1) for t in pair) for pair in cond.kv_cache)
    return FlowCondition(cond.image.expand(k, -1, -1), cond.image_bias.expand(k, -1), hand,
                         lifted, kv_cache=cache)
