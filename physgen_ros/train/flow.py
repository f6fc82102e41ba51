"""``physgen train flow``: the flow transformer in the Structure-VAE latent space.

Two stages (paper: "Flow Model Pre-train", "Finetuning with Occlusion, Proprioception, and
Touch"), one entry point, selected by ``stage``:

- ``pretrain``: clean renders; the image stream only (the model is built vision-only, so its
  checkpoint is what :func:`~physgen_ros.models.flow.load_image_stream_state` takes); the
  condition is the clean canvas I plus its masks; loss L_FM (eq. flow_loss_pretrain_compact).
- ``finetune``: grasp scenes; I_o = I ⊙ M_o, M_o, M_h, the hand latent x_{0,h} and the touch
  tensor T = [C, D]; the model is the ``ablation`` variant, initialised from ``init_from``
  (a pretrained checkpoint; the hand stream keeps its zero/identity init); loss eq.
  flow_loss_total: L_FM + λ_NI(step)·L_NI + λ_C·L_C.

Choices where the paper is silent (stated once here):

- Targets and hand latents are posterior means of the frozen VAE, pre-encoded once into a
  latent sidecar folder per dataset (:mod:`physgen_ros.train.latents`; stale ones are refused),
  or encoded by the loader as each example is made (``data.encode_in_loader``, for one run
  on a fresh dataset: :mod:`physgen_ros.train.loader_latents`).
- Masks in pretraining: the stored canvas masks go in too (M_o = the silhouette, M_h = 0), so
  the mask tokens and the mask-weight bias see the kind of input they get in finetuning and at
  inference (``pretrain_masks``; false passes none: "all visible, no occluder").
- Physics losses are computed on Ŝ_o = D(x̂0), x̂0 = estimate_x0(x_t, v̂, t) from the
  *predicted* velocity: gradients reach the flow model through x̂0; the decoder is frozen.
- Hand volume for L_NI: the stored posed hand SDF S_h (``loss.hand_sdf = "stored"``), exact
  and free, and the same S_h guidance uses at inference; ``"decoded"`` is the paper's D(x_{0,h})
  (one extra decoder pass, no gradient). C for L_C is channel 0 of T.
- Samples whose condition was dropped for CFG get no physics loss (the model was not told
  where the hand is); both terms use the time-weighted batch mean (1/B) Σ w(t_b) L_b,
  w(t) = (1 − t)² (``physics.time_weighted_mean``).
- λ_NI rises linearly from λ_NI / N to λ_NI over ``loss.ni_warmup`` = N updates (like the lr
  warmup); validation uses the full λ_NI and no condition dropout. The update count survives
  resume (read from the training state), so a resumed run weights exactly as an uninterrupted
  one.
- Stored grids finer than the VAE resolution, or canvases larger than the model's, are
  average-pooled by their integer ratio (quick coarse runs and the tiny preset).

Run: ``python -m physgen_ros.train.flow --config config/train_flow_pretrain_small.yaml
[key=value ...]`` (or ``physgen train flow``); latents first with
``python -m physgen_ros.train.flow --encode --config FILE``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from collections.abc import Sequence
from pathlib import Path

import torch
from torch import nn

from physgen_ros.inference.physics import (
    decoded_physics_terms,
    time_weighted_mean,
)
from physgen_ros.models.checkpoint import load_checkpoint
from physgen_ros.models.flow import (
    FlowTransformer,
    is_hand_stream_key,
    is_lifted_stream_key,
    load_image_stream_state,
    widen_lifted_inputs,
)
from physgen_ros.models.flow_condition import drop_condition
from physgen_ros.models.flow_matching import estimate_x0, flow_loss, training_pair
from physgen_ros.models.precision import autocast, check_precision
from physgen_ros.models.vae import StructureVAE
from physgen_ros.train.config import resolve_device
from physgen_ros.train.distributed import DistInfo
from physgen_ros.train.flow_config import FlowLossConfig, FlowTrainConfig, load_flow_config
from physgen_ros.train.flow_data import FlowExamples
from physgen_ros.train.latents import encode_latents, vae_fingerprint
from physgen_ros.train.loader_latents import SampleEncoder
from physgen_ros.train.run_folder import STATE_FILE
from physgen_ros.train.state import load_train_state, seed_everything
from physgen_ros.train.trainer import FitResult, evaluate, fit, run_main

# ---------------------------------------------------------------------------- objective


def ni_weight(lambda_ni: float, warmup: int, updates: int) -> float:
    """λ_NI of update ``updates`` (0-based): linear warm-up over ``warmup`` updates."""
    if warmup <= 0:
        return lambda_ni
    return lambda_ni * min(1.0, (updates + 1) / warmup)


class FlowObjective(nn.Module):
    """Eq. flow_loss_total on a batch of :class:`FlowExamples` (L_FM alone when physics is off).

    Draws, in this order from the step's generator: t (logit-normal) and ε
    (``training_pair``), then the CFG dropout (training only). ``updates`` counts training
    forwards (one per optimiser update) from ``start_update`` for the λ_NI warm-up. Terms:
    ``fm``, and with physics ``ni`` and ``contact`` (time-weighted, before λ) and
    ``lambda_ni``.
    """

    def __init__(
        self,
        model: FlowTransformer,
        vae: StructureVAE,
        loss: FlowLossConfig,
        physics: bool,
        start_update: int = 0,
        precision: str = "fp32",
    ) -> None:
        super().__init__()
        self.model = model
        self.precision = check_precision(precision)
        # the frozen VAE is not a submodule: not trained, not in DDP's parameter set
        self.__dict__["vae"] = vae.eval().requires_grad_(False)
        self.loss_cfg = loss
        self.physics = bool(physics)
        self.updates = int(start_update)

    def forward(
        self, batch: dict[str, torch.Tensor], generator: torch.Generator | None = None
    ) -> tuple[torch.Tensor, dict[str, float]]:
        if generator is None:
            raise ValueError("FlowObjective needs an explicit torch.Generator (seeded)")
        cfg = self.loss_cfg
        x0 = batch["x0"]  # (N, C, r, r, r)
        # reflow examples carry the noise their x0 was sampled from (train/reflow.py)
        x_t, t, target, _ = training_pair(x0, generator, cfg.sigma_min, cfg.time_mean,
                                          cfg.time_std, batch.get("eps"))
        amp = autocast(self.precision, x0.device)  # model forwards only; losses in float32
        with amp:
            cond = self.model.encode(
                batch["image"],
                batch.get("object_mask"),
                batch.get("hand_mask"),
                batch.get("hand_latent"),
                batch.get("touch"),
                batch.get("lifted"),
            )
        keep = torch.ones_like(t)
        if self.training and cfg.p_uncond > 0.0:
            dropped_cond = drop_condition(cond, generator, cfg.p_uncond)
            # dropped ⇔ the image tokens became the null (all-zero) tokens
            dropped = (dropped_cond.image == 0).flatten(1).all(1) & (cond.image != 0).flatten(
                1
            ).any(1)
            keep = (~dropped).to(t.dtype)
            cond = dropped_cond
        with amp:
            v = self.model.velocity(x_t, t, cond).float()  # (N, C, r, r, r)
        fm = flow_loss(v, target)
        terms: dict[str, float] = {"fm": float(fm.detach())}
        loss = fm
        if self.physics:
            lam_ni = (
                ni_weight(cfg.lambda_ni, cfg.ni_warmup, self.updates)
                if self.training
                else cfg.lambda_ni
            )
            x0_hat = estimate_x0(x_t, v, t, cfg.sigma_min)  # gradients flow through v
            if cfg.hand_sdf == "stored":
                hand_sdf = batch["hand_sdf"]
            else:
                with torch.no_grad():
                    hand_sdf = self.vae.decode(batch["hand_latent"])
            contacts = batch["touch"][:, :1]  # C, (N, 1, R, R, R)
            with amp:  # the frozen decoder; the terms themselves in float32
                ni_each, c_each = decoded_physics_terms(
                    self.vae.decoder, x0_hat, hand_sdf, contacts, cfg.tau, cfg.region_decode)
            ni = time_weighted_mean(keep * ni_each.float(), t)
            contact = time_weighted_mean(keep * c_each.float(), t)
            loss = loss + lam_ni * ni + cfg.lambda_c * contact
            terms.update(
                ni=float(ni.detach()), contact=float(contact.detach()), lambda_ni=float(lam_ni)
            )
        if self.training:
            self.updates += 1
        return loss, terms


# ---------------------------------------------------------------------------- entry point


def load_vae(path: str | Path, device: str | torch.device = "cpu") -> tuple[StructureVAE, dict]:
    """The frozen VAE of a checkpoint folder and its fingerprint (for the latent check)."""
    vae, _ = load_checkpoint(path, expected_kind="structure_vae", device=device)
    return vae.requires_grad_(False), vae_fingerprint(path)


def build_flow_model(cfg: FlowTrainConfig, vae: StructureVAE) -> FlowTransformer:
    """The flow model of ``cfg`` fitted to ``vae``; initialised from ``cfg.init_from`` if set.

    Call with the global RNG seeded (the fresh weights draw from it).
    """
    model = FlowTransformer(
        cfg.model.build(vae.cfg.resolution, vae.cfg.latent_channels, cfg.model_ablation)
    )
    if cfg.init_from is not None:
        init, _ = load_checkpoint(cfg.init_from, expected_kind="flow_transformer")
        mine, theirs = dataclasses.replace(model.cfg, hand=init.cfg.hand), init.cfg
        state = init.state_dict()
        if cfg.init_streams == "image":  # the hand/touch stream starts at its init
            state = {k: v for k, v in state.items() if not is_hand_stream_key(k)}
            if theirs.lifted and not mine.lifted:  # a model without the lifted stream
                state = {k: v for k, v in state.items() if not is_lifted_stream_key(k)}
                mine = dataclasses.replace(
                    mine, lifted=True, lifted_channels=theirs.lifted_channels,
                    lifted_resolution=theirs.lifted_resolution,
                    lifted_depth_prior=theirs.lifted_depth_prior)
        if not theirs.lifted:  # a lifted stream may start (zero-initialised) on such a model
            mine = dataclasses.replace(mine, lifted=False, lifted_channels=theirs.lifted_channels,
                                       lifted_resolution=theirs.lifted_resolution,
                                       lifted_depth_prior=theirs.lifted_depth_prior)
        elif mine.lifted_depth_prior and not theirs.lifted_depth_prior:
            # the depth-prior channel starts at zero weight (widen_lifted_inputs)
            mine = dataclasses.replace(mine, lifted_depth_prior=False)
        if mine != theirs:
            raise ValueError(
                f"init_from {cfg.init_from}: its model config differs from this one outside "
                f"the hand stream (was {theirs}, now {model.cfg}); use the same preset and sizes"
            )
        try:
            load_image_stream_state(model, widen_lifted_inputs(model, state))
        except RuntimeError as exc:  # shape mismatches
            raise ValueError(f"init_from {cfg.init_from}: {exc}") from exc
    return model


def _start_update(cfg: FlowTrainConfig) -> int:
    """The update a resumed run starts at (0 for a fresh one), for the λ_NI warm-up."""
    path = Path(cfg.out) / STATE_FILE
    return int(load_train_state(path)["step"]) if cfg.resume and path.is_file() else 0


def _loader_encoder(cfg: FlowTrainConfig, vae: StructureVAE) -> SampleEncoder | None:
    """The examples' encoder when ``data.encode_in_loader`` (no sidecar), else None."""
    return SampleEncoder(vae, cfg.precision) if cfg.data.encode_in_loader else None


