"""Reflow pairs: the shipped sampler's own (noise, sample) pairs, for a few-step student (issue 15).

Why (beyond the paper). A guided reconstruction costs ~277 GFLOP with the shipped settings;
the transformer is 153 of them (25 Euler steps, CFG doubling 19 of the calls), and every
shorter schedule of the same model lost the contacts (issue 15's cost study). Rectified
flow's *reflow* (Liu et al. 2023, "Flow straight and fast") retrains the velocity field on
straight lines between the noise ε and the sample the current sampler makes from it: the
student's paths are then nearly straight, so a few Euler steps follow them, and since the
teacher's samples were made *with* classifier-free guidance, the student needs no
unconditional call either (CFG-free: one transformer call a step). The physics guidance is
unchanged: it still steers the student's one-step estimates x̂0 at inference.

The teacher is exactly the deployed sampler without physics guidance
(``inference.sampler.sample`` with guidance off: the same time grid, CFG interval, noise
draws and precision; ``test_reflow.py`` checks the equality). Physics guidance is left out
of the pairs on purpose: the student learns the prior, and the guidance still acts on it at
inference (as on the teacher).

Layout of a pairs folder, beside a dataset (one per ``data.train`` folder)::

    PAIRS/dataset.json      kind "reflow_pairs", the teacher (path, weights sha256), its
                            sampler settings, the VAE fingerprint, the source folder
    PAIRS/shard_00007.npz   for some views of source shard 7 (``views_per_shard``, spread
                            evenly): "index" (n,) the views' rows in the shard, "seed" (n,)
                            the noise seeds, "latent" (n, C, r, r, r) float16 the teacher's
                            samples
    PAIRS/shard_00007.json  {"samples": [{"index", "source": metadata digest, "frames": the
                            other views of its grasp its condition fused}]} (written last: a
                            shard with its .json is complete)

The seed of a view is derived from its metadata digest, so it does not depend on which
other views exist, and the noise is drawn as the sampler draws it. With ``data.max_views`` > 1
the same seed draws the other views of its grasp that the pair's condition fuses; they are
recorded, and the student's example fuses exactly those (``train/flow_data.py``).
Resumable: complete shards are skipped. Stale pairs are refused (another teacher, VAE or
regenerated dataset).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from physgen_ros.data.storage import DATASET_FILE, ShardedDataset
from physgen_ros.inference.sampler_config import SamplerConfig, time_grid
from physgen_ros.models.checkpoint import load_checkpoint, read_checkpoint_config
from physgen_ros.models.flow import FlowTransformer, guided_velocity
from physgen_ros.models.flow_condition import FlowCondition, null_condition
from physgen_ros.models.precision import autocast, resolve_precision
from physgen_ros.train.flow import load_vae
from physgen_ros.train.flow_data import FlowExamples
from physgen_ros.train.latents import metadata_digest
from physgen_ros.train.reflow_pairs import (
    PAIRS_KIND,
    PAIRS_VERSION,
    check_header,
    pair_noise,
    pair_seed,
)


def teacher_latents(
    flow: FlowTransformer, cond: FlowCondition, noise: torch.Tensor, cfg: SamplerConfig
) -> torch.Tensor:
    """The sampler's latents without physics guidance, for a batch of B conditions at once.

    ``cond`` batch B (live rows only), ``noise`` (B, C, r, r, r): the same Euler steps, time
    grid, CFG weight and interval as :func:`~physgen_ros.inference.sampler.sample` with
    guidance off (which takes one condition at a time), so a pair is what the deployed
    teacher makes from that noise.
    """
    if cfg.solver != "euler":
        raise ValueError(f"the reflow teacher runs the Euler sampler, got solver {cfg.solver!r}")
    if noise.shape[0] != cond.batch:
        raise ValueError(f"{noise.shape[0]} noises for {cond.batch} conditions")
    amp = resolve_precision(cfg.precision, noise.device)
    x = noise.clone()
    ts = time_grid(cfg.steps, cfg.time_shift)
    lo, hi = cfg.cfg_interval
    with torch.no_grad():
        with autocast(amp, x.device):
            cond = flow.with_kv_cache(cond)
        uncond = null_condition(cond, keep_hand=False)
        for step in range(cfg.steps):
            t, t_next = float(ts[step]), float(ts[step + 1])
            w = cfg.cfg_strength if lo <= t <= hi else 0.0
            with autocast(amp, x.device):
                v = guided_velocity(flow, x, t, cond, uncond, w)
            x = x - (t - t_next) * v.float()
    return x


def teacher_fingerprint(flow_checkpoint: str | Path, cfg: SamplerConfig) -> dict[str, Any]:
    """What the pairs depend on: the teacher's weights and the sampler settings that matter."""
    info = read_checkpoint_config(flow_checkpoint)
    if info["kind"] != "flow_transformer":
        raise ValueError(f"{flow_checkpoint} holds a {info['kind']!r} model, not a flow model")
    sampler = {k: cfg.to_dict()[k] for k in ("steps", "time_shift", "cfg_strength",
                                             "cfg_interval", "precision", "solver")}
    return json.loads(json.dumps({  # as the header stores it (tuples become lists)
        "checkpoint": str(Path(flow_checkpoint).resolve()),
        "sha256": info.get("weights", {}).get("sha256"),
        "sampler": sampler,
    }))


