"""Assemble a Stage A folder (what ``Reconstructor.from_checkpoint`` loads) from trained runs.

Layout::

    OUT/stage_a.json   {"version": ..., "hand": ..., "sampler": SamplerConfig fields, "k": ...,
                        "seed": ..., "trained": {"vae": run summary, "flow": run summary}}
    OUT/vae/           the Structure-VAE checkpoint (config.json + model.safetensors)
    OUT/flow/          the flow transformer checkpoint
    OUT/guidance_decoder/  optional: a decoder distilled from the VAE's for the guidance's
                       gradients (``physgen train distill``; used when guidance.decoder is
                       "distilled")

``physgen train ship --vae runs/vae_small/model --flow runs/flow_finetune_small/model
--out physgen_ros/weights/stage_a --version 1.1.0`` makes the shipped default. The version
(``MAJOR.MINOR.PATCH``; CHANGELOG.md has one entry per version) travels with every result the
folder makes (``Reconstruction.model_version``: pose.json, the node's reply): so that a result
says which model made it, shipping other weights under the version already in ``out`` is
refused. Both checkpoints are loaded
through the one loader before anything is written (a corrupt or mismatched pair is refused),
and the flow model must have been trained on this VAE's latents (its run records the VAE's
weights sha256 in its experiment record).
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path
from typing import Any

from physgen_ros.models.checkpoint import load_checkpoint
from physgen_ros.train.latents import same_encoder, vae_fingerprint

STAGE_A_FILE = "stage_a.json"
VERSION_PATTERN = re.compile(r"\d+\.\d+\.\d+([-+][0-9A-Za-z.-]+)?")  # semantic versioning


def _weights_sha(checkpoint: Path) -> str | None:
    config = checkpoint / "config.json"
    if not config.is_file():
        return None
    return json.loads(config.read_text()).get("weights", {}).get("sha256")


def _check_version(version: str, flow_dir: Path, out: Path) -> None:
    """A well-formed version, and not the one ``out`` already ships with other weights."""
    if not VERSION_PATTERN.fullmatch(version):
        raise ValueError(f"version must look like MAJOR.MINOR.PATCH (e.g. 1.1.0), got {version!r}")
    old = out / STAGE_A_FILE
    if old.is_file() and json.loads(old.read_text()).get("version") == version:
        if _weights_sha(out / "flow") != _weights_sha(flow_dir):
            raise ValueError(f"{out} already ships version {version} with other flow weights: "
                             "give the new model a new version (and a CHANGELOG.md entry)")


def _run_summary(model_dir: Path) -> dict[str, Any]:
    """The last train/val records of the run a checkpoint folder was exported from."""
    run = model_dir.parent
    out: dict[str, Any] = {"run": str(run)}
    log = run / "log.jsonl"
    if log.is_file():
        rows = [json.loads(line) for line in log.read_text().splitlines() if line.strip()]
        for split in ("train", "val"):
            last = [r for r in rows if r.get("split") == split]
            if last:
                out[f"last_{split}"] = last[-1]
    return out


def assemble_stage_a(
    vae_dir: str | Path,
    flow_dir: str | Path,
    out: str | Path,
    hand: str = "icub_left_hand_mk3",
    inference: dict[str, Any] | None = None,
    guidance_decoder: str | Path | None = None,
    *,
    version: str,
) -> dict[str, Any]:
    """Copy the two checkpoints into ``out`` and write ``stage_a.json``; return its content.

    ``version``: the model's version (``MAJOR.MINOR.PATCH``), recorded in ``stage_a.json``.

    ``inference`` holds the defaults the Reconstructor takes from the folder (``sampler``: a
    mapping of SamplerConfig fields, ``k``, ``seed``), the settings the model was tuned with.
    ``guidance_decoder``: a distilled guidance decoder (``physgen train distill``) to ship
    beside them; it must have been distilled from this VAE.
    """
    vae_dir, flow_dir, out = Path(vae_dir), Path(flow_dir), Path(out)
    _check_version(version, flow_dir, out)
    vae, _ = load_checkpoint(vae_dir, expected_kind="structure_vae")
    flow, _ = load_checkpoint(flow_dir, expected_kind="flow_transformer")
    if flow.cfg.latent_resolution != vae.cfg.resolution // 4:
        raise ValueError(f"{flow_dir} does not fit {vae_dir} (latent resolutions)")
    vae_id = vae_fingerprint(vae_dir)  # weights sha256 recorded by save_checkpoint
    exp_path = flow_dir.parent / "experiment.json"
    if exp_path.is_file():
        trained_on = json.loads(exp_path.read_text()).get("vae")
        # The flow model lives in the encoder's latent space: a VAE whose decoder alone was
        # trained further (train_parts=decoder) fits it; any other encoder does not.
        if trained_on is not None and not same_encoder(vae_fingerprint(trained_on), vae_id):
            raise ValueError(
                f"{flow_dir} was trained on the latents of {trained_on}, whose encoder "
                f"differs from {vae_dir}'s"
            )
    wants_guide = ((inference or {}).get("sampler") or {}).get("guidance", {}).get("decoder")
    if wants_guide == "distilled" and guidance_decoder is None:
        # refused here rather than by every later load of the folder
        raise ValueError("the inference defaults say guidance.decoder: distilled, so the folder "
                         "needs its guidance decoder: pass --guidance-decoder (e.g. "
                         "physgen_ros/weights/stage_a/guidance_decoder)")
    if guidance_decoder is not None:
        guidance_decoder = Path(guidance_decoder)
        guide, info = load_checkpoint(guidance_decoder, expected_kind="sdf_decoder")
        teacher = (info.get("train_config") or {}).get("teacher_sha256")
        if teacher != vae_id["sha256"]:
            raise ValueError(f"{guidance_decoder} was distilled from the VAE with weights sha256 "
                             f"{teacher}, not from {vae_dir} ({vae_id['sha256']})")
        if guide.cfg.latent_channels != vae.cfg.latent_channels:
            raise ValueError(f"{guidance_decoder} does not fit {vae_dir} (latent channels)")
    # Assembled beside `out` and swapped in at the end: the inputs may live inside `out` (the
    # documented re-ship into physgen_ros/weights/stage_a reads that folder's own VAE).
    staging = out.parent / f".{out.name}.shipping"
    if staging.exists():
        shutil.rmtree(staging)
    staging.mkdir(parents=True)
    shutil.copytree(vae_dir, staging / "vae")
    shutil.copytree(flow_dir, staging / "flow")
    if guidance_decoder is not None:
        shutil.copytree(guidance_decoder, staging / "guidance_decoder")
    meta = {
        "version": version,
        "hand": hand,
        **(inference or {}),
        "trained": {"vae": _run_summary(vae_dir), "flow": _run_summary(flow_dir)},
        "vae_sha256": vae_id["sha256"],
        "vae_encoder_sha256": vae_id["encoder_sha256"],
    }
    (staging / STAGE_A_FILE).write_text(json.dumps(meta, indent=2))
    if out.exists():
        shutil.rmtree(out)
    staging.rename(out)
    return meta
