"""``physgen train distill``: a small SDF decoder for the guidance's gradients (issue 15).

Why. Each fresh guidance gradient decodes the one-step estimate x̂0 with the frozen VAE
decoder and backpropagates through it: ~49 GFLOP with the shipped VAE (the 16³ trunk alone
is 5.5 GFLOP forward), five of them per guided reconstruction — most of its 384 GFLOP. The
energies need Ŝ_o only near and inside the object's surface where the hand and the contacts
are, to within the saturation τ = 0.1, and their gradient's *direction* (it is normalised to
unit RMS before the update). A decoder ~3× smaller, trained to imitate the frozen one on the
latents the guidance meets, makes each gradient ~3× cheaper; the final mesh still comes from
the full decoder. Beyond the paper (it guides through the VAE decoder itself): the paper's
path stays the default (``GuidanceConfig.decoder = "full"``) until a paired evaluation
shows the distilled one costs no quality (docs/DEVELOPING.md, "The distilled guidance decoder").

What it learns. Inputs: posterior-mean latents of the training sets (the latent folders the
flow model trains on) plus Gaussian noise of a random scale σ ~ U(0, ``noise_std``) times
the per-channel latent std — the one-step estimates the guidance decodes are those latents
blurred and perturbed. Target: the frozen decoder's SDF of the same input (no ground truth:
the student must reproduce the teacher, errors included, for the gradients to agree).
Loss: inside the surface band (|teacher| < band) the L1 distance to the teacher; beyond it
only the distance to the band's edge on the teacher's side (a far-field voxel must be as far
out or in as the band, no more is asked) — unlike clamping both SDFs, which stops pulling a
voxel that sits beyond the band on the wrong side, or compressing both with tanh, whose
gradient vanishes there too. Validation adds the occupancy IoU of the two decodes
(``sdf < 0``) and the plain L1.

Run: ``physgen train distill --config config/train_guidance_decoder.yaml [key=value ...]``.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.utils.data import Dataset

from physgen_ros.data.storage import ShardedDataset
from physgen_ros.models.checkpoint import load_checkpoint, read_checkpoint_config
from physgen_ros.models.precision import autocast, check_precision
from physgen_ros.models.vae import Decoder, ResBlock3d, StructureVAE, VAEConfig
from physgen_ros.train.config import (
    DataConfig,
    OptimConfig,
    ScheduleConfig,
    check_device,
    load_config,
)
from physgen_ros.train.distributed import DistInfo
from physgen_ros.train.latents import latent_stats
from physgen_ros.train.state import seed_everything
from physgen_ros.train.trainer import FitResult, fit, run_main
from physgen_ros.train.vae import occupancy_iou


@dataclass(frozen=True)
class StudentSpec:
    """The student decoder's widths (per level at R/4, R/2, R: the VAE's order, reversed
    in the decoder) — the teacher's latent channels and resolution are taken from it."""

    channels: tuple[int, int, int] = (8, 16, 32)
    blocks: tuple[int, int, int] = (0, 1, 1)
    middle_blocks: int = 2

    def build(self, teacher: VAEConfig) -> VAEConfig:
        return VAEConfig(
            resolution=teacher.resolution,
            latent_channels=teacher.latent_channels,
            channels=tuple(self.channels),
            blocks=tuple(self.blocks),
            middle_blocks=self.middle_blocks,
        )


