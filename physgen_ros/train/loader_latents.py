"""Latents encoded where each training example is made, instead of a pre-encoded sidecar.

The sidecar (:mod:`physgen_ros.train.latents`) encodes every sample of a dataset once, and
pays off when several runs read one dataset. A single run on a freshly generated dataset
reads fewer samples than the set holds (issue 29's recipe: 1500 steps × 4 = 6000 examples of
10 896 samples) and, with ``data.workers: 1``, its loader worker has a core of its own while
the main process steps: encoding there (``data.encode_in_loader: true``) overlaps the encode
with training instead of running it first. Measured 2026-12-25 (2-core AMD EPYC, AVX2, fp32):
a sidecar shard of 48 samples takes ~25 s of a core, ~95 core-minutes for the ablation's three
training sets, before the first step.

The latents are the ones the sidecar stores: the posterior mean of the frozen VAE's encoder
on the stored grids average-pooled to its resolution, in the precision the flow training
resolves, rounded to the sidecar's float16 (``latents.encode_grids``, the same function).
Only the batch differs (a sample's object and hand grids together, not 8 samples), which can move a
value by float rounding before the float16 rounding; that is below the differences between
two CPUs encoding the same sidecar.
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np

from physgen_ros.models.precision import resolve_precision
from physgen_ros.models.vae import StructureVAE
from physgen_ros.train.latents import LATENT_KEYS, encode_grids


class SampleEncoder:
    """``encoder(arrays, where)`` → ``{"object_latent", "hand_latent"}`` of one stored sample
    (``hand_latent`` only where it has a ``hand_sdf``), float16 like a sidecar shard's.

    Holds a CPU copy of the VAE (loader workers encode on the CPU whatever device the flow
    trains on); ``precision`` is resolved once, here, so a worker does not probe the machine.
    """

    def __init__(self, vae: StructureVAE, precision: str = "auto") -> None:
        self.vae = copy.deepcopy(vae).cpu().eval().requires_grad_(False)
        self.precision = resolve_precision(precision, "cpu")

    def __call__(self, arrays: dict[str, Any], where: str) -> dict[str, np.ndarray]:
        keys = [k for k in LATENT_KEYS if k in arrays]
        if "object_sdf" not in keys:
            raise ValueError(f"{where}: no object_sdf to encode")
        grids = [np.asarray(arrays[k]) for k in keys]
        latents = encode_grids(self.vae, grids, len(grids), where, self.precision)
        return {LATENT_KEYS[k]: z for k, z in zip(keys, latents, strict=True)}
