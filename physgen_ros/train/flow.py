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
  latent sidecar folder per dataset (:mod:`physgen_ros.train.latents`; stale ones are refused).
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
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from torch.utils.data import Dataset

from physgen_ros.data.storage import ShardedDataset
from physgen_ros.geometry.camera import Intrinsics
from physgen_ros.geometry.grid import GridPlacement
from physgen_ros.geometry.lifted import lifted_evidence
from physgen_ros.inference.physics import (
    DEFAULT_TAU,
    contact_loss_per_sample,
    ni_loss_per_sample,
    time_weighted_mean,
)
from physgen_ros.models.checkpoint import load_checkpoint
from physgen_ros.models.flow import (
    P_UNCOND,
    FlowTransformer,
    drop_condition,
    load_image_stream_state,
)
from physgen_ros.models.flow_config import FLOW_PRESETS, FlowConfig, with_ablation
from physgen_ros.models.flow_matching import (
    SIGMA_MIN,
    TIME_MEAN,
    TIME_STD,
    estimate_x0,
    flow_loss,
    training_pair,
)
from physgen_ros.models.precision import autocast, check_precision
from physgen_ros.models.vae import StructureVAE
from physgen_ros.touch.contacts import touch_tensor
from physgen_ros.train.config import (
    DataConfig,
    OptimConfig,
    ScheduleConfig,
    check_device,
    load_config,
    resolve_device,
)
from physgen_ros.train.distributed import DistInfo
from physgen_ros.train.latents import check_latents, encode_latents, vae_fingerprint
from physgen_ros.train.state import load_train_state, seed_everything
from physgen_ros.train.trainer import STATE_FILE, FitResult, fit, run_main

STAGES = ("pretrain", "finetune")
ABLATIONS = ("full", "vision_only", "no_touch", "contact_only", "distance_only")
HAND_SDF_SOURCES = ("stored", "decoded")

# ---------------------------------------------------------------------------- config


def _replace_set(cfg: Any, spec: Any, skip: tuple[str, ...] = ()) -> Any:
    """``cfg`` with every non-None field of ``spec`` (same names) replaced."""
    edits = {
        f.name: getattr(spec, f.name)
        for f in dataclasses.fields(spec)
        if f.name not in skip
        and getattr(spec, f.name) is not None
        and not dataclasses.is_dataclass(getattr(spec, f.name))
    }
    return dataclasses.replace(cfg, **edits)


@dataclass(frozen=True)
class ImageStreamSpec:
    """Overrides of the preset's :class:`~physgen_ros.models.image_encoder.ImageEncoderConfig`."""

    canvas: int | None = None
    patch_size: int | None = None
    width: int | None = None
    depth: int | None = None
    heads: int | None = None
    mask_patch_size: int | None = None
    dinov2_weights: str | None = None


@dataclass(frozen=True)
class HandStreamSpec:
    """Overrides of the preset's :class:`~physgen_ros.models.hand_touch.HandTouchConfig`."""

    touch_channels: int | None = None
    patch_size: int | None = None
    width: int | None = None


@dataclass(frozen=True)
class FlowModelSpec:
    """A named preset (``tiny``, ``small``, ``base``) plus overrides of its sizes.

    ``latent_channels``, ``latent_resolution`` and ``hand.touch_resolution`` are not set
    here: they follow the VAE (its latent shape, and its resolution for T), so the two
    models always fit together. The stream switches come from the stage and the ablation.
    """

    preset: str = "small"
    patch_size: int | None = None
    width: int | None = None
    depth: int | None = None
    heads: int | None = None
    mlp_ratio: float | None = None
    lifted: bool | None = None  # the lifted mask-evidence stream (beyond the paper)
    lifted_channels: int | None = None
    image: ImageStreamSpec = field(default_factory=ImageStreamSpec)
    hand: HandStreamSpec = field(default_factory=HandStreamSpec)

    def __post_init__(self) -> None:
        if self.preset not in FLOW_PRESETS:
            raise ValueError(
                f"model.preset must be one of {sorted(FLOW_PRESETS)}, got {self.preset!r}"
            )

    def build(self, vae_resolution: int, latent_channels: int, ablation: str) -> FlowConfig:
        """The preset with the overrides, fitted to the VAE, with the ablation applied."""
        base = FLOW_PRESETS[self.preset]()
        cfg = _replace_set(base, self, skip=("preset",))
        cfg = dataclasses.replace(
            cfg,
            latent_channels=latent_channels,
            latent_resolution=vae_resolution // 4,
            lifted_resolution=vae_resolution,
            image=_replace_set(base.image, self.image),
            hand=dataclasses.replace(
                _replace_set(base.hand, self.hand), touch_resolution=vae_resolution
            ),
        )
        return with_ablation(cfg, ablation)