def evenly_spread(n: int, k: int) -> list[int]:
    """``min(k, n)`` distinct rows of ``range(n)``, spread evenly (first and last included)."""
    if k <= 0 or n <= 0:
        return []
    if k >= n:
        return list(range(n))
    return sorted({round(float(i)) for i in np.linspace(0, n - 1, k)})


def make_pairs(
    examples: Any,
    out: str | Path,
    flow: FlowTransformer,
    teacher: dict[str, Any],
    vae_id: dict[str, Any],
    cfg: SamplerConfig,
    views_per_shard: int = 8,
    batch_size: int = 4,
    progress: bool = True,
    part: tuple[int, int] = (0, 1),
) -> dict[str, Any]:
    """Write the pairs of ``examples`` (a one-folder :class:`~physgen_ros.train.flow_data.
    FlowExamples` giving the teacher's conditions) into ``out``; resumes.

    ``teacher``: :func:`teacher_fingerprint` of ``flow``'s checkpoint; ``vae_id``: the VAE the
    latents belong to. ``part`` = (i, n): only the source shards whose number is i mod n, so n
    processes (one a core) share a folder without making a shard twice (the pairs were the
    longest wait of issue 15: two parts made 1240 in 40 min). Returns ``{"out", "pairs",
    "made_shards", "skipped_shards"}`` of this part.
    """
    i_part, n_part = part
    if not (n_part >= 1 and 0 <= i_part < n_part):
        raise ValueError(f"part must be i/n with 0 <= i < n, got {i_part}/{n_part}")
    out = Path(out)
    ds: ShardedDataset = examples.sets[0]
    header = {"kind": PAIRS_KIND, "format_version": PAIRS_VERSION,
              "source": str(ds.root.resolve()), "teacher": teacher, "vae": vae_id}
    header_path = out / DATASET_FILE
    if header_path.is_file():
        check_header(out, json.loads(header_path.read_text()), vae_id, teacher)
    else:
        out.mkdir(parents=True, exist_ok=True)
        header_path.write_text(json.dumps(header, indent=2))
    by_shard: dict[int, list[int]] = {}
    for j in range(len(ds)):
        shard = ds.locate(j)[0]
        if shard % n_part == i_part:
            by_shard.setdefault(shard, []).append(j)
    flow = flow.eval()
    made = skipped = pairs = 0
    for shard, rows in tqdm(sorted(by_shard.items()), desc=f"reflow {ds.root.name}",
                            disable=not progress):
        npz_path, meta_path = out / f"shard_{shard:05d}.npz", out / f"shard_{shard:05d}.json"
        chosen = evenly_spread(len(rows), views_per_shard)
        digests = [metadata_digest(ds.metadata(rows[i])) for i in chosen]
        if meta_path.is_file():
            done = json.loads(meta_path.read_text())["samples"]
            if [d["source"] for d in done] != digests:
                raise ValueError(f"{out} shard {shard} does not match {ds.root} shard {shard} "
                                 "(regenerated dataset or other views_per_shard?); delete it")
            skipped += 1
            pairs += len(done)
            continue
        seeds = [pair_seed(d) for d in digests]
        # the views each pair's condition fuses (examples.max_views > 1), drawn from its seed:
        # recorded, so the student's example fuses the same ones (flow_data)
        frames = [examples.draw_frames(0, rows[i], torch.Generator().manual_seed(s))
                  for i, s in zip(chosen, seeds, strict=True)]
        latents = []
        for b in range(0, len(chosen), batch_size):
            items = [examples.example(0, rows[i], f)
                     for i, f in zip(chosen[b:b + batch_size], frames[b:b + batch_size],
                                     strict=True)]
            batch = {k: torch.stack([it[k] for it in items]) for k in items[0]}
            with torch.no_grad(), autocast(resolve_precision(cfg.precision)):
                cond = flow.encode(batch["image"], batch.get("object_mask"),
                                   batch.get("hand_mask"), batch.get("hand_latent"),
                                   batch.get("touch"), batch.get("lifted"))
            shape = batch["x0"].shape[1:]
            noise = torch.stack([pair_noise(s, shape) for s in seeds[b:b + batch_size]])
            latents.append(teacher_latents(flow, cond, noise, cfg).numpy().astype(np.float16))
        tmp = npz_path.with_suffix(f".{os.getpid()}.tmp.npz")
        np.savez(tmp, index=np.asarray(chosen, np.int64), seed=np.asarray(seeds, np.int64),
                 latent=np.concatenate(latents))
        os.replace(tmp, npz_path)
        tmp_meta = meta_path.with_suffix(f".{os.getpid()}.tmp")
        tmp_meta.write_text(json.dumps({"samples": [
            {"index": i, "source": d, "frames": f}
            for i, d, f in zip(chosen, digests, frames, strict=True)]}))
        os.replace(tmp_meta, meta_path)  # last: the shard is complete
        made += 1
        pairs += len(chosen)
    return {"out": str(out), "pairs": pairs, "made_shards": made, "skipped_shards": skipped}