def train_flow(cfg: FlowTrainConfig, dist_info: DistInfo) -> tuple[FitResult, dict]:
    """Steps 1–5 of :func:`main`, for callers that want the trained modules back."""
    # 1. Seeds, before anything draws (every rank builds the same initial weights).
    seed_everything(cfg.seed)
    # 2. The frozen VAE: its latent shape fixes the flow's, its decoder serves the physics.
    vae, vae_id = load_vae(cfg.vae, dist_info.device)
    # 3. The flow model (preset, overrides, ablation), from init_from when finetuning.
    model = build_flow_model(cfg, vae)
    # 4. Examples: current latents + conditions, at the VAE resolution and the model canvas.
    if not cfg.data.train:
        raise ValueError("data.train: give at least one dataset folder")
    need_hand_sdf = cfg.physics and cfg.loss.hand_sdf == "stored"
    encoder = _loader_encoder(cfg, vae)

    def examples(roots: Sequence[str], latents: Sequence[str],
                 pairs: Sequence[str] = (), max_views: int = 1) -> FlowExamples:
        return FlowExamples(
            roots,
            latents,
            vae_id,
            cfg.stage,
            vae.cfg.resolution,
            model.cfg.image.canvas,
            need_hand_sdf,
            cfg.pretrain_masks,
            model.cfg.lifted,
            model.cfg.lifted_depth_prior,
            pairs,
            max_views,
            encoder,
            touch=model.cfg.hand.reads_touch,  # no contact in any input of a no-touch model
        )

    # reflow pairs (train/reflow.py) replace the training targets only: validation stays the
    # plain flow-matching loss on real latents, the yardstick every model is scored on
    train_set = examples(cfg.data.train, cfg.data.train_latents, cfg.data.train_pairs,
                         cfg.data.max_views)
    val_set = examples(cfg.data.val, cfg.data.val_latents) if cfg.data.val else None
    # 5. Train; the EMA weights are exported to cfg.out/model and scored on val_set.
    start = _start_update(cfg)

    def make_objective(m: nn.Module) -> FlowObjective:
        return FlowObjective(m, vae, cfg.loss, cfg.physics, start, cfg.precision)

    result = fit(cfg, model, make_objective, train_set, val_set, dist_info)
    info = {
        "stage": cfg.stage,
        "ablation": cfg.model_ablation,
        "physics": cfg.physics,
        "vae_sha256": vae_id["sha256"],
        "train_examples": len(train_set),
        "val_examples": min(cfg.data.val_examples, len(val_set)) if val_set is not None else 0,
    }
    return result, info


