"""``physgen train vae-iou``: the Structure-VAE's occupancy IoU on named SDF sets.

The issue's figure for the VAE is the occupancy IoU (``sdf < 0``) of posterior-mean
reconstructions of held-out objects (target ≥ 0.90). This module makes that figure one
command instead of a notebook cell, so every number in ``docs/history/training_log.md``
can be rerun:

    physgen train vae-iou --vae runs/vae_small/model \
        --set datasets/pretrain_test:object_sdf --set datasets/grasp_test:object_sdf \
        --set datasets/grasp_test:hand_sdf --n 80 --out runs/vae_small_heldout_iou.json

Choices, written down:
- the ``n`` examples are spread evenly over the set (``linspace`` over its indices), not the
  first ``n``: a grasp folder stores 24 views of one grasp next to each other, so its first
  80 examples are three objects;
- each set is scored in float32 and, because the shipped pipeline decodes under bfloat16
  autocast, in bf16 too;
- besides the mean, the report gives the 10th percentile and the median, since a mean over
  thin and bulky objects hides where the model fails, and the pooled IoU (Σ∩ / Σ∪ over the
  set), which weights objects by size: a 5-voxel-wide object loses half its IoU to a
  one-voxel boundary error, so the per-object mean is dominated by the smallest objects.
- each set also gets :func:`posterior_diagnostics` (posterior σ and latent-mean std per
  channel, and the decoded SDF's signed error near the surface);
- Pointing it at a *training* folder gives the generalisation gap (train vs held-out IoU),
  which showed that more steps alone do not reach the target.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader, Subset

from physgen_ros.models.checkpoint import load_checkpoint
from physgen_ros.models.precision import autocast
from physgen_ros.models.vae import StructureVAE
from physgen_ros.train.vae import SDFExamples, occupancy_overlaps


def parse_set(spec: str) -> tuple[str, str]:
    """``folder:key`` → ``(folder, key)``; ``key`` defaults to ``object_sdf``."""
    folder, sep, key = spec.rpartition(":")
    if not sep:
        folder, key = spec, "object_sdf"
    if not folder or not key:
        raise ValueError(f"--set {spec!r}: expected FOLDER:KEY, e.g. datasets/grasp_test:hand_sdf")
    return folder, key


def spread_indices(total: int, n: int) -> list[int]:
    """``min(n, total)`` distinct indices spread evenly over ``range(total)``, first and last
    included."""
    if total < 1:
        raise ValueError("the set holds no examples")
    n = max(1, min(int(n), total))
    return sorted(set(np.rint(np.linspace(0, total - 1, n)).astype(int).tolist()))


def _batches(dataset: SDFExamples, indices: Sequence[int], batch_size: int) -> list[torch.Tensor]:
    """The examples ``indices`` of ``dataset``, read (and decompressed) once, in batches."""
    return list(DataLoader(Subset(dataset, list(indices)), batch_size=batch_size, shuffle=False))


@torch.no_grad()
def _reconstruct(
    vae: StructureVAE, batches: Sequence[torch.Tensor], precision: str
) -> list[tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]]:
    """(SDF, posterior mean, logvar, posterior-mean reconstruction) per batch, float32."""
    vae.eval()
    device = next(vae.parameters()).device
    out = []
    for sdf in batches:
        sdf = sdf.to(device)
        with autocast(precision, device):
            _, mean, logvar = vae.encode(sdf, sample=False)
            recon = vae.decode(mean)
        out.append((sdf, mean.float(), logvar.float(), recon.float()))
    return out


def _overlaps(passes: Sequence[tuple[torch.Tensor, ...]]) -> list[tuple[int, int]]:
    """(|∩|, |∪|) of the occupancies of each reconstruction and its target."""
    out: list[tuple[int, int]] = []
    for sdf, _, _, recon in passes:
        inter, union = occupancy_overlaps(recon, sdf)
        out += list(zip(inter.tolist(), union.tolist(), strict=True))
    return out


def _ious(overlaps: list[tuple[int, int]]) -> np.ndarray:
    return np.array([i / u if u else 1.0 for i, u in overlaps])


def per_example_iou(
    vae: StructureVAE,
    dataset: SDFExamples,
    indices: Sequence[int],
    precision: str = "fp32",
    batch_size: int = 4,
) -> np.ndarray:
    """Occupancy IoU of the posterior-mean reconstruction of each example in ``indices``
    (two empty occupancies count as a perfect match, as in :func:`occupancy_iou`)."""
    batches = _batches(dataset, indices, batch_size)
    return _ious(_overlaps(_reconstruct(vae, batches, precision)))


def posterior_diagnostics(
    vae: StructureVAE, dataset: SDFExamples, indices: Sequence[int], batch_size: int = 4
) -> dict[str, list[float] | float]:
    """Per latent channel: the posterior σ (mean over entries) and the std of the posterior
    means; and the signed SDF error of the posterior-mean reconstruction in the band
    |S| < 2h, in voxels (negative: decoded too fat). Float32.

    These are the numbers that showed what held the `small` VAE back: σ ≈ 0.95 against
    means of std 0.1–0.6, and a −0.32 voxel bias.
    """
    return _diagnostics(_reconstruct(vae, _batches(dataset, indices, batch_size), "fp32"))


def _diagnostics(passes: Sequence[tuple[torch.Tensor, ...]]) -> dict[str, list[float] | float]:
    sdf = torch.cat([p[0] for p in passes])
    mean, logvar, recon = (torch.cat([p[k] for p in passes]) for k in (1, 2, 3))
    h = 2.0 / sdf.shape[-1]
    band = sdf.abs() < 2 * h
    return {
        "posterior_sigma": [
            round(float(x), 3) for x in torch.exp(0.5 * logvar).mean(dim=(0, 2, 3, 4))
        ],
        "latent_mean_std": [round(float(x), 3) for x in mean.transpose(0, 1).flatten(1).std(dim=1)],
        "band_signed_error_voxels": round(float((recon - sdf)[band].mean()) / h, 3)
        if band.any()
        else 0.0,
    }


def _summary(overlaps: list[tuple[int, int]]) -> dict[str, float]:
    iou = _ious(overlaps)
    inter, union = (sum(x) for x in zip(*overlaps, strict=True))
    return {
        "mean": round(float(iou.mean()), 4),
        "p10": round(float(np.percentile(iou, 10)), 4),
        "median": round(float(np.median(iou)), 4),
        "pooled": round(inter / union, 4) if union else 1.0,
    }


def vae_iou_report(
    vae_folder: str | Path,
    sets: Sequence[str],
    n: int = 80,
    precisions: Sequence[str] = ("fp32", "bf16"),
) -> dict:
    """The IoU summary of the VAE checkpoint ``vae_folder`` on each ``folder:key`` set."""
    vae, info = load_checkpoint(vae_folder, expected_kind="structure_vae")
    resolution = int(info["model_config"]["resolution"])
    report: dict = {"vae": str(vae_folder), "n_requested": int(n), "sets": {}}
    for spec in sets:
        folder, key = parse_set(spec)
        dataset = SDFExamples([folder], [key], resolution)
        idx = spread_indices(len(dataset), n)
        entry: dict = {"n": len(idx), "of": len(dataset)}
        batches = _batches(dataset, idx, 4)  # read once, scored at every precision
        fp32 = _reconstruct(vae, batches, "fp32")
        for p in precisions:
            entry[p] = _summary(_overlaps(fp32 if p == "fp32" else _reconstruct(vae, batches, p)))
        entry["posterior"] = _diagnostics(fp32)
        report["sets"][f"{folder}:{key}"] = entry
    return report


def main(vae_folder: str, sets: Sequence[str], n: int, out: str | None) -> dict:
    """CLI body: compute, optionally write ``out`` (JSON), return the report."""
    if not sets:
        raise ValueError("physgen train vae-iou needs at least one --set FOLDER:KEY")
    report = vae_iou_report(vae_folder, sets, n)
    if out:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_text(json.dumps(report, indent=1) + "\n")
    return report
