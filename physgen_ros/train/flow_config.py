"""The config of ``physgen train flow`` (:class:`FlowTrainConfig`, from
``config/train_flow_*.yaml``): the model spec on top of a size preset, the data (dataset and
latent folders), the losses, the stage and the ablation. The stages and the choices behind the
losses: ``train.flow``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from physgen_ros.inference.physics import DEFAULT_TAU
from physgen_ros.models.flow_condition import P_UNCOND
from physgen_ros.models.flow_config import FLOW_PRESETS, FlowConfig, with_ablation
from physgen_ros.models.flow_matching import SIGMA_MIN, TIME_MEAN, TIME_STD
from physgen_ros.models.precision import check_precision
from physgen_ros.train.config import (
    DataConfig,
    OptimConfig,
    ScheduleConfig,
    check_device,
    load_config,
)

STAGES = ("pretrain", "finetune")
ABLATIONS = ("full", "vision_only", "no_touch", "contact_only", "distance_only")
INIT_STREAMS = ("all", "image")  # what of init_from starts the model (FlowTrainConfig)
HAND_SDF_SOURCES = ("stored", "decoded")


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
    lifted_depth_prior: bool | None = None  # the lifted depth-prior channel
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
    # reflow (issue 15, train/reflow.py): one pairs folder per train folder; the examples are
    # then the views with a pair, x0 the teacher's sample and ε its noise. Empty: plain FM.
    train_pairs: tuple[str, ...] = ()
    # frames of one grasp fused into each training example's lifted evidence, n drawn from
    # 1..max_views (train/flow_data.py; the live path's fusion). Validation stays one view:
    # the yardstick every model is scored on.
    max_views: int = 1
    # encode each example's latents in the loader (train/loader_latents.py) instead of reading
    # the *_latents sidecars, which must then be empty: for one run on a fresh dataset
    encode_in_loader: bool = False

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.max_views < 1:
            raise ValueError(f"data.max_views must be ≥ 1, got {self.max_views}")
        if self.encode_in_loader and (self.train_latents or self.val_latents):
            raise ValueError("data.encode_in_loader encodes the latents: leave "
                             "data.train_latents and data.val_latents empty")
        for split in () if self.encode_in_loader else ("train", "val"):
            folders, latents = getattr(self, split), getattr(self, f"{split}_latents")
            if len(folders) != len(latents):
                raise ValueError(
                    f"data.{split}_latents must name one latent folder per data.{split} folder "
                    f"({len(folders)}), got {len(latents)}"
                )
        if self.encode_batch_size < 1:
            raise ValueError(f"data.encode_batch_size must be ≥ 1, got {self.encode_batch_size}")
        if self.train_pairs and len(self.train_pairs) != len(self.train):
            raise ValueError(f"data.train_pairs must name one pairs folder per data.train folder "
                             f"({len(self.train)}), got {len(self.train_pairs)}")

    def pairs(self) -> list[tuple[str, str]]:
        """Every (dataset folder, latent folder), train then val (none: encode_in_loader)."""
        if self.encode_in_loader:
            return []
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
    # decode x̂0 only on each sample's box of hand-interior and contact voxels: the same loss
    # and gradients as the paper's full decode (False), fewer FLOPs (inference/physics.py)
    region_decode: bool = True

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
    the model (finetuning from pretraining); null starts from scratch. ``init_streams``:
    ``all`` takes every stream ``init_from`` has that this model has too; ``image`` only its
    image stream and, on a lifted model, its lifted stream: the hand/touch stream starts at
    its (zero) init, so the variants of an ablation (issue 29) start from one and the same
    model whatever streams they keep, and a model without the lifted stream (the paper's
    configuration) can start from a lifted one.
    """

    out: str = "runs/flow"
    seed: int = 0
    device: str = "cpu"
    resume: bool = True
    stage: str = "pretrain"
    ablation: str | None = None
    vae: str = "runs/vae_small/model"
    init_from: str | None = None
    init_streams: str = "all"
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
        if self.init_streams not in INIT_STREAMS:
            raise ValueError(f"init_streams must be one of {INIT_STREAMS}, "
                             f"got {self.init_streams!r}")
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