def pairs_main(
    cfg: Any, teacher_flow: str | Path, sampler: SamplerConfig, views_per_shard: int,
    batch_size: int = 4,
    part: tuple[int, int] = (0, 1),
) -> list[dict[str, Any]]:
    """``physgen train reflow-pairs``: the pairs of every ``data.train`` folder of flow config
    ``cfg`` into its ``data.train_pairs`` folder, made by ``teacher_flow`` with ``sampler``."""
    if len(cfg.data.train_pairs) != len(cfg.data.train):
        raise ValueError("data.train_pairs must name one pairs folder per data.train folder")
    vae, vae_id = load_vae(cfg.vae)
    flow, _ = load_checkpoint(teacher_flow, expected_kind="flow_transformer")
    flow.requires_grad_(False)
    teacher = teacher_fingerprint(teacher_flow, sampler)
    results = []
    for folder, latents, out in zip(cfg.data.train, cfg.data.train_latents, cfg.data.train_pairs,
                                    strict=True):
        examples = FlowExamples([folder], [latents], vae_id, "finetune", vae.cfg.resolution,
                                flow.cfg.image.canvas, hand_sdf=False, masks=True,
                                lifted=flow.cfg.lifted,
                                lifted_depth_prior=flow.cfg.lifted_depth_prior,
                                max_views=cfg.data.max_views,
                                touch=flow.cfg.hand.reads_touch)
        results.append(make_pairs(examples, out, flow, teacher, vae_id, sampler,
                                  views_per_shard, batch_size, part=part))
    return results