@dataclass(frozen=True)
class FlowDataConfig(DataConfig):
    """:class:`DataConfig` plus the latent folder of every dataset folder (same order)."""

    train_latents: tuple[str, ...] = ()
    val_latents: tuple[str, ...] = ()
    encode_batch_size: int = 8

    def __post_init__(self) -> None:
        super().__post_init__()
        for split in ("train", "val"):
            folders, latents = getattr(self, split), getattr(self, f"{split}_latents")
            if len(folders) != len(latents):
                raise ValueError(
                    f"data.{split}_latents must name one latent folder per data.{split} folder "
                    f"({len(folders)}), got {len(latents)}"
                )
        if self.encode_batch_size < 1:
            raise ValueError(f"data.encode_batch_size must be ≥ 1, got {self.encode_batch_size}")

    def pairs(self) -> list[tuple[str, str]]:
        """Every (dataset folder, latent folder), train then val."""
        return [
            *zip(self.train, self.train_latents, strict=True),
            *zip(self.val, self.val_latents, strict=True),
        ]


@dataclass(frozen=True)
class FlowLossConfig:
    """Eq. flow_loss_total and its knobs (time law, CFG dropout, physics weights).

    ``physics=false`` is the "no physics losses" ablation (L = L_FM); pretraining never has
    physics terms. λ values are untuned starting points: L_NI ≤ τ and L_C are O(0.01–0.1)
    after the mean w(t) ≈ 0.1 of the logit-normal times.
    """

    sigma_min: float = SIGMA_MIN
    time_mean: float = TIME_MEAN
    time_std: float = TIME_STD
    p_uncond: float = P_UNCOND
    physics: bool = True
    lambda_ni: float = 1.0
    ni_warmup: int = 2000
    lambda_c: float = 1.0
    tau: float = DEFAULT_TAU
    hand_sdf: str = "stored"

    def __post_init__(self) -> None:
        if not 0.0 <= self.sigma_min < 1.0:
            raise ValueError(f"loss.sigma_min must be in [0, 1), got {self.sigma_min}")
        if self.time_std <= 0.0:
            raise ValueError(f"loss.time_std must be > 0, got {self.time_std}")
        if not 0.0 <= self.p_uncond <= 1.0:
            raise ValueError(f"loss.p_uncond must be in [0, 1], got {self.p_uncond}")
        for name in ("lambda_ni", "lambda_c", "tau"):
            if getattr(self, name) < 0.0:
                raise ValueError(f"loss.{name} must be ≥ 0, got {getattr(self, name)}")
        if self.tau == 0.0:
            raise ValueError("loss.tau must be > 0")
        if self.ni_warmup < 0:
            raise ValueError(f"loss.ni_warmup must be ≥ 0, got {self.ni_warmup}")
        if self.hand_sdf not in HAND_SDF_SOURCES:
            raise ValueError(
                f"loss.hand_sdf must be one of {HAND_SDF_SOURCES}, got {self.hand_sdf!r}"
            )


