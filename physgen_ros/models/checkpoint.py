"""The one checkpoint format and its loader: a folder with ``config.json`` + ``model.safetensors``.

``config.json`` holds everything needed to rebuild the model before its weights are read::

    {
      "format_version": 1,
      "kind": "structure_vae",                  # a key of MODEL_KINDS
      "model_config": {...},                    # the model's config dataclass, as a dict
      "train_config": {...} | null,             # the experiment config that trained it
      "extra": {...},                           # step, validation figures, anything JSON
      "weights": {"file": "model.safetensors", "sha256": "...", "tensors": N, "parameters": P}
    }

Both files are written to temporary names and renamed, weights first and ``config.json``
last: ``config.json`` is the commit mark, and its sha256 of the weights catches a weights
file from another (or an interrupted) save.

Adding a model kind (e.g. the flow transformer) is one line in :data:`MODEL_KINDS`:
``"flow_transformer": (FlowConfig, FlowTransformer)``. The contract: the config class is a
frozen dataclass whose fields :func:`physgen_ros.models.config_io.from_dict` understands (ints,
floats, bools, strings, tuples, ``X | None``, nested dataclasses); the model is built as
``ModelClass(cfg)`` and keeps it as ``model.cfg``; its state dict holds no tensors that share
storage under two names (tie weights in ``__init__`` instead, or they are saved twice).
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file
from torch import nn

from physgen_ros.models.config_io import from_dict, to_dict
from physgen_ros.models.flow import FlowTransformer
from physgen_ros.models.flow_config import FlowConfig
from physgen_ros.models.vae import Decoder, StructureVAE, VAEConfig

FORMAT_VERSION = 1
CONFIG_FILE = "config.json"
WEIGHTS_FILE = "model.safetensors"

#: kind → (config dataclass, model class). The only name → class table in the package.
MODEL_KINDS: dict[str, tuple[type, type[nn.Module]]] = {
    "structure_vae": (VAEConfig, StructureVAE),
    "flow_transformer": (FlowConfig, FlowTransformer),
    "sdf_decoder": (VAEConfig, Decoder),  # a distilled guidance decoder (train/distill.py)
}


def model_kind(model: nn.Module) -> str:
    """The :data:`MODEL_KINDS` key of ``model`` (a DDP wrapper is looked through)."""
    if isinstance(model, nn.parallel.DistributedDataParallel):
        model = model.module
    for kind, (_, model_cls) in MODEL_KINDS.items():
        if type(model) is model_cls:
            return kind
    known = ", ".join(f"{k} ({m.__name__})" for k, (_, m) in MODEL_KINDS.items())
    raise ValueError(f"no checkpoint kind for {type(model).__name__}; known: {known}")


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def save_checkpoint(
    folder: str | Path,
    model: nn.Module,
    config: dict | None = None,
    extra: dict | None = None,
) -> Path:
    """Write ``model`` as a checkpoint folder; return the folder.

    Parameters
    ----------
    folder : path
        Created if missing; existing checkpoint files in it are replaced atomically.
    model : nn.Module
        An instance of a :data:`MODEL_KINDS` class (or a DDP wrapper of one). Its kind and
        ``model.cfg`` go to ``config.json``; its state dict (moved to CPU) to
        ``model.safetensors``.
    config : dict, optional
        The experiment (training) config, recorded as ``train_config``. JSON-serialisable.
    extra : dict, optional
        Training metadata (step, losses, evaluation figures). JSON-serialisable.
    """
    if isinstance(model, nn.parallel.DistributedDataParallel):
        model = model.module
    kind = model_kind(model)
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    # Clone: safetensors refuses tensors that share storage, and CPU copies free the device.
    state = {k: v.detach().to("cpu").clone().contiguous() for k, v in model.state_dict().items()}
    info: dict[str, Any] = {
        "format_version": FORMAT_VERSION,
        "kind": kind,
        "model_config": to_dict(model.cfg),
        "train_config": config,
        "extra": dict(extra or {}),
    }
    try:
        json.dumps(info)  # fail before writing anything, not halfway
    except TypeError as exc:
        raise ValueError(f"checkpoint config/extra must be JSON-serialisable: {exc}") from exc

    weights, meta = folder / WEIGHTS_FILE, folder / CONFIG_FILE
    tmp_weights = weights.with_name(WEIGHTS_FILE + ".tmp")
    tmp_meta = meta.with_name(CONFIG_FILE + ".tmp")
    save_file(
        state, str(tmp_weights), metadata={"kind": kind, "format_version": str(FORMAT_VERSION)}
    )
    info["weights"] = {
        "file": WEIGHTS_FILE,
        "sha256": _sha256(tmp_weights),
        "tensors": len(state),
        "parameters": int(sum(p.numel() for p in model.parameters())),
    }
    tmp_meta.write_text(json.dumps(info, indent=2))
    os.replace(tmp_weights, weights)
    os.replace(tmp_meta, meta)
    return folder


def read_checkpoint_config(folder: str | Path) -> dict:
    """Parse and check ``config.json`` of a checkpoint folder without reading the weights."""
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"checkpoint folder not found: {folder}")
    meta = folder / CONFIG_FILE
    if not meta.is_file():
        raise FileNotFoundError(f"checkpoint {folder} has no {CONFIG_FILE}")
    try:
        info = json.loads(meta.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{meta}: not valid JSON ({exc})") from exc
    if not isinstance(info, dict):
        raise ValueError(f"{meta}: top level must be an object")
    version = info.get("format_version")
    if not isinstance(version, int) or not 1 <= version <= FORMAT_VERSION:
        raise ValueError(
            f"{meta}: format_version {version!r} is not supported "
            f"(this code reads 1..{FORMAT_VERSION})"
        )
    kind = info.get("kind")
    if kind not in MODEL_KINDS:
        raise ValueError(f"{meta}: unknown model kind {kind!r}; known: {', '.join(MODEL_KINDS)}")
    if not isinstance(info.get("model_config"), dict):
        raise ValueError(f"{meta}: model_config must be an object")
    return info


def load_checkpoint(
    folder: str | Path, expected_kind: str | None = None, device: str | torch.device = "cpu"
) -> tuple[nn.Module, dict]:
    """Rebuild the model of a checkpoint folder and load its weights strictly.

    Returns ``(model, info)``: the model in eval mode on ``device``, and the parsed
    ``config.json`` (``info["model_config"]``, ``info["train_config"]``, ``info["extra"]``).

    Raises
    ------
    FileNotFoundError
        The folder, ``config.json`` or ``model.safetensors`` is missing.
    ValueError
        Bad JSON, unsupported format version, unknown or unexpected kind, invalid model
        config, unreadable (e.g. truncated) weights, missing/unexpected tensors, wrong shapes,
        or weights that do not match the sha256 recorded in ``config.json``.
    """
    folder = Path(folder)
    info = read_checkpoint_config(folder)
    kind = info["kind"]
    if expected_kind is not None and kind != expected_kind:
        raise ValueError(f"checkpoint {folder} holds a {kind!r} model, expected {expected_kind!r}")
    config_cls, model_cls = MODEL_KINDS[kind]
    try:
        cfg = from_dict(config_cls, info["model_config"], "model_config")
        model = model_cls(cfg)
    except (TypeError, ValueError) as exc:
        raise ValueError(
            f"{folder / CONFIG_FILE}: invalid model_config for {kind!r}: {exc}"
        ) from exc

    weights = folder / WEIGHTS_FILE
    if not weights.is_file():
        raise FileNotFoundError(f"checkpoint {folder} has no {WEIGHTS_FILE}")
    try:
        state = load_file(str(weights))
    except (SafetensorError, OSError) as exc:
        raise ValueError(f"{weights}: unreadable (truncated or corrupt?): {exc}") from exc

    expected = model.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    if missing or unexpected:
        raise ValueError(
            f"{weights} does not fit the {kind!r} model of config.json: "
            f"missing tensors {missing[:5]}{' …' if len(missing) > 5 else ''}, "
            f"unexpected tensors {unexpected[:5]}{' …' if len(unexpected) > 5 else ''}"
        )
    for name, tensor in expected.items():
        if tuple(state[name].shape) != tuple(tensor.shape):
            raise ValueError(
                f"{weights}: tensor {name!r} has shape {tuple(state[name].shape)}, but the "
                f"model of config.json expects {tuple(tensor.shape)}"
            )
    sha = info.get("weights", {}).get("sha256")
    if sha is not None and _sha256(weights) != sha:
        raise ValueError(
            f"{weights} does not match the sha256 in config.json: corrupt, or left from "
            "another (interrupted) save"
        )
    model.load_state_dict(state, strict=True)
    return model.to(device).eval(), info
