"""``physgen train vae``: the Structure-VAE on the data engine's SDF grids.

Examples. Every SDF array named in ``sdf_keys`` that a sample holds is one training
example: a rendered object gives its ``object_sdf``, a grasp scene its ``object_sdf`` and its
``hand_sdf`` (the same encoder later maps the posed hand to x_{0,h}, so it must reconstruct
hands too). All examples are shuffled together uniformly, so hands make up exactly their
share of the SDFs in the data (half of a pure grasp dataset). Grids are stored float16 and
trained float32. A stored grid finer than the model's resolution by an integer factor is
average-pooled down (exact for the voxel-centre SDF of a plane; used for quick, coarse runs).

Validation and the shipped figure: posterior-mean reconstructions of held-out examples,
scored by the objective's terms and by the occupancy IoU of ``sdf < 0``
(:func:`vae_occupancy_iou`; the issue's target is ≥ 0.90).

Run: ``python -m physgen_ros.train.vae --config config/train_vae_small.yaml [key=value ...]``
(or ``physgen train vae``); under ``torchrun --nproc_per_node N`` for several processes.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from torch.utils.data import DataLoader, Dataset, Subset

from physgen_ros.data.storage import ShardedDataset, logical_name, shard_paths
from physgen_ros.models.checkpoint import load_checkpoint
from physgen_ros.models.precision import autocast, check_precision
from physgen_ros.models.vae import VAE_PRESETS, StructureVAE, VAEConfig
from physgen_ros.models.vae_loss import VAELossConfig, vae_loss
from physgen_ros.train.config import (
    DataConfig,
    OptimConfig,
    ScheduleConfig,
    check_device,
    load_config,
)
from physgen_ros.train.distributed import DistInfo
from physgen_ros.train.state import seed_everything
from physgen_ros.train.trainer import FitResult, fit, run_main

# ---------------------------------------------------------------------------- config


@dataclass(frozen=True)
class VAEModelSpec:
    """A named preset (``tiny``, ``small``, ``base``) plus any :class:`VAEConfig` field."""

    preset: str = "small"
    resolution: int | None = None
    latent_channels: int | None = None
    channels: tuple[int, int, int] | None = None
    blocks: tuple[int, int, int] | None = None
    middle_blocks: int | None = None

    def __post_init__(self) -> None:
        if self.preset not in VAE_PRESETS:
            raise ValueError(
                f"model.preset must be one of {sorted(VAE_PRESETS)}, got {self.preset!r}"
            )

    def build(self) -> VAEConfig:
        """The preset with the given fields replaced."""
        overrides = {
            f.name: getattr(self, f.name)
            for f in dataclasses.fields(self)
            if f.name != "preset" and getattr(self, f.name) is not None
        }
        return dataclasses.replace(VAE_PRESETS[self.preset](), **overrides)


@dataclass(frozen=True)
class VAETrainConfig:
    """The experiment config of ``physgen train vae`` (see ``config/train_vae_small.yaml``)."""

    out: str = "runs/vae"
    seed: int = 0
    device: str = "cpu"
    resume: bool = True
    sdf_keys: tuple[str, ...] = ("object_sdf", "hand_sdf")
    precision: str = "auto"  # auto | fp32 | bf16 (autocast; see models/precision.py)
    data: DataConfig = field(default_factory=DataConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    schedule: ScheduleConfig = field(default_factory=ScheduleConfig)
    model: VAEModelSpec = field(default_factory=VAEModelSpec)
    loss: VAELossConfig = field(default_factory=VAELossConfig)
    # A VAE checkpoint folder whose weights a fresh run starts from (a resumed run reads its
    # own state instead); its model config must equal this one.
    init_from: str | None = None
    # ``all``, or ``decoder``: the encoder is frozen and the decoder learns to decode the
    # posterior *mean*, the latent the flow model is trained on and generates. The latent
    # space (and so every latent folder and flow model made with ``init_from``) is unchanged;
    # the same stage as Stable Diffusion's fine-tuned "ft-MSE" decoder. Added after finding
    # that the jointly trained `small` VAE kept posterior σ ≈ 0.95 against latent means of
    # std 0.1–0.6: its decoder learnt to expect that noise and decoded the noiseless mean
    # 0.3 voxel fat (docs/history/training_log.md, "stage 2: the decoder on posterior means").
    train_parts: str = "all"
    # Decoder stage only: decode z = μ + s·σ·ε (s = this scale, σ the frozen posterior's)
    # instead of the mean μ, so the decoder stays forgiving of latents off the posterior means
    # (the flow model's). 0 decodes μ; 1 is the full posterior, as joint training does.
    decoder_posterior_scale: float = 0.0

    def __post_init__(self) -> None:
        check_device(self.device)
        check_precision(self.precision)
        if not self.sdf_keys:
            raise ValueError("sdf_keys must name at least one SDF array")
        if self.train_parts not in ("all", "decoder"):
            raise ValueError(f"train_parts must be 'all' or 'decoder', got {self.train_parts!r}")
        if self.train_parts == "decoder" and not self.init_from:
            raise ValueError("train_parts=decoder needs init_from: a trained VAE's encoder")
        if not 0.0 <= self.decoder_posterior_scale <= 1.0:
            raise ValueError(
                f"decoder_posterior_scale must be in [0, 1], got {self.decoder_posterior_scale}"
            )
        if self.decoder_posterior_scale and self.train_parts != "decoder":
            raise ValueError("decoder_posterior_scale applies to train_parts=decoder only")


def load_vae_config(path: str | Path | None, overrides: Sequence[str] = ()) -> VAETrainConfig:
    """``physgen train vae --config FILE key=value ...`` → the config ``main`` takes."""
    return load_config(VAETrainConfig, path, overrides)


# ---------------------------------------------------------------------------- data


def _arrays_per_sample(ds: ShardedDataset) -> list[set[str]]:
    """The array names of every sample of ``ds``, read from the shards' zip directories
    (no array is decompressed). Walks the shards in ``ShardedDataset``'s order and checks
    the alignment against its metadata."""
    names: list[set[str]] = []
    metas: list[dict] = []
    for sidecar in sorted(ds.root.glob("shard_*.json")):
        npz_path = shard_paths(ds.root, int(sidecar.stem.split("_")[1]))[0]
        if not npz_path.is_file():
            continue
        samples = json.loads(sidecar.read_text())["samples"]
        with np.load(npz_path) as npz:
            files = npz.files
        per = [set() for _ in samples]
        for key in files:
            idx, _, name = key.partition("/")
            per[int(idx)].add(logical_name(name))
        names += per
        metas += samples
    if len(names) != len(ds) or any(m != ds.metadata(i) for i, m in enumerate(metas)):
        raise ValueError(f"{ds.root}: shard layout does not match ShardedDataset's index")
    return names


class SDFExamples(Dataset):
    """SDF grids of one or more dataset folders as ``(1, R, R, R)`` float32 tensors.

    Parameters
    ----------
    roots : sequence of paths
        Dataset folders (:class:`~physgen_ros.data.storage.ShardedDataset`).
    keys : sequence of str
        Array names that count as examples (each one a sample holds is one example).
    resolution : int
        The model's grid size; stored grids must equal it or be an integer multiple of it.
    """

    def __init__(self, roots: Sequence[str | Path], keys: Sequence[str], resolution: int) -> None:
        if not roots:
            raise ValueError("no dataset folders given")
        self.sets = [ShardedDataset(r) for r in roots]
        self.resolution = int(resolution)
        self.examples: list[tuple[int, int, str]] = []
        for d, ds in enumerate(self.sets):
            for i, names in enumerate(_arrays_per_sample(ds)):
                self.examples += [(d, i, k) for k in keys if k in names]
        if not self.examples:
            raise ValueError(f"no sample in {list(map(str, roots))} holds any of {list(keys)}")

    def __len__(self) -> int:
        return len(self.examples)

    def counts(self) -> dict[str, int]:
        """Examples per array name."""
        out: dict[str, int] = {}
        for _, _, key in self.examples:
            out[key] = out.get(key, 0) + 1
        return out

    def __getitem__(self, j: int) -> torch.Tensor:
        d, i, key = self.examples[j]
        grid = self.sets[d][i][0][key]
        r = grid.shape[0]
        if grid.ndim != 3 or len(set(grid.shape)) != 1 or r % self.resolution:
            raise ValueError(
                f"{self.sets[d].root} sample {i} {key}: shape {grid.shape} is not a cube whose "
                f"side is a multiple of the model resolution {self.resolution}"
            )
        sdf = torch.from_numpy(grid.astype(np.float32))[None]  # (1, r, r, r), [z, y, x]
        if r != self.resolution:
            sdf = F.avg_pool3d(sdf[None], r // self.resolution)[0]
        return sdf


# ---------------------------------------------------------------------------- objective


def occupancy_overlaps(
    pred: torch.Tensor, target: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-example voxel counts (|∩|, |∪|) of the occupancies ``sdf < 0``; ``(N, 1, R, R, R)``
    → two ``(N,)`` int64 tensors."""
    a, b = (pred < 0).flatten(1), (target < 0).flatten(1)
    return (a & b).sum(dim=1), (a | b).sum(dim=1)


