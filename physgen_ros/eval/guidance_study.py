"""Physics guidance before/after on held-out samples, and a small sweep to tune it.

For each sample and each sampler setting (``off``: guidance disabled; the checkpoint's own
defaults; any extra ``name=key:value,...`` settings), the same seed is reconstructed and the
physical residuals recorded: final energies (E, L_NI, L_C on the decoded grid),
interpenetration volume [cm³] against the exact posed hand SDF, mean contact residual [mm],
Chamfer distance to the ground truth (normalised, as ``eval/metrics``), and the sampling time.

    python -m physgen_ros.eval.guidance_study --samples datasets/grasp_test:97,314,146 \\
        [--checkpoint STAGE_A] [--seed 42] [--set eta3=eta:0.03 --set late=start_step:15]

prints one JSON document: per setting, the per-sample rows and their means.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from physgen_ros.data.catalog import rebuild_object
from physgen_ros.data.samples import sample_observation
from physgen_ros.data.storage import ShardedDataset
from physgen_ros.eval.metrics import chamfer_distance
from physgen_ros.inference.pipeline import Reconstructor
from physgen_ros.inference.sampler_config import SamplerConfig


def parse_setting(spec: str, base: SamplerConfig) -> tuple[str, SamplerConfig]:
    """``name=key:value,key:value`` → (name, base with guidance fields replaced).

    Keys are GuidanceConfig fields, or the sampler's ``steps``, ``solver`` (``euler`` or
    ``heun``), ``cfg_strength`` and ``time_shift``; ``refine:1`` turns hand refinement on;
    ``decoder`` takes ``full|distilled``.
    """
    name, _, body = spec.partition("=")
    if not name or not body:
        raise ValueError(f"setting must be name=key:value[,key:value...], got {spec!r}")
    guidance, sampler = {}, {}
    for item in body.split(","):
        key, _, value = item.partition(":")
        if key == "steps":
            sampler["steps"] = int(value)
        elif key == "solver":
            sampler["solver"] = value
        elif key in ("cfg_strength", "time_shift"):  # the sampler's, not the guidance's
            sampler[key] = float(value)
        elif key == "decoder":
            guidance["decoder"] = value
        elif key == "refine":
            sampler["refine"] = replace(base.refine, enabled=bool(int(value)))
        elif key in ("start_step", "interval", "final_contact_steps"):
            guidance[key] = int(value)
        elif key in ("enabled", "normalize", "project_contact"):
            guidance[key] = bool(int(value))
        else:
            guidance[key] = float(value)
    return name, replace(base, guidance=replace(base.guidance, **guidance), **sampler)


def _rows(
    rec: Reconstructor, samples: list[tuple[dict, dict]], cfg: SamplerConfig, seed: int
) -> list[dict[str, Any]]:
    rows = []
    for arrays, meta in samples:
        obs = sample_observation(arrays, meta)
        t0 = time.perf_counter()
        try:
            r = rec.reconstruct(obs, seed=seed, sampler=cfg)
        except ValueError as exc:  # e.g. no surface: an invalid prediction, kept as such
            rows.append({"object": str(meta["object"]), "error": str(exc)})
            continue
        seconds = time.perf_counter() - t0
        row: dict[str, Any] = {
            "object": meta["object"]["instance_id"]
            if isinstance(meta["object"], dict)
            else str(meta["object"]),
            "occlusion": round(float(meta["occlusion_ratio"]), 3),
            "energy": r.energies[r.best],
            "interpenetration_cm3": r.interpenetration_cm3,
            "contact_residual_mm": r.contact_residual_mm,
            "seconds": round(seconds, 2),
            "sample_ms": r.timings_ms.get("sample_ms"),
        }
        if r.hand_refinement is not None:
            row["refine_mm"] = r.hand_refinement["translation_mm"]
        obj = rebuild_object(meta["object"])
        gt = obj.mesh.copy().apply_transform(np.asarray(meta["camera_T_object"]))
        row["cd"] = chamfer_distance(r.vertices, r.faces, gt.vertices, gt.faces)
        rows.append(row)
    return rows


def _mean(rows: list[dict], key: str) -> float | None:
    vals = [float(r[key]) for r in rows if r.get(key) is not None]
    return float(np.mean(vals)) if vals else None


def run_study(
    rec: Reconstructor,
    samples: list[tuple[dict, dict]],
    settings: dict[str, SamplerConfig],
    seed: int = 42,
) -> dict[str, Any]:
    """Per setting: rows and means over the samples."""
    out: dict[str, Any] = {}
    for name, cfg in settings.items():
        rows = _rows(rec, samples, cfg, seed)
        keys = ("energy", "interpenetration_cm3", "contact_residual_mm", "cd", "seconds")
        out[name] = {
            "sampler": cfg.to_dict(),
            "rows": rows,
            "valid": sum("error" not in r for r in rows),
            "mean": {k: _mean(rows, k) for k in keys},
        }
    return out


def load_samples(spec: str) -> list[tuple[dict, dict]]:
    """``DIR:i,j,k`` → those samples of a grasp dataset."""
    folder, _, idx = spec.partition(":")
    ds = ShardedDataset(folder)
    return [ds[int(i)] for i in (idx.split(",") if idx else ["0"])]


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--samples", required=True, help="DIR:i,j,k of a grasp dataset")
    p.add_argument("--checkpoint", default=None, help="Stage A folder (default: shipped)")
    p.add_argument("--seed", type=int, default=42)
    p.add_argument("--set", action="append", default=[], metavar="NAME=KEY:VALUE,...")
    args = p.parse_args(argv)
    from physgen_ros.resources import default_checkpoint

    rec = Reconstructor.from_checkpoint(args.checkpoint or default_checkpoint())
    base = rec.cfg.sampler
    settings = {
        "off": replace(base, guidance=replace(base.guidance, enabled=False)),
        "default": base,
    }
    settings.update(parse_setting(s, base) for s in args.set)
    result = run_study(rec, load_samples(args.samples), settings, args.seed)
    json.dump(result, sys.stdout, indent=1)
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
