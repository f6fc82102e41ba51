"""The generic training loop shared by the VAE and the flow model.

The model-specific part is an *objective*: an ``nn.Module`` built by ``make_objective(model)``
around the model being trained, whose ``forward(batch, generator=...)`` returns
``(loss, terms)`` — a scalar tensor and a dict of floats for the log. It may hold frozen parts
(e.g. a frozen VAE decoder for the physics losses); only ``model``'s parameters are trained,
averaged into the EMA and exported. In eval mode it may switch to a deterministic variant
and add metrics to ``terms`` (the VAE adds the occupancy IoU).

The run folder (its layout, resuming, saving) is ``train/run_folder.py``.

Under ``torchrun`` the objective is wrapped in DistributedDataParallel (gradients averaged
over ranks), every rank reads its own part of each epoch, and only rank 0 writes files.
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import torch
from torch import nn
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import DataLoader, Dataset, Subset
from tqdm import tqdm

from physgen_ros.models.precision import resolve_precision
from physgen_ros.train.config import DataConfig, OptimConfig, ScheduleConfig
from physgen_ros.train.distributed import (
    DistInfo,
    all_gather_objects,
    all_reduce_mean,
    any_rank,
    barrier,
    init_distributed,
    shutdown_distributed,
)
from physgen_ros.train.run_folder import MODEL_DIR, STATE_FILE, open_run, save_run
from physgen_ros.train.state import (
    EMA,
    StreamSampler,
    lr_at,
    restore_rng,
    step_seed,
)
from physgen_ros.train.stop import StopOnSignal, stop_requested, worker_init

# Consecutive steps with a non-finite loss or gradient that are skipped before the run stops.
MAX_BAD_STEPS = 20
VAL_STREAM = 0x7A1  # step_seed stream of validation batches (ranks use 0, 1, ...)


class TrainSettings(Protocol):
    """What :func:`fit` reads from an experiment config (any model's)."""

    out: str
    seed: int
    device: str
    resume: bool
    data: DataConfig
    optim: OptimConfig
    schedule: ScheduleConfig
    model: Any


@dataclass
class FitResult:
    """What a finished :func:`fit` hands back."""

    model: nn.Module
    ema_model: nn.Module
    step: int
    checkpoint: Path
    train: dict[str, float] = field(default_factory=dict)
    val: dict[str, float] = field(default_factory=dict)
    seconds_per_step: float = float("nan")
    stopped_by: str | None = None  # "SIGTERM" / "SIGINT": saved at ``step`` and left early


def _to_device(batch: Any, device: torch.device) -> Any:
    if isinstance(batch, torch.Tensor):
        return batch.to(device, non_blocking=True)
    if isinstance(batch, dict):
        return {k: _to_device(v, device) for k, v in batch.items()}
    if isinstance(batch, list | tuple):
        return type(batch)(_to_device(v, device) for v in batch)
    return batch


def param_groups(model: nn.Module, optim: OptimConfig) -> list[dict[str, Any]]:
    """The trained parameters, those named by ``optim.lr_scale_prefixes`` in a group of their
    own at ``lr_scale`` (one group, as before, without prefixes)."""
    named = [(n, p) for n, p in model.named_parameters() if p.requires_grad]
    prefixes = tuple(optim.lr_scale_prefixes)
    scaled = [p for n, p in named if prefixes and n.startswith(prefixes)]
    if prefixes and not scaled:
        raise ValueError(f"optim.lr_scale_prefixes {list(prefixes)} match no trained parameter")
    rest = [p for n, p in named if not (prefixes and n.startswith(prefixes))]
    groups = [{"params": rest, "lr_scale": 1.0}]
    if scaled:
        groups.append({"params": scaled, "lr_scale": float(optim.lr_scale)})
    return groups


def evaluate(
    objective: nn.Module,
    dataset: Dataset,
    data: DataConfig,
    seed: int,
    dist_info: DistInfo,
) -> dict[str, float]:
    """Mean loss and terms of ``objective`` (in eval mode) over the first
    ``data.val_examples`` examples of ``dataset``, shared out over ranks.

    Batches are seeded by their first example's index, so the figure does not depend on the
    number of ranks or on when it is computed.
    """
    n = min(data.val_examples, len(dataset))
    mine = list(range(dist_info.rank, n, dist_info.world_size))
    sums: dict[str, float] = {}
    count = 0
    objective.eval()
    if mine:
        loader = DataLoader(Subset(dataset, mine), batch_size=data.batch_size, shuffle=False)
        with torch.no_grad():
            for b, batch in enumerate(loader):
                first = mine[b * data.batch_size]
                gen = torch.Generator(dist_info.device).manual_seed(
                    step_seed(seed, VAL_STREAM, first)
                )
                batch = _to_device(batch, dist_info.device)
                loss, terms = objective(batch, generator=gen)
                size = (
                    len(batch)
                    if isinstance(batch, torch.Tensor)
                    else len(next(iter(batch.values())))
                )
                for k, v in {"loss": float(loss), **terms}.items():
                    sums[k] = sums.get(k, 0.0) + float(v) * size
                count += size
    gathered = all_gather_objects((sums, count), dist_info)
    total = sum(c for _, c in gathered)
    keys = sorted({k for s, _ in gathered for k in s})
    return {k: sum(s.get(k, 0.0) for s, _ in gathered) / max(total, 1) for k in keys}


def fit(
    cfg: TrainSettings,
    model: nn.Module,
    make_objective: Callable[[nn.Module], nn.Module],
    train_set: Dataset,
    val_set: Dataset | None,
    dist_info: DistInfo,
) -> FitResult:
    """Train ``model`` by ``make_objective(model)`` on ``train_set`` for ``cfg.schedule.steps``.

    Resumes from ``cfg.out/train_state.pt`` when it exists (``cfg.resume``; with
    ``resume=false`` an existing state is an error, so a run is never overwritten by
    accident). The model must be freshly built with the global RNG seeded identically on every
    rank. Returns the trained model, its EMA copy and the last figures.
    """
    # 1. Output folder, experiment record, and the state to resume from (if any).
    out, experiment, log, state = open_run(cfg, dist_info)

    # 2. Model, EMA and optimiser, restored when resuming.
    device = dist_info.device
    model.to(device)
    ema = EMA(model, cfg.optim.ema_decay)
    groups = param_groups(model, cfg.optim)
    params = [p for g in groups for p in g["params"]]
    opt = torch.optim.AdamW(
        groups, lr=cfg.optim.lr, betas=cfg.optim.betas, weight_decay=cfg.optim.weight_decay
    )
    start = 0
    if state is not None:
        model.load_state_dict(state["model"], strict=True)
        ema.load_state_dict(state["ema"])
        opt.load_state_dict(state["optimizer"])
        restore_rng(state["rng"])
        start = int(state["step"])
    objective = make_objective(model).train()
    step_fn = DistributedDataParallel(objective) if dist_info.distributed else objective
    val_objective = make_objective(ema.model).eval() if val_set is not None else None

    # 3. Data: this rank's endless stream, positioned at the resumed step.
    batch_size = cfg.data.batch_size
    loader = DataLoader(
        train_set,
        batch_size=batch_size,
        sampler=StreamSampler(
            train_set, cfg.seed, dist_info.rank, dist_info.world_size, start * batch_size
        ),
        num_workers=cfg.data.workers,
        worker_init_fn=worker_init,
        generator=torch.Generator().manual_seed(step_seed(cfg.seed, dist_info.rank, start)),
        persistent_workers=cfg.data.workers > 0,
    )

    # The compute precision as resolved on this machine, in every train row: ``auto`` may
    # resolve otherwise on the CPU a run is resumed on, and runs in two precisions are close,
    # not equal (a run's rows say which steps ran in which).
    requested = getattr(cfg, "precision", None)
    precision = resolve_precision(requested, device) if requested else None

    # 4. The loop: step, log, validate, save.
    steps = cfg.schedule.steps
    last_train: dict[str, float] = {}
    last_val: dict[str, float] = {}
    window: dict[str, float] = {}
    window_n = window_skipped = bad_run = 0
    step_times: list[float] = []
    t_run = time.perf_counter()
    bar = tqdm(
        total=steps, initial=start, disable=not dist_info.is_main, desc="train", dynamic_ncols=True
    )
    batches = iter(loader)
    stop = StopOnSignal().__enter__()  # left in the finally below
    stopped_by, done = None, start
    try:
        for step in range(start, steps):
            t0 = time.perf_counter()
            batch = _to_device(next(batches), device)
            lr = lr_at(step, cfg.optim, cfg.schedule)
            for group in opt.param_groups:
                group["lr"] = lr * group["lr_scale"]
            s = step_seed(cfg.seed, dist_info.rank, step)
            torch.manual_seed(s)  # for code that draws from the global RNG (see state.py)
            loss, terms = step_fn(batch, generator=torch.Generator(device).manual_seed(s))
            loss_value = float(loss.detach())
            # A non-finite loss or gradient skips the update (weights, optimiser and EMA stay
            # as they were; the step counts, so data and seeds stay in step): an unattended run
            # spanning sessions survives a rare bad batch instead of dying on it, or of
            # stepping on NaN gradients. Decided on every rank alike (DDP).
            bad = any_rank(not math.isfinite(loss_value), dist_info)
            grad_norm = float("nan")
            opt.zero_grad(set_to_none=True)
            if not bad:
                loss.backward()
                max_norm = cfg.optim.grad_clip if cfg.optim.grad_clip > 0 else float("inf")
                grad_norm = float(torch.nn.utils.clip_grad_norm_(params, max_norm))
                bad = not math.isfinite(grad_norm)  # the same on every rank: reduced gradients
            if bad:
                opt.zero_grad(set_to_none=True)
                bad_run += 1
                window_skipped += 1
                if dist_info.is_main:
                    print(f"step {step}: loss {loss_value}, gradient norm {grad_norm}: update "
                          f"skipped ({bad_run} in a row)", file=sys.stderr)
                if bad_run > MAX_BAD_STEPS:
                    raise FloatingPointError(
                        f"{bad_run} steps in a row with a non-finite loss or gradient, up to "
                        f"step {step} (last loss {loss_value}, terms {terms})"
                    )
            else:
                bad_run = 0
                opt.step()
                ema.update(model, step + 1)
                for k, v in {"loss": loss_value, **terms, "grad_norm": grad_norm}.items():
                    window[k] = window.get(k, 0.0) + float(v)
                window_n += 1
            step_times.append(time.perf_counter() - t0)
            done = step + 1
            bar.update(1)

            final = done == steps
            if final or (cfg.schedule.log_every and done % cfg.schedule.log_every == 0):
                keys = sorted(window)
                mean_window = [window[k] / window_n for k in keys]
                means = all_reduce_mean(torch.tensor(mean_window, dtype=torch.float64), dist_info)
                last_train = dict(zip(keys, means.tolist(), strict=True))
                if window_skipped:
                    last_train["skipped_steps"] = float(window_skipped)
                window, window_n, window_skipped = {}, 0, 0
                if dist_info.is_main:
                    every = cfg.schedule.log_every
                    recent = step_times[-every:] if every else step_times
                    log.append(
                        {
                            "step": done,
                            "split": "train",
                            "lr": lr,
                            **last_train,
                            "sec_per_step": sum(recent) / len(recent),
                            "elapsed_s": time.perf_counter() - t_run,
                            # at the recent pace: what a run spanning sessions needs to plan by
                            "eta_s": (steps - done) * sum(recent) / len(recent),
                            **({"precision": precision} if precision else {}),
                        }
                    )
                    if "loss" in last_train:
                        bar.set_postfix(loss=f"{last_train['loss']:.4g}")
            if val_objective is not None and (
                final or (cfg.schedule.val_every and done % cfg.schedule.val_every == 0)
            ):
                last_val = evaluate(val_objective, val_set, cfg.data, cfg.seed, dist_info)
                if dist_info.is_main:
                    log.append({"step": done, "split": "val", **last_val})
            saving = final or (cfg.schedule.save_every and done % cfg.schedule.save_every == 0)
            if stop_requested(stop, dist_info):
                stopped_by = stop.received or "signal on another rank"
                saving = True
            if saving:
                save_run(out, done, model, ema, opt, experiment, last_train, last_val, log,
                         dist_info)
            if stopped_by:
                if dist_info.is_main:
                    print(f"{stopped_by}: saved {out / STATE_FILE} at step {done}; the same "
                          "command resumes", file=sys.stderr)
                break
    finally:
        stop.__exit__()
        # Shut the loader's workers down now, not at exit (train/stop.py): with persistent
        # workers the loader and its iterator can outlive this frame until a garbage
        # collection, and at exit multiprocessing would wait for workers that ignore SIGTERM.
        shutdown = getattr(batches, "_shutdown_workers", None)  # torch's own, not public
        if shutdown is not None:
            shutdown()
        del batches
    bar.close()

    # 5. Nothing left to do (resumed at or past the end): make sure the export exists.
    if start >= steps and not (out / MODEL_DIR / "config.json").is_file():
        save_run(out, start, model, ema, opt, experiment, last_train, last_val, log, dist_info)
    barrier(dist_info)
    timed = step_times[1:] or step_times  # the first step pays for allocations and warm-up
    return FitResult(
        model=model,
        ema_model=ema.model,
        step=done if stopped_by else max(start, steps),
        checkpoint=out / MODEL_DIR,
        train=last_train,
        val=last_val,
        seconds_per_step=sum(timed) / len(timed) if timed else float("nan"),
        stopped_by=stopped_by,
    )



def run_main(
    cfg: Any,
    train_fn: Callable[[Any, DistInfo], tuple[FitResult, dict]],
    headline: tuple[str, str],
) -> dict:
    """The body of every ``train/<model>.py`` ``main``: join the (torchrun) job, train, leave
    it, and summarise. ``headline`` = (summary key, validation term) names the figure that
    model reports (e.g. ``("val_iou", "iou")``); rank 0 prints the summary."""
    dist_info = init_distributed(cfg.device)
    try:
        result, info = train_fn(cfg, dist_info)
    finally:
        shutdown_distributed(dist_info)
    key, term = headline
    summary = {
        "checkpoint": str(result.checkpoint),
        "step": result.step,
        "train": result.train,
        "val": result.val,
        key: result.val.get(term),
        "seconds_per_step": result.seconds_per_step,
        "stopped_by": result.stopped_by,
        "world_size": dist_info.world_size,
        **info,
    }
    if dist_info.is_main:
        print(json.dumps(summary, indent=2))
    return summary