def occupancy_iou(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Per-example IoU of the occupancies ``sdf < 0``; ``(N, 1, R, R, R)`` → ``(N,)``.

    Two empty occupancies count as a perfect match (IoU 1).
    """
    inter, union = (x.double() for x in occupancy_overlaps(pred, target))
    return torch.where(union > 0, inter / union.clamp(min=1), torch.ones_like(union))


class VAEObjective(nn.Module):
    """Eq. (total_geom_vae) on a batch of SDFs; eval mode decodes the posterior mean and
    adds the occupancy IoU to the terms."""

    def __init__(
        self,
        vae: StructureVAE,
        loss: VAELossConfig,
        precision: str = "fp32",
        freeze_encoder: bool = False,
        posterior_scale: float = 0.0,
    ) -> None:
        super().__init__()
        self.vae = vae
        self.loss_cfg = loss
        self.precision = check_precision(precision)
        self.freeze_encoder = bool(freeze_encoder)
        self.posterior_scale = float(posterior_scale)

    def forward(
        self, sdf: torch.Tensor, generator: torch.Generator | None = None
    ) -> tuple[torch.Tensor, dict[str, float]]:
        with autocast(self.precision, sdf.device):  # the model only; losses in float32
            if self.freeze_encoder:  # decoder stage: no encoder grads; μ, or μ + s·σ·ε
                with torch.no_grad():
                    sample = self.training and self.posterior_scale > 0
                    z, mean, logvar = self.vae.encode(sdf, sample=sample, generator=generator)
                    z = mean + self.posterior_scale * (z - mean)
            else:
                z, mean, logvar = self.vae.encode(sdf, sample=self.training, generator=generator)
            recon = self.vae.decode(z)  # (N, 1, R, R, R)
        recon, mean, logvar = recon.float(), mean.float(), logvar.float()
        total, terms = vae_loss(recon, sdf, mean, logvar, self.loss_cfg)
        if not self.training:
            terms["iou"] = float(occupancy_iou(recon, sdf).mean())
        return total, terms


@torch.no_grad()
def vae_occupancy_iou(model: StructureVAE, dataset: Dataset, n: int, batch_size: int = 4) -> float:
    """Mean occupancy IoU (``sdf < 0``) of posterior-mean reconstructions of the first ``n``
    examples of ``dataset`` (``(1, R, R, R)`` SDF tensors, e.g. :class:`SDFExamples`)."""
    n = min(int(n), len(dataset))
    if n < 1:
        raise ValueError("vae_occupancy_iou needs at least one example")
    was_training = model.training
    model.eval()
    device = next(model.parameters()).device
    scores = []
    for sdf in DataLoader(Subset(dataset, range(n)), batch_size=batch_size, shuffle=False):
        sdf = sdf.to(device)
        z, _, _ = model.encode(sdf, sample=False)
        scores.append(occupancy_iou(model.decode(z), sdf))
    model.train(was_training)
    return float(torch.cat(scores).mean())


# ---------------------------------------------------------------------------- entry point


def train_vae(cfg: VAETrainConfig, dist_info: DistInfo) -> tuple[FitResult, dict]:
    """Steps 1–4 of :func:`main`, for callers that want the trained modules back (tests,
    notebooks); ``dist_info`` from :func:`~physgen_ros.train.distributed.init_distributed`."""
    # 1. Seeds, before anything draws (every rank builds the same initial weights).
    seed_everything(cfg.seed)
    # 2. Model from the preset and its overrides.
    model_cfg = cfg.model.build()
    model = StructureVAE(model_cfg)
    if cfg.init_from:
        _load_init(model, cfg.init_from)
    if cfg.train_parts == "decoder":
        model.encoder.requires_grad_(False)  # the trainer optimises only what needs grad
    # 3. Examples: object and hand SDFs, float32, at the model's resolution.
    if not cfg.data.train:
        raise ValueError("data.train: give at least one dataset folder")
    train_set = SDFExamples(cfg.data.train, cfg.sdf_keys, model_cfg.resolution)
    val_set = (
        SDFExamples(cfg.data.val, cfg.sdf_keys, model_cfg.resolution) if cfg.data.val else None
    )
    # 4. Train; the EMA weights are exported to cfg.out/model and scored on val_set.
    result = fit(
        cfg,
        model,
        lambda m: VAEObjective(
            m, cfg.loss, cfg.precision, cfg.train_parts == "decoder", cfg.decoder_posterior_scale
        ),
        train_set,
        val_set,
        dist_info,
    )
    info = {
        "train_examples": train_set.counts(),
        "val_examples": min(cfg.data.val_examples, len(val_set)) if val_set is not None else 0,
    }
    return result, info


def _load_init(model: StructureVAE, folder: str) -> None:
    """Copy the weights of the VAE checkpoint ``folder`` into ``model`` (same config)."""
    init, info = load_checkpoint(folder, expected_kind="structure_vae")
    if init.cfg != model.cfg:
        raise ValueError(
            f"init_from {folder}: its model config {info['model_config']} differs from this "
            f"run's {dataclasses.asdict(model.cfg)}"
        )
    model.load_state_dict(init.state_dict())


def main(cfg: VAETrainConfig) -> dict:
    """Train the Structure-VAE described by ``cfg``; return (and print on rank 0) a summary.

    One process by default; under ``torchrun`` each process joins the job from its
    environment. The summary gives the exported checkpoint, the final train and validation
    figures (``val_iou``: occupancy IoU of the EMA model on held-out examples) and the mean
    step time.
    """
    return run_main(cfg, train_vae, ("val_iou", "iou"))


def _parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="python -m physgen_ros.train.vae", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--config", help="YAML or JSON experiment config")
    parser.add_argument("overrides", nargs="*", help="dotted overrides, e.g. optim.lr=3e-4")
    return parser.parse_args(argv)


if __name__ == "__main__":
    args = _parse_args(sys.argv[1:])
    main(load_vae_config(args.config, args.overrides))
