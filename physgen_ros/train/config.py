"""Experiment configs: the shared sections, and reading a config file with dotted overrides.

One experiment config (e.g. :class:`physgen_ros.train.vae.VAETrainConfig`) nests the
sections below plus the model's own sections. A file gives any subset of the keys; the rest
keep their defaults. Command-line overrides are dotted ``section.key=value`` strings whose
values are parsed as YAML (``optim.lr=3e-4``, ``model.channels=[4,8,8]``, ``data.val=null``),
applied to the file's mapping, then type-checked with everything else by
:func:`physgen_ros.models.config_io.from_dict` (its type rules: that module's docstring).
"""

from __future__ import annotations

import dataclasses
import json
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import yaml

from physgen_ros.models.config_io import from_dict, join_key, unknown_key_message

T = TypeVar("T")


# ---------------------------------------------------------------------------- sections


@dataclass(frozen=True)
class DataConfig:
    """Where the examples come from and how they are batched.

    ``train`` and ``val`` are dataset folders (``physgen data`` output); several train folders
    are concatenated. ``batch_size`` is per process (the global batch is × world size).
    ``val_examples`` caps the held-out examples scored per validation (the first ones, so every
    validation scores the same set).
    """

    train: tuple[str, ...] = ()
    val: tuple[str, ...] = ()
    batch_size: int = 4
    workers: int = 0
    val_examples: int = 64

    def __post_init__(self) -> None:
        _check(self.batch_size >= 1, f"data.batch_size must be ≥ 1, got {self.batch_size}")
        _check(self.workers >= 0, f"data.workers must be ≥ 0, got {self.workers}")
        _check(self.val_examples >= 1, f"data.val_examples must be ≥ 1, got {self.val_examples}")


@dataclass(frozen=True)
class OptimConfig:
    """AdamW, gradient clipping and the EMA of the weights.

    TRELLIS trains with lr 1e-4 and EMA 0.9999 over hundreds of thousands of GPU steps. A CPU
    run is ~10⁴ steps, where 0.9999 (a window of ~10⁴ steps) would still be dominated by the
    early weights at the end; 0.999 (a window of ~10³ steps) averages the last few percent
    of the run. The EMA decay is also ramped as min(decay, (1 + t) / (10 + t)) so it tracks
    the weights early on.
    """

    lr: float = 1e-4
    betas: tuple[float, float] = (0.9, 0.999)
    weight_decay: float = 0.0
    grad_clip: float = 1.0
    ema_decay: float = 0.999
    # Parameters whose names start with one of these prefixes learn at lr × lr_scale: a part
    # added to a trained model, zero-initialised (e.g. the lifted stream on the shipped flow
    # model, "lifted_encoder."), would otherwise barely leave zero at a finetuning lr.
    lr_scale_prefixes: tuple[str, ...] = ()
    lr_scale: float = 1.0

    def __post_init__(self) -> None:
        _check(self.lr > 0.0, f"optim.lr must be > 0, got {self.lr}")
        _check(self.lr_scale > 0.0, f"optim.lr_scale must be > 0, got {self.lr_scale}")
        _check(
            len(self.betas) == 2 and all(0.0 <= b < 1.0 for b in self.betas),
            f"optim.betas must be two values in [0, 1), got {self.betas}",
        )
        _check(self.weight_decay >= 0.0, f"optim.weight_decay must be ≥ 0, got {self.weight_decay}")
        _check(self.grad_clip >= 0.0, f"optim.grad_clip must be ≥ 0 (0: off), got {self.grad_clip}")
        _check(
            0.0 <= self.ema_decay < 1.0, f"optim.ema_decay must be in [0, 1), got {self.ema_decay}"
        )


LR_DECAYS = ("constant", "cosine")