def main(cfg: FlowTrainConfig) -> dict:
    """Train the flow model described by ``cfg``; return (and print on rank 0) a summary.

    The latents must exist (:func:`encode_main`). The summary gives the exported checkpoint,
    the final train and validation terms (``val_loss``: the EMA model's held-out loss) and
    the mean step time.
    """
    return run_main(cfg, train_flow, ("val_loss", "loss"))


def validate_checkpoint(cfg: FlowTrainConfig, flow: str | Path) -> dict:
    """The held-out terms of the flow checkpoint ``flow`` on ``cfg``'s validation set: the
    figure a run logs as ``split: val``, for any checkpoint (e.g. the shipped model against a
    run's EMA), same examples, same noise draws. The checkpoint must fit ``cfg.vae``'s
    latents; a checkpoint without the lifted stream is given none."""
    if not cfg.data.val:
        raise ValueError("data.val: this config has no validation set")
    device = resolve_device(cfg.device)
    vae, vae_id = load_vae(cfg.vae, device)
    model, _ = load_checkpoint(flow, expected_kind="flow_transformer")
    val_set = FlowExamples(
        cfg.data.val, cfg.data.val_latents, vae_id, cfg.stage, vae.cfg.resolution,
        model.cfg.image.canvas, cfg.physics and cfg.loss.hand_sdf == "stored",
        cfg.pretrain_masks, model.cfg.lifted, model.cfg.lifted_depth_prior,
        encoder=_loader_encoder(cfg, vae), touch=model.cfg.hand.reads_touch,
    )
    objective = FlowObjective(model.to(device), vae, cfg.loss, cfg.physics, 0, cfg.precision)
    terms = evaluate(objective, val_set, cfg.data, cfg.seed, DistInfo(device=device))
    summary = {"flow": str(flow), "lifted": model.cfg.lifted, "val": terms,
               "val_examples": min(cfg.data.val_examples, len(val_set))}
    print(json.dumps(summary, indent=2))
    return summary


def encode_main(cfg: FlowTrainConfig) -> dict:
    """Encode (or finish encoding) the latents of every dataset folder of ``cfg`` with
    ``cfg.vae``; one process. Returns ``{"vae", "folders": [per-folder summaries]}``."""
    results = [
        encode_latents(
            src, lat, cfg.vae, cfg.data.encode_batch_size, resolve_device(cfg.device),
            precision=cfg.precision,
        )
        for src, lat in cfg.data.pairs()
    ]
    summary = {"vae": cfg.vae, "folders": results}
    print(json.dumps(summary, indent=2))
    return summary


def _parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="python -m physgen_ros.train.flow", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--config", help="YAML or JSON experiment config")
    parser.add_argument(
        "--encode",
        action="store_true",
        help="encode the config's latent folders instead of training",
    )
    parser.add_argument("overrides", nargs="*", help="dotted overrides, e.g. optim.lr=3e-4")
    return parser.parse_args(argv)


if __name__ == "__main__":
    args = _parse_args(sys.argv[1:])
    config = load_flow_config(args.config, args.overrides)
    encode_main(config) if args.encode else main(config)
