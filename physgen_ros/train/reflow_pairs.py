"""The reflow pairs' folder format, the side that training reads (``train.flow_data``); the
side that makes them, with the teacher, is ``train.reflow``. Apart so that the training data
does not import the pair maker, which imports the training code (no import cycle).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from physgen_ros.data.storage import DATASET_FILE, ShardedDataset
from physgen_ros.inference.sampler_config import seed_noise
from physgen_ros.train.latents import metadata_digest, same_encoder

PAIRS_KIND = "reflow_pairs"
# 2: a pair records the other views of its grasp that its condition fused ("frames"); a
# version-1 folder has none (one view each)
PAIRS_VERSION = 2


def pair_seed(digest: str) -> int:
    """The noise seed of the view whose metadata digest is ``digest`` (31 bits)."""
    return int(digest[:8], 16) & 0x7FFFFFFF


def pair_noise(seed: int, shape: Sequence[int]) -> torch.Tensor:
    """ε of one view, ``shape`` = (C, r, r, r): the draw ``sampler.sample`` makes for ``seed``."""
    return seed_noise(seed, tuple(shape))


def check_header(root: Path, header: dict[str, Any], vae: dict[str, Any],
                 teacher: dict[str, Any] | None) -> None:
    """Refuse a folder that is not reflow pairs, holds another VAE's latents or (when
    ``teacher`` is given) another teacher's or sampler's samples."""
    if header.get("kind") != PAIRS_KIND:
        raise ValueError(f"{root} is not a reflow pairs folder (kind {header.get('kind')!r})")
    if not same_encoder(header["vae"], vae):
        raise ValueError(f"{root} holds pairs in another VAE's latent space "
                         f"({header['vae'].get('checkpoint')}); make them again")
    if teacher is not None and (header["teacher"]["sha256"] != teacher["sha256"]
                                or header["teacher"]["sampler"] != teacher["sampler"]):
        raise ValueError(f"{root} holds pairs of another teacher or sampler "
                         f"({header['teacher']}); delete it or use another folder")


class ReflowPairs:
    """The pairs of a folder for dataset ``source``: ``pairs[j]`` → (latent (C, r, r, r) float32,
    seed) for the dataset's sample ``j``; ``j in pairs`` says whether it has one.

    Checked at construction: the header (kind, VAE latent space) and every pair's metadata
    digest against its source sample. Shards are read lazily, one cached.
    """

    def __init__(self, root: str | Path, source: ShardedDataset, vae_id: dict[str, Any]) -> None:
        self.root = Path(root)
        header_path = self.root / DATASET_FILE
        if not header_path.is_file():
            raise FileNotFoundError(f"no reflow pairs in {self.root} (physgen train reflow-pairs)")
        self.header = json.loads(header_path.read_text())
        check_header(self.root, self.header, vae_id, None)
        where: dict[tuple[int, int], int] = {}
        for j in range(len(source)):
            where[source.locate(j)] = j
        self._rows: dict[int, tuple[int, int]] = {}
        self._frames: dict[int, list[int]] = {}
        for meta_path in sorted(self.root.glob("shard_*.json")):
            shard = int(meta_path.stem.split("_")[1])
            for row, d in enumerate(json.loads(meta_path.read_text())["samples"]):
                j = where.get((shard, int(d["index"])))
                if j is None or metadata_digest(source.metadata(j)) != d["source"]:
                    raise ValueError(f"{self.root} shard {shard} view {d['index']} does not "
                                     f"match {source.root} (regenerated dataset?); delete it")
                self._rows[j] = (shard, row)
                self._frames[j] = [int(k) for k in d.get("frames", ())]
        if not self._rows:
            raise ValueError(f"{self.root} holds no complete shard of pairs")
        self._open: tuple[int, dict[str, np.ndarray]] | None = None

    def __len__(self) -> int:
        return len(self._rows)

    def __contains__(self, j: int) -> bool:
        return j in self._rows

    def frames(self, j: int) -> list[int]:
        """The other views of sample ``j``'s grasp (dataset indices) the pair's condition
        fused; empty for one view."""
        return list(self._frames[j])

    def __getitem__(self, j: int) -> tuple[np.ndarray, int]:
        shard, row = self._rows[j]
        if self._open is None or self._open[0] != shard:
            with np.load(self.root / f"shard_{shard:05d}.npz") as npz:
                self._open = (shard, {k: npz[k] for k in npz.files})
        arrays = self._open[1]
        return arrays["latent"][row].astype(np.float32), int(arrays["seed"][row])
