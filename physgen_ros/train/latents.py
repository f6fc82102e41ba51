"""Pre-encoded VAE latents: a sidecar folder of shards next to a dataset.

Flow training regresses latents x0 = E(S_o) and conditions on hand latents x_{0,h} = E(S_h).
Encoding 64³ SDFs with the VAE every step would dominate CPU training, so the posterior means
are computed once per (dataset, VAE) and stored (:func:`encode_latents`); flow training reads
them from here and everything else (images, masks, contacts, hand SDFs) from the dataset.

Layout of a latent folder (the storage format of ``physgen_ros.data.storage``)::

    LAT/dataset.json        kind "latents", the VAE checkpoint (path, weights sha256, config),
                            the source folder, key names and dtype
    LAT/shard_00007.npz     one latent shard per source shard, same number, same sample order:
    LAT/shard_00007.json    arrays "object_latent" (and "hand_latent" where the sample has a
                            hand SDF), metadata {"source": digest of the source sample's metadata}
    LAT/latent_stats.json   per-key, per-channel mean/std over the folder (written at the end)

Resumable: complete shards are skipped, so a killed or partial encode is finished by running
the same command again. Stale latents are detected, not silently used: a folder encoded by
another VAE (weights sha256) is refused both by :func:`encode_latents` and by
:func:`check_latents`, and every sample's metadata digest must match its source sample (a
regenerated dataset is caught too).

Latents are stored float16 (relative rounding ≤ 2⁻¹¹, far below the flow's regression noise;
halves the disk and read cost); they are the raw posterior means, unnormalised — the sampler
decodes the flow's output directly, so the flow lives in the VAE's own latent scale (see
``latent_stats.json`` for it).
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from safetensors.torch import load_file
from tqdm import tqdm

from physgen_ros.data.storage import (
    DATASET_FILE,
    ShardedDataset,
    decode_array,
    logical_name,
    shard_is_complete,
    shard_paths,
    write_shard,
)
from physgen_ros.models.checkpoint import load_checkpoint, read_checkpoint_config
from physgen_ros.models.precision import autocast
from physgen_ros.models.vae import StructureVAE

LATENTS_KIND = "latents"
LATENTS_VERSION = 1
STATS_FILE = "latent_stats.json"
#: source SDF array → latent array
LATENT_KEYS = {"object_sdf": "object_latent", "hand_sdf": "hand_latent"}
LATENT_DTYPE = "float16"


def metadata_digest(meta: dict) -> str:
    """A short digest of a sample's metadata: ties a latent to the sample it encodes."""
    return hashlib.sha1(json.dumps(meta, sort_keys=True).encode()).hexdigest()[:16]


