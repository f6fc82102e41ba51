"""A training run's folder: what :func:`train.trainer.fit` keeps on disk, how a run resumes
from it, and how it is saved. Layout (``cfg.out``)::

    train_state.pt   the last training state: weights, EMA, AdamW moments, step, RNG states
    model/           the exported EMA weights (config.json + model.safetensors)
    log.jsonl        train rows every log_every steps, val rows every val_every steps
    loss.png         the curves, redrawn at every save
    experiment.json  the resolved experiment config
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import torch
from torch import nn

from physgen_ros.models.checkpoint import save_checkpoint
from physgen_ros.models.config_io import to_dict
from physgen_ros.train.distributed import DistInfo
from physgen_ros.train.logs import RunLog, plot_curves
from physgen_ros.train.state import EMA, capture_rng, load_train_state, save_train_state

STATE_FILE = "train_state.pt"
MODEL_DIR = "model"
LOG_FILE = "log.jsonl"
CURVES_FILE = "loss.png"
EXPERIMENT_FILE = "experiment.json"


def check_resumable(state: dict, experiment: dict, path: Path) -> list[str]:
    """Refuse a state from a different model or seed; return the sections that changed."""
    old = state.get("experiment", {})
    for key in ("model", "seed"):
        if old.get(key) != experiment.get(key):
            raise ValueError(
                f"{path} was trained with {key}={old.get(key)!r}, the config now says "
                f"{experiment.get(key)!r}; use a new out folder or the same {key}"
            )
    return sorted(k for k in experiment if old.get(k) != experiment[k])


def open_run(cfg: Any, dist_info: DistInfo) -> tuple[Path, dict, RunLog, dict | None]:
    """The run folder of experiment ``cfg``: (folder, experiment record, log, the state to
    resume from or None). An existing state needs ``cfg.resume`` (a run is never overwritten
    by accident); rank 0 writes the record and trims the log to the resumed step."""
    out = Path(cfg.out)
    experiment = to_dict(cfg)
    log = RunLog(out / LOG_FILE)
    state_path = out / STATE_FILE
    state = None
    if state_path.is_file():
        if not cfg.resume:
            raise ValueError(
                f"{state_path} exists; set resume=true to continue it, or use a new out folder"
            )
        state = load_train_state(state_path)
        changed = check_resumable(state, experiment, state_path)
        if dist_info.is_main and changed:
            print(f"resuming {state_path} at step {state['step']}; changed sections: {changed}")
    if dist_info.is_main:
        out.mkdir(parents=True, exist_ok=True)
        (out / EXPERIMENT_FILE).write_text(json.dumps(experiment, indent=2))
        if state is None:
            log.clear()
        else:
            log.truncate_after(state["step"])
    return out, experiment, log, state


def save_run(
    out: Path,
    step: int,
    model: nn.Module,
    ema: EMA,
    opt: torch.optim.Optimizer,
    experiment: dict,
    train: dict[str, float],
    val: dict[str, float],
    log: RunLog,
    dist_info: DistInfo,
) -> None:
    """Rank 0: the training state, the EMA export and the curves (each written atomically)."""
    if not dist_info.is_main:
        return
    save_train_state(
        out / STATE_FILE,
        {
            "step": step,
            "model": model.state_dict(),
            "ema": ema.state_dict(),
            "optimizer": opt.state_dict(),
            "rng": capture_rng(),
            "experiment": experiment,
        },
    )
    save_checkpoint(
        out / MODEL_DIR,
        ema.model,
        config=experiment,
        extra={"step": step, "weights": "ema", "ema_decay": ema.decay, "train": train, "val": val},
    )
    plot_curves(log.rows(), out / CURVES_FILE, title=os.path.basename(os.path.abspath(out)))