@dataclass(frozen=True)
class ScheduleConfig:
    """Step counts. ``*_every = 0`` switches that event off (saving still happens at the end).

    The learning rate rises linearly over ``warmup`` steps, then stays (``constant``) or
    follows a half cosine to ``min_lr_ratio``·lr at ``steps`` (``cosine``; resuming with a
    different ``steps`` then changes the remaining schedule).
    """

    steps: int = 1000
    warmup: int = 100
    decay: str = "constant"
    min_lr_ratio: float = 0.1
    log_every: int = 10
    save_every: int = 500
    val_every: int = 500

    def __post_init__(self) -> None:
        _check(self.steps >= 1, f"schedule.steps must be ≥ 1, got {self.steps}")
        for name in ("warmup", "log_every", "save_every", "val_every"):
            value = getattr(self, name)
            _check(value >= 0, f"schedule.{name} must be ≥ 0, got {value}")
        _check(
            self.decay in LR_DECAYS,
            f"schedule.decay must be one of {LR_DECAYS}, got {self.decay!r}",
        )
        _check(
            0.0 <= self.min_lr_ratio <= 1.0,
            f"schedule.min_lr_ratio must be in [0, 1], got {self.min_lr_ratio}",
        )


DEVICES = ("auto", "cpu", "cuda")


def resolve_device(device: str) -> str:
    """``auto`` → ``cuda`` where a GPU is available, else ``cpu``; others as given."""
    check_device(device)
    if device != "auto":
        return device
    import torch

    return "cuda" if torch.cuda.is_available() else "cpu"


def check_device(device: str) -> None:
    """Raise ``ValueError`` unless ``device`` is one the trainer knows."""
    _check(device in DEVICES, f"device must be one of {DEVICES}, got {device!r}")


def _check(ok: bool, message: str) -> None:
    if not ok:
        raise ValueError(message)


# ---------------------------------------------------------------------------- loading


def parse_overrides(overrides: Sequence[str]) -> list[tuple[list[str], Any]]:
    """``["optim.lr=3e-4", ...]`` → ``[(["optim", "lr"], "3e-4"), ...]`` (values YAML-parsed)."""
    parsed = []
    for item in overrides:
        key, sep, text = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"override {item!r} must look like section.key=value")
        try:
            value = yaml.safe_load(text) if text.strip() else ""
        except yaml.YAMLError as exc:
            raise ValueError(f"override {item!r}: value is not valid YAML ({exc})") from exc
        parsed.append(([p.strip() for p in key.strip().split(".")], value))
    return parsed


def apply_overrides(cls: type, data: Mapping[str, Any], overrides: Sequence[str]) -> dict:
    """Apply dotted overrides to a config mapping; the dotted path must exist in ``cls``."""
    out = json.loads(json.dumps(dict(data)))  # deep copy, so the caller's mapping is untouched
    for path, value in parse_overrides(overrides):
        node_cls, node = cls, out
        for depth, name in enumerate(path):
            fields = {f.name: f for f in dataclasses.fields(node_cls) if f.init}
            where = ".".join(path[:depth])
            if name not in fields:
                raise ValueError(unknown_key_message(where, name, fields))
            if depth == len(path) - 1:
                node[name] = value
                break
            hint = typing.get_type_hints(node_cls)[name]
            if not (isinstance(hint, type) and dataclasses.is_dataclass(hint)):
                raise ValueError(
                    f"{join_key(where, name)} is not a section; cannot set {'.'.join(path)}"
                )
            child = node.setdefault(name, {})
            if not isinstance(child, dict):
                raise ValueError(f"{join_key(where, name)} must be a mapping, got {child!r}")
            node_cls, node = hint, child
    return out


def read_config_file(path: str | Path) -> dict:
    """The mapping in a ``.yaml``/``.yml``/``.json`` file (an empty file is ``{}``)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"config file not found: {path}")
    text = path.read_text()
    try:
        data = json.loads(text) if path.suffix == ".json" else yaml.safe_load(text)
    except (json.JSONDecodeError, yaml.YAMLError) as exc:
        raise ValueError(f"{path}: cannot parse config ({exc})") from exc
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ValueError(f"{path}: top level must be a mapping, got {type(data).__name__}")
    return data


def load_config(cls: type[T], path: str | Path | None = None, overrides: Sequence[str] = ()) -> T:
    """Read ``path`` (YAML or JSON; None: defaults only), apply ``overrides``, build ``cls``."""
    data = read_config_file(path) if path is not None else {}
    where = str(path) if path is not None else "config"
    try:
        return from_dict(cls, apply_overrides(cls, data, overrides))
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: {exc}") from exc