def encoder_sha256(vae_checkpoint: str | Path) -> str:
    """sha256 over the encoder's tensors (names, dtypes, shapes, bytes) of a VAE checkpoint.

    Latents are the encoder's posterior means, so they stay valid for any VAE with the same
    encoder: a decoder-only stage (``train_parts=decoder``) changes the weights file but not
    this digest.
    """
    tensors = load_file(str(Path(vae_checkpoint) / "model.safetensors"))
    digest = hashlib.sha256()
    for name in sorted(n for n in tensors if n.startswith("encoder.")):
        t = tensors[name].contiguous()
        digest.update(f"{name}|{t.dtype}|{tuple(t.shape)}|".encode())
        digest.update(t.view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return digest.hexdigest()


def vae_fingerprint(vae_checkpoint: str | Path) -> dict[str, Any]:
    """The VAE identity recorded with latents: resolved path, weights sha256, the encoder's
    sha256 (:func:`encoder_sha256`), model config."""
    info = read_checkpoint_config(vae_checkpoint)
    if info["kind"] != "structure_vae":
        raise ValueError(f"{vae_checkpoint} holds a {info['kind']!r} model, not a structure_vae")
    sha = info.get("weights", {}).get("sha256")
    if not sha:
        raise ValueError(f"{vae_checkpoint}/config.json records no weights sha256")
    return {
        "checkpoint": str(Path(vae_checkpoint).resolve()),
        "sha256": sha,
        "encoder_sha256": encoder_sha256(vae_checkpoint),
        "model_config": info["model_config"],
    }


def same_encoder(recorded: dict[str, Any], vae: dict[str, Any]) -> bool:
    """Whether latents recorded with fingerprint ``recorded`` fit the VAE ``vae``.

    Compares the encoders' digests. A record written before the digest existed is matched by
    its full weights sha256, or, when the checkpoint it names still holds those weights, by
    that checkpoint's encoder digest.
    """
    if recorded.get("sha256") == vae["sha256"]:
        return True
    enc = recorded.get("encoder_sha256")
    if enc is None:
        path = recorded.get("checkpoint")
        try:
            if path and read_checkpoint_config(path).get("weights", {}).get("sha256") == (
                recorded.get("sha256")
            ):
                enc = encoder_sha256(path)
        except (FileNotFoundError, ValueError):
            return False
    return enc is not None and enc == vae.get("encoder_sha256")


def _header(source: Path, vae: dict[str, Any]) -> dict[str, Any]:
    return {
        "kind": LATENTS_KIND,
        "format_version": LATENTS_VERSION,
        "source": str(source.resolve()),
        "keys": dict(LATENT_KEYS),
        "dtype": LATENT_DTYPE,
        "vae": vae,
    }


def _stale_message(root: Path, old_sha: str, new_sha: str, old_path: str, new_path: str) -> str:
    return (
        f"stale latents: {root} was encoded by VAE {old_path} (weights sha256 {old_sha[:12]}…), "
        f"but the VAE now is {new_path} (sha256 {new_sha[:12]}…); delete the folder or pick "
        "another one and encode again (physgen train encode)"
    )


def read_latents_header(root: str | Path) -> dict[str, Any]:
    """``dataset.json`` of a latent folder, checked to be one."""
    path = Path(root) / DATASET_FILE
    if not path.is_file():
        raise FileNotFoundError(
            f"no latents at {root} ({DATASET_FILE} missing); encode them first "
            "(physgen train encode --config FILE)"
        )
    header = json.loads(path.read_text())
    if header.get("kind") != LATENTS_KIND or header.get("format_version") != LATENTS_VERSION:
        raise ValueError(f"{path}: not a version-{LATENTS_VERSION} latent folder")
    return header


def _check_header(root: Path, header: dict[str, Any], vae: dict[str, Any]) -> None:
    old = header["vae"]
    if not same_encoder(old, vae):
        raise ValueError(
            _stale_message(
                root,
                old.get("sha256", "?"),
                vae["sha256"],
                old.get("checkpoint", "?"),
                vae["checkpoint"],
            )
        )
    if header.get("keys") != LATENT_KEYS or header.get("dtype") != LATENT_DTYPE:
        raise ValueError(
            f"{root}: written with keys {header.get('keys')} / dtype "
            f"{header.get('dtype')}, this code uses {LATENT_KEYS} / {LATENT_DTYPE}"
        )


def _source_shards(source: Path) -> list[int]:
    """Numbers of the complete shards of a dataset folder, in ShardedDataset's order."""
    shards = [int(p.stem.split("_")[1]) for p in sorted(source.glob("shard_*.json"))]
    return [s for s in shards if shard_paths(source, s)[0].is_file()]


def _to_resolution(grids: np.ndarray, resolution: int, where: str) -> torch.Tensor:
    """Stored ``(N, r, r, r)`` grids → ``(N, 1, R, R, R)`` float32, average-pooled by r / R."""
    r = grids.shape[-1]
    if grids.ndim != 4 or len(set(grids.shape[1:])) != 1 or r % resolution:
        raise ValueError(
            f"{where}: grids of shape {grids.shape[1:]} are not cubes whose side is "
            f"a multiple of the VAE resolution {resolution}"
        )
    x = torch.from_numpy(grids.astype(np.float32))[:, None]
    return F.avg_pool3d(x, r // resolution) if r != resolution else x


@torch.no_grad()
def encode_grids(
    vae: StructureVAE, grids: list[np.ndarray], batch_size: int, where: str, precision: str = "fp32"
) -> list[np.ndarray]:
    """Posterior means of ``grids`` (stored ``(r, r, r)`` SDFs, pooled to the VAE's resolution),
    ``batch_size`` at a time, as float16 ``(C, R/4, R/4, R/4)`` arrays: what a sidecar stores
    and what the loader encodes (``train/loader_latents.py``)."""
    device = next(vae.parameters()).device
    out: list[np.ndarray] = []
    for i in range(0, len(grids), batch_size):
        x = _to_resolution(np.stack(grids[i : i + batch_size]), vae.cfg.resolution, where)
        with torch.no_grad(), autocast(precision, device):
            _, mean, _ = vae.encode(x.to(device), sample=False)  # (n, C, R/4, R/4, R/4)
        mean = mean.float()
        out += list(mean.cpu().numpy().astype(LATENT_DTYPE))
    return out


def encode_latents(
    source: str | Path,
    out: str | Path,
    vae_checkpoint: str | Path,
    batch_size: int = 8,
    device: str = "cpu",
    progress: bool = True,
    precision: str = "auto",
) -> dict[str, Any]:
    """Encode every ``object_sdf`` / ``hand_sdf`` of dataset ``source`` into latent folder ``out``.

    Parameters
    ----------
    source : path
        A dataset folder (:class:`~physgen_ros.data.storage.ShardedDataset`).
    out : path
        The latent folder; created, or resumed (complete shards are skipped).
    vae_checkpoint : path
        A ``structure_vae`` checkpoint folder. Stored grids finer than its resolution by an
        integer factor are average-pooled first (as in VAE training).
    batch_size : int
        SDFs per encoder call.
    precision : str
        ``auto``, ``fp32`` or ``bf16`` (autocast, as the flow training and inference that use the
        latents; the latents are stored float16 either way).

    Returns
    -------
    dict
        ``{"out", "samples", "encoded_shards", "skipped_shards", "stats"}``.

    Raises
    ------
    ValueError
        ``out`` holds latents of another VAE (stale), or a resumed shard does not match its
        source shard.
    """
    source, out = Path(source), Path(out)
    if batch_size < 1:
        raise ValueError(f"batch_size must be ≥ 1, got {batch_size}")
    shards = _source_shards(source)
    if not shards:
        raise ValueError(f"no complete shards in {source}")
    vae_id = vae_fingerprint(vae_checkpoint)
    header = _header(source, vae_id)
    header_path = out / DATASET_FILE
    if header_path.is_file():
        _check_header(out, read_latents_header(out), vae_id)
    else:
        out.mkdir(parents=True, exist_ok=True)
        header_path.write_text(json.dumps(header, indent=2))
    vae, _ = load_checkpoint(vae_checkpoint, expected_kind="structure_vae", device=device)

    encoded = skipped = samples = 0
    for shard in tqdm(shards, desc=f"encode {source.name}", disable=not progress):
        npz_path, meta_path = shard_paths(source, shard)
        metas = json.loads(meta_path.read_text())["samples"]
        samples += len(metas)
        if shard_is_complete(out, shard):
            done = json.loads(shard_paths(out, shard)[1].read_text())["samples"]
            if [d.get("source") for d in done] != [metadata_digest(m) for m in metas]:
                raise ValueError(
                    f"{out} shard {shard} does not match {source} shard {shard} (regenerated "
                    "dataset?); delete the latent folder and encode again"
                )
            skipped += 1
            continue
        with np.load(npz_path) as npz:
            stored = {logical_name(k): k for k in npz.files}
            latents: list[dict[str, np.ndarray]] = [{} for _ in metas]
            for key, name in LATENT_KEYS.items():
                have = [i for i in range(len(metas)) if f"{i}/{key}" in stored]
                if not have:
                    continue
                grids = [decode_array(stored[f"{i}/{key}"], npz[stored[f"{i}/{key}"]])[1]
                         for i in have]
                where = f"{source} shard {shard} {key}"
                codes = encode_grids(vae, grids, batch_size, where, precision)
                for i, z in zip(have, codes, strict=True):
                    latents[i][name] = z
        if any("object_latent" not in lat for lat in latents):
            raise ValueError(f"{source} shard {shard}: a sample has no object_sdf")
        write_shard(
            out,
            shard,
            ((lat, {"source": metadata_digest(m)}) for lat, m in zip(latents, metas, strict=True)),
        )
        encoded += 1
    stats = latent_stats(out)
    # atomically: a trainer starting while another encoder finishes must not read half a file
    tmp = out / f"{STATS_FILE}.{os.getpid()}.tmp"
    tmp.write_text(json.dumps(stats, indent=2))
    os.replace(tmp, out / STATS_FILE)
    return {
        "out": str(out),
        "samples": samples,
        "encoded_shards": encoded,
        "skipped_shards": skipped,
        "stats": stats,
    }


def latent_stats(root: str | Path) -> dict[str, dict[str, Any]]:
    """Per latent key: count, overall mean/std and per-channel mean/std over a latent folder."""
    acc: dict[str, dict[str, Any]] = {}
    for sidecar in sorted(Path(root).glob("shard_*.json")):
        npz_path = shard_paths(root, int(sidecar.stem.split("_")[1]))[0]
        if not npz_path.is_file():
            continue
        with np.load(npz_path) as npz:
            for key in npz.files:
                name = key.partition("/")[2]
                z = npz[key].astype(np.float64)
                z = z.reshape(z.shape[0], -1)  # (C, r³)
                a = acc.setdefault(name, {"count": 0, "sum": 0.0, "sq": 0.0, "values": 0})
                a["count"] += 1
                a["sum"] = a["sum"] + z.sum(1)
                a["sq"] = a["sq"] + (z**2).sum(1)
                a["values"] = z.shape[1]
    stats = {}
    for name, a in acc.items():
        n = a["count"] * a["values"]  # values per channel
        mean, sq = a["sum"] / n, a["sq"] / n
        overall_mean = float(mean.mean())
        stats[name] = {
            "count": a["count"],
            "mean": overall_mean,
            "std": float(np.sqrt(max(float(sq.mean()) - overall_mean**2, 0.0))),
            "channel_mean": mean.tolist(),
            "channel_std": np.sqrt(np.maximum(sq - mean**2, 0.0)).tolist(),
        }
    return stats


def check_latents(
    latent_root: str | Path, source: ShardedDataset, vae_id: dict[str, Any]
) -> ShardedDataset:
    """Open a latent folder for ``source`` and check it is current; return it.

    Raises ``ValueError`` for latents of another VAE (stale), an incomplete encode, or latents
    whose samples do not match ``source``'s (by metadata digest).
    """
    root = Path(latent_root)
    _check_header(root, read_latents_header(root), vae_id)
    latents = ShardedDataset(root) if any(root.glob("shard_*.json")) else None
    n = 0 if latents is None else len(latents)
    if n != len(source):
        raise ValueError(
            f"{root} holds latents of {n} of the {len(source)} samples of "
            f"{source.root}: the encode is incomplete; run it again to finish"
        )
    for i in range(n):
        if latents.metadata(i).get("source") != metadata_digest(source.metadata(i)):
            raise ValueError(
                f"{root} sample {i} does not encode {source.root} sample {i} "
                "(regenerated dataset?); delete the latent folder and encode again"
            )
    return latents


def encode_all(
    pairs: Sequence[tuple[str | Path, str | Path]],
    vae_checkpoint: str | Path,
    batch_size: int = 8,
    device: str = "cpu",
) -> list[dict[str, Any]]:
    """:func:`encode_latents` for several ``(dataset, latent folder)`` pairs."""
    return [encode_latents(s, o, vae_checkpoint, batch_size, device) for s, o in pairs]