@dataclass(frozen=True)
class DistillConfig:
    """The experiment config of ``physgen train distill`` (``config/train_guidance_decoder.yaml``).

    ``data.train`` / ``data.val`` are *latent* folders (``physgen train encode`` output) of
    the teacher VAE; ``latent_keys`` the arrays that count as examples.
    """

    out: str = "runs/guidance_decoder"
    seed: int = 0
    device: str = "cpu"
    resume: bool = True
    precision: str = "auto"
    teacher: str = "physgen_ros/weights/stage_a/vae"
    # filled in by the run from the teacher's checkpoint (not set by hand): the student fits
    # this VAE's decoder only, and `physgen train ship` checks it against the shipped VAE
    teacher_sha256: str | None = None
    # a guidance decoder (an ``sdf_decoder`` folder, e.g. a Stage A folder's guidance_decoder/)
    # whose weights start the student; a run in out/ still resumes from its own state. Why:
    # runs/ does not survive between sessions here (this run was lost three times, at 1217,
    # ~580 and ~760 steps), so each session's piece is shipped and the next one starts from it
    init_from: str | None = None
    latent_keys: tuple[str, ...] = ("object_latent",)
    noise_std: float = 0.5
    band: float = 0.3
    data: DataConfig = field(default_factory=DataConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    schedule: ScheduleConfig = field(default_factory=ScheduleConfig)
    model: StudentSpec = field(default_factory=StudentSpec)

    def __post_init__(self) -> None:
        check_device(self.device)
        check_precision(self.precision)
        if self.noise_std < 0:
            raise ValueError(f"noise_std must be ≥ 0, got {self.noise_std}")
        if self.band <= 0:
            raise ValueError(f"band must be > 0, got {self.band}")
        if not self.latent_keys:
            raise ValueError("latent_keys must name at least one latent array")


def load_distill_config(path: str | Path | None, overrides: Sequence[str] = ()) -> DistillConfig:
    """``physgen train distill --config FILE key=value ...`` → the config ``main`` takes."""
    return load_config(DistillConfig, path, overrides)


class LatentExamples(Dataset):
    """The latents of one or more latent folders as ``(C, r, r, r)`` float32 tensors."""

    def __init__(self, roots: Sequence[str | Path], keys: Sequence[str]) -> None:
        if not roots:
            raise ValueError("no latent folders given")
        self.sets = [ShardedDataset(r) for r in roots]
        self.examples = [
            (d, i, k) for d, ds in enumerate(self.sets) for i in range(len(ds)) for k in keys
        ]
        self.keys = tuple(keys)
        if not self.examples:
            raise ValueError(f"no latents in {list(map(str, roots))}")

    def __len__(self) -> int:
        return len(self.examples)

    def __getitem__(self, j: int) -> torch.Tensor:
        d, i, key = self.examples[j]
        arrays = self.sets[d][i][0]
        if key not in arrays:
            raise ValueError(f"{self.sets[d].root} sample {i} has no {key!r}")
        return torch.from_numpy(np.asarray(arrays[key], dtype=np.float32))


def channel_std(roots: Sequence[str | Path], key: str) -> torch.Tensor:
    """Per-channel std ``(C,)`` of ``key`` over the latent folders (their pooled moments)."""
    total = sq = mean_sum = None
    for root in roots:
        s = latent_stats(root)[key]
        n = s["count"]
        m = np.asarray(s["channel_mean"]) * n
        q = (np.asarray(s["channel_std"]) ** 2 + np.asarray(s["channel_mean"]) ** 2) * n
        total = n if total is None else total + n
        mean_sum = m if mean_sum is None else mean_sum + m
        sq = q if sq is None else sq + q
    mean = mean_sum / total
    return torch.as_tensor(np.sqrt(np.maximum(sq / total - mean**2, 0.0)), dtype=torch.float32)


def band_l1(pred: torch.Tensor, target: torch.Tensor, band: float) -> torch.Tensor:
    """Mean distance from ``pred`` to what ``target`` allows (module docstring): the value
    itself inside the band, [band, ∞) above it, (−∞, −band] below it."""
    inf = torch.full_like(target, float("inf"))
    above, below = target >= band, target <= -band
    lo = torch.where(above, torch.full_like(target, band), torch.where(below, -inf, target))
    hi = torch.where(below, torch.full_like(target, -band), torch.where(above, inf, target))
    return (pred - torch.clamp(pred, lo, hi)).abs().mean()


class DistillObjective(nn.Module):
    """:func:`band_l1` between the student and the frozen teacher (module docstring)."""

    def __init__(self, student: Decoder, teacher: Decoder, std: torch.Tensor, noise_std: float,
                 band: float, precision: str = "fp32") -> None:
        super().__init__()
        self.student = student
        self.__dict__["teacher"] = teacher.eval().requires_grad_(False)  # not a submodule
        self.register_buffer("std", std.reshape(1, -1, 1, 1, 1).clone())
        self.noise_std, self.band = float(noise_std), float(band)
        self.precision = check_precision(precision)

    def forward(self, z: torch.Tensor, generator: torch.Generator | None = None
                ) -> tuple[torch.Tensor, dict[str, float]]:
        if generator is None:
            raise ValueError("DistillObjective needs an explicit torch.Generator (seeded)")
        n = z.shape[0]
        sigma = self.noise_std * torch.rand(n, generator=generator, device=z.device)
        eps = torch.randn(z.shape, generator=generator, device=z.device, dtype=z.dtype)
        z = z + sigma.reshape(-1, 1, 1, 1, 1) * self.std * eps
        with torch.no_grad(), autocast(self.precision, z.device):
            target = self.teacher(z).float()
        with autocast(self.precision, z.device):
            pred = self.student(z).float()
        loss = band_l1(pred, target, self.band)
        terms = {"l1_band": float(loss.detach())}
        if not self.training:
            terms["iou"] = float(occupancy_iou(pred, target).mean())
            terms["l1"] = float((pred - target).abs().mean())
        return loss, terms


def gradient_agreement(
    student: Decoder,
    teacher: Decoder,
    z: torch.Tensor,
    hand_sdf: torch.Tensor,
    contacts: torch.Tensor,
    lambda_ni: float = 10.0,
    lambda_c: float = 1.0,
    tau: float = 0.1,
) -> dict[str, float]:
    """How well the student stands in for the teacher in the guidance: per sample, the
    energy E = λ_NI L_NI + λ_C L_C of both decodes of ``z`` and the cosine between their
    ∇_z E (the guidance normalises the gradient, so its direction is what steers).

    ``z`` ``(N, C, r, r, r)``; ``hand_sdf``, ``contacts`` ``(N, 1, R, R, R)``. Returns means
    over the samples whose teacher gradient is not zero: ``cosine``, ``energy_teacher``,
    ``energy_student`` and ``n``.
    """
    from physgen_ros.inference.physics import decoded_physics_terms

    grads, energies = [], []
    for decoder in (teacher, student):
        x = z.detach().clone().requires_grad_(True)
        with torch.enable_grad():
            ni, c = decoded_physics_terms(decoder, x, hand_sdf, contacts, tau, region=True)
            energy = lambda_ni * ni + lambda_c * c
            if energy.requires_grad:
                energy.sum().backward()
        grads.append(torch.zeros_like(z) if x.grad is None else x.grad.flatten(1))
        energies.append(energy.detach())
    g_t, g_s = grads
    keep = g_t.flatten(1).norm(dim=1) > 0
    cos = torch.nn.functional.cosine_similarity(g_t.flatten(1), g_s.flatten(1), dim=1)
    n = int(keep.sum())
    if n == 0:
        return {"cosine": float("nan"), "energy_teacher": float("nan"),
                "energy_student": float("nan"), "n": 0}
    return {"cosine": float(cos[keep].mean()), "energy_teacher": float(energies[0][keep].mean()),
            "energy_student": float(energies[1][keep].mean()), "n": n}


def load_teacher(path: str | Path) -> tuple[StructureVAE, str]:
    """The frozen teacher VAE and its weights sha256 (recorded in the student's checkpoint)."""
    vae, _ = load_checkpoint(path, expected_kind="structure_vae")
    return vae.requires_grad_(False), read_checkpoint_config(path)["weights"]["sha256"]


def _init_student(student: Decoder, path: str | Path, teacher_sha: str) -> None:
    """Load ``path``'s weights into ``student``: the same widths and the same teacher only."""
    init, info = load_checkpoint(path, expected_kind="sdf_decoder")
    recorded = (info.get("train_config") or {}).get("teacher_sha256")
    if recorded != teacher_sha:
        raise ValueError(f"init_from {path}: distilled from the VAE with weights sha256 "
                         f"{recorded}, not from this run's teacher ({teacher_sha})")
    try:
        student.load_state_dict(init.state_dict())
    except RuntimeError as exc:  # other widths or blocks
        raise ValueError(f"init_from {path}: its decoder does not match model: ({exc})") from exc


def train_distill(cfg: DistillConfig, dist_info: DistInfo) -> tuple[FitResult, dict]:
    """Steps of :func:`main`, for callers that want the trained modules back."""
    seed_everything(cfg.seed)
    teacher, teacher_sha = load_teacher(cfg.teacher)
    started = Path(cfg.out) / "experiment.json"  # a run to resume: it must keep its teacher
    recorded = cfg.teacher_sha256
    if recorded is None and cfg.resume and started.is_file():
        recorded = json.loads(started.read_text()).get("teacher_sha256")
    if recorded not in (None, teacher_sha):
        raise ValueError(f"teacher {cfg.teacher} is not the VAE this run was started with "
                         f"(weights sha256 {teacher_sha}, recorded {recorded})")
    cfg = dataclasses.replace(cfg, teacher_sha256=teacher_sha)  # recorded in the checkpoint
    teacher = teacher.to(dist_info.device)
    student = Decoder(cfg.model.build(teacher.cfg))
    for module in student.modules():  # residual blocks start as the identity (as the VAE's)
        if isinstance(module, ResBlock3d):
            nn.init.zeros_(module.conv2.weight)
            nn.init.zeros_(module.conv2.bias)
    if cfg.init_from is not None:
        _init_student(student, cfg.init_from, teacher_sha)
    if not cfg.data.train:
        raise ValueError("data.train: give at least one latent folder")
    train_set = LatentExamples(cfg.data.train, cfg.latent_keys)
    val_set = LatentExamples(cfg.data.val, cfg.latent_keys) if cfg.data.val else None
    std = channel_std(cfg.data.train, cfg.latent_keys[0]).to(dist_info.device)
    result = fit(
        cfg,
        student,
        lambda m: DistillObjective(m, teacher.decoder, std, cfg.noise_std, cfg.band,
                                   cfg.precision),
        train_set,
        val_set,
        dist_info,
    )
    return result, {"train_examples": len(train_set), "teacher_sha256": teacher_sha}


def main(cfg: DistillConfig) -> dict:
    """Train the student decoder of ``cfg``; return (and print on rank 0) a summary."""
    return run_main(cfg, train_distill, ("val_iou", "iou"))


__all__ = [
    "DistillConfig",
    "DistillObjective",
    "LatentExamples",
    "StudentSpec",
    "band_l1",
    "channel_std",
    "gradient_agreement",
    "load_distill_config",
    "main",
    "train_distill",
]