@dataclass(frozen=True)
class FlowTrainConfig:
    """The experiment config of ``physgen train flow`` (see ``config/train_flow_*.yaml``).

    ``ablation``: null means ``vision_only`` in pretraining (the only valid one there) and
    ``full`` in finetuning. ``init_from``: a flow checkpoint folder whose image stream starts
    the model (finetuning from pretraining); null starts from scratch.
    """

    out: str = "runs/flow"
    seed: int = 0
    device: str = "cpu"
    resume: bool = True
    stage: str = "pretrain"
    ablation: str | None = None
    vae: str = "runs/vae_small/model"
    init_from: str | None = None
    pretrain_masks: bool = True
    precision: str = "auto"  # auto | fp32 | bf16 (autocast; see models/precision.py)
    data: FlowDataConfig = field(default_factory=FlowDataConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    schedule: ScheduleConfig = field(default_factory=ScheduleConfig)
    model: FlowModelSpec = field(default_factory=FlowModelSpec)
    loss: FlowLossConfig = field(default_factory=FlowLossConfig)

    def __post_init__(self) -> None:
        check_device(self.device)
        check_precision(self.precision)
        if self.stage not in STAGES:
            raise ValueError(f"stage must be one of {STAGES}, got {self.stage!r}")
        if self.ablation is not None and self.ablation not in ABLATIONS:
            raise ValueError(f"ablation must be one of {ABLATIONS} or null, got {self.ablation!r}")
        if self.stage == "pretrain" and self.ablation not in (None, "vision_only"):
            raise ValueError(
                f"pretraining trains the image stream only; ablation {self.ablation!r} applies "
                "to finetuning (leave it null or vision_only)"
            )

    @property
    def model_ablation(self) -> str:
        """The ablation the model is built with."""
        if self.ablation is not None:
            return self.ablation
        return "vision_only" if self.stage == "pretrain" else "full"

    @property
    def physics(self) -> bool:
        """Whether the physics terms are on (finetuning, not switched off)."""
        return self.stage == "finetune" and self.loss.physics


def load_flow_config(path: str | Path | None, overrides: Sequence[str] = ()) -> FlowTrainConfig:
    """``physgen train flow --config FILE key=value ...`` → the config ``main`` takes."""
    return load_config(FlowTrainConfig, path, overrides)


# ---------------------------------------------------------------------------- data


def _pool_to(x: torch.Tensor, size: int, where: str) -> torch.Tensor:
    """``(C, s, s[, s])`` → ``(C, size, …)`` by average pooling with the integer ratio s / size."""
    s = x.shape[-1]
    if s % size:
        raise ValueError(f"{where}: size {s} is not a multiple of the model's {size}")
    if s == size:
        return x
    pool = F.avg_pool3d if x.ndim == 4 else F.avg_pool2d
    return pool(x[None], s // size)[0]


class FlowExamples(Dataset):
    """Flow-training examples: latents from the sidecar, conditions from the dataset.

    ``ds[i]`` is a dict of float32 tensors: ``x0`` ``(C, r, r, r)`` (object latent);
    ``image`` ``(3, W, W)`` in [0, 1] (I in pretraining, I_o = I ⊙ M_o in finetuning);
    ``object_mask``, ``hand_mask`` ``(1, W, W)``; and in finetuning ``hand_latent``
    ``(C, r, r, r)``, ``touch`` T = [C, D] ``(2, R, R, R)`` on the sample's placement at the
    VAE resolution R, and (``hand_sdf=True``) ``hand_sdf`` ``(1, R, R, R)``; with
    ``lifted=True`` (both stages) ``lifted`` ``(4, R, R, R)``, the lifted mask evidence of the
    sample's raw masks, intrinsics and placement (``physgen_ros.geometry.lifted``, the function the
    live path calls).

    Parameters
    ----------
    roots, latent_roots : sequences of paths
        Dataset folders and their latent folders (same order); latents are checked against
        ``vae_id`` (:func:`~physgen_ros.train.latents.vae_fingerprint`).
    stage : str
        ``"pretrain"`` or ``"finetune"`` (every sample must then be a grasp scene).
    resolution : int
        The VAE resolution R (stored grids are pooled to it).
    canvas : int
        The model's image canvas W (stored canvases are pooled to it).
    """

    def __init__(
        self,
        roots: Sequence[str | Path],
        latent_roots: Sequence[str | Path],
        vae_id: dict[str, Any],
        stage: str,
        resolution: int,
        canvas: int,
        hand_sdf: bool = True,
        masks: bool = True,
        lifted: bool = False,
    ) -> None:
        if not roots:
            raise ValueError("no dataset folders given")
        if len(roots) != len(latent_roots):
            raise ValueError(f"{len(roots)} dataset folders but {len(latent_roots)} latent folders")
        if stage not in STAGES:
            raise ValueError(f"stage must be one of {STAGES}, got {stage!r}")
        self.stage, self.resolution, self.canvas = stage, int(resolution), int(canvas)
        self.with_hand_sdf, self.masks, self.lifted = bool(hand_sdf), bool(masks), bool(lifted)
        self.sets = [ShardedDataset(r) for r in roots]
        self.latents = [
            check_latents(lr, ds, vae_id) for lr, ds in zip(latent_roots, self.sets, strict=True)
        ]
        if stage == "finetune":
            for ds in self.sets:
                other = sum(ds.metadata(i).get("kind") != "grasp" for i in range(len(ds)))
                if other:
                    raise ValueError(
                        f"{ds.root}: {other} of {len(ds)} samples are not grasp "
                        "scenes; finetuning needs hands and contacts"
                    )
        self.index = [(d, i) for d, ds in enumerate(self.sets) for i in range(len(ds))]

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, j: int) -> dict[str, torch.Tensor]:
        d, i = self.index[j]
        arrays, meta = self.sets[d][i]
        lat = self.latents[d][i][0]
        where = f"{self.sets[d].root} sample {i}"
        image = torch.from_numpy(arrays["cond_image"].astype(np.float32) / 255.0).permute(2, 0, 1)
        m_o = torch.from_numpy(arrays["cond_object_mask"].astype(np.float32))[None]
        m_h = torch.from_numpy(arrays["cond_hand_mask"].astype(np.float32))[None]
        if self.stage == "finetune":
            image = image * m_o  # I_o = I ⊙ M_o
        out = {
            "x0": torch.from_numpy(lat["object_latent"].astype(np.float32)),
            "image": _pool_to(image, self.canvas, where),
        }
        if self.masks or self.stage == "finetune":
            out["object_mask"] = _pool_to(m_o, self.canvas, where)
            out["hand_mask"] = _pool_to(m_h, self.canvas, where)
        placement = GridPlacement.from_dict({**meta["placement"], "resolution": self.resolution})
        if self.lifted:
            out["lifted"] = torch.from_numpy(sample_lifted_evidence(arrays, meta, placement))
        if self.stage == "finetune":
            if "hand_latent" not in lat:
                raise ValueError(f"{where}: no hand latent (a grasp sample without hand_sdf?)")
            out["hand_latent"] = torch.from_numpy(lat["hand_latent"].astype(np.float32))
            out["touch"] = torch.from_numpy(touch_tensor(arrays["contact_points"], placement))
            if self.with_hand_sdf:
                sdf = torch.from_numpy(arrays["hand_sdf"].astype(np.float32))[None]
                out["hand_sdf"] = _pool_to(sdf, self.resolution, where)
        return out


def sample_lifted_evidence(
    arrays: dict[str, np.ndarray], meta: dict, placement: GridPlacement
) -> np.ndarray:
    """The lifted evidence of a stored sample (raw masks, intrinsics; ``placement`` at the
    resolution wanted): the same :func:`~physgen_ros.geometry.lifted.lifted_evidence` call as the
    live path's."""
    return lifted_evidence(
        arrays["object_mask"], arrays.get("hand_mask"), Intrinsics(**meta["intrinsics"]), placement
    )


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
        x_t, t, target, _ = training_pair(x0, generator, cfg.sigma_min, cfg.time_mean, cfg.time_std)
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
            with amp:
                sdf = self.vae.decode(x0_hat).float()  # (N, 1, R, R, R), frozen decoder
            if cfg.hand_sdf == "stored":
                hand_sdf = batch["hand_sdf"]
            else:
                with torch.no_grad():
                    hand_sdf = self.vae.decode(batch["hand_latent"])
            contacts = batch["touch"][:, :1]  # C, (N, 1, R, R, R)
            ni = time_weighted_mean(keep * ni_loss_per_sample(sdf, hand_sdf, cfg.tau), t)
            contact = time_weighted_mean(keep * contact_loss_per_sample(sdf, contacts), t)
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
        if not theirs.lifted:  # a lifted stream may start (zero-initialised) on such a model
            mine = dataclasses.replace(mine, lifted=False, lifted_channels=theirs.lifted_channels,
                                       lifted_resolution=theirs.lifted_resolution)
        if mine != theirs:
            raise ValueError(
                f"init_from {cfg.init_from}: its model config differs from this one outside "
                f"the hand stream (was {theirs}, now {model.cfg}); use the same preset and sizes"
            )
        try:
            load_image_stream_state(model, init.state_dict())
        except RuntimeError as exc:  # shape mismatches
            raise ValueError(f"init_from {cfg.init_from}: {exc}") from exc
    return model


def _start_update(cfg: FlowTrainConfig) -> int:
    """The update a resumed run starts at (0 for a fresh one), for the λ_NI warm-up."""
    path = Path(cfg.out) / STATE_FILE
    return int(load_train_state(path)["step"]) if cfg.resume and path.is_file() else 0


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

    def examples(roots: Sequence[str], latents: Sequence[str]) -> FlowExamples:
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
        )

    train_set = examples(cfg.data.train, cfg.data.train_latents)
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
