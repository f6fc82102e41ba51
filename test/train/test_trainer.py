"""The generic trainer through the VAE: overfitting, outputs, exact resume after a kill."""

import json
import multiprocessing
import os
import signal
import subprocess
import sys
import time

import pytest
import torch
from safetensors.torch import load_file
from torch.utils.data import Dataset

from physgen_ros.models.checkpoint import load_checkpoint
from physgen_ros.models.config_io import to_dict
from physgen_ros.train.distributed import DistInfo
from physgen_ros.train.state import load_train_state, seed_everything
from physgen_ros.train.trainer import fit
from physgen_ros.train.vae import SDFExamples, StructureVAE, VAEObjective, main, vae_occupancy_iou


def _fit(cfg, train_set=None):
    seed_everything(cfg.seed)
    model = StructureVAE(cfg.model.build())
    if train_set is None:
        train_set = SDFExamples(cfg.data.train, cfg.sdf_keys, 16)
    return fit(cfg, model, lambda m: VAEObjective(m, cfg.loss), train_set, None, DistInfo())


def _rows(out, split="train"):
    return [
        json.loads(line)
        for line in (out / "log.jsonl").read_text().splitlines()
        if json.loads(line)["split"] == split
    ]


def test_overfits_a_fixed_batch(make_cfg, datasets, tmp_path):
    # Two examples, batch 2: every step sees the same batch.
    cfg = make_cfg("schedule.steps=40", "optim.lr=3e-3", "sdf_keys=[hand_sdf]")
    train_set = SDFExamples(cfg.data.train, cfg.sdf_keys, 16)
    assert len(train_set) == 2
    _fit(cfg, train_set)
    losses = [r["loss"] for r in _rows(tmp_path / "run")]
    assert len(losses) == 40
    assert sum(losses[-5:]) / 5 < 0.5 * sum(losses[:5]) / 5


def test_main_writes_log_curves_and_an_ema_export(make_cfg, tmp_path):
    cfg = make_cfg("schedule.steps=4", "schedule.val_every=2", "schedule.log_every=2")
    summary = main(cfg)
    out = tmp_path / "run"
    for name in ("train_state.pt", "log.jsonl", "loss.png", "experiment.json"):
        assert (out / name).is_file(), name
    train, val = _rows(out), _rows(out, "val")
    assert [r["step"] for r in train] == [2, 4] and [r["step"] for r in val] == [2, 4]
    assert {"l1", "eikonal", "normal", "kl", "grad_norm", "lr"} <= set(train[0])
    assert 0.0 <= val[-1]["iou"] <= 1.0 and summary["val_iou"] == val[-1]["iou"]
    assert summary["train_examples"] == {"object_sdf": 6, "hand_sdf": 2}
    # The export is the EMA, loadable by the one loader, and its IoU is the logged one.
    model, info = load_checkpoint(summary["checkpoint"], expected_kind="structure_vae")
    state = load_train_state(out / "train_state.pt")
    torch.testing.assert_close(model.state_dict(), state["ema"])
    assert info["extra"]["step"] == 4 and info["train_config"]["model"]["preset"] == "tiny"
    val_set = SDFExamples(cfg.data.val, cfg.sdf_keys, 16)
    assert vae_occupancy_iou(model, val_set, 4) == pytest.approx(summary["val_iou"], abs=1e-9)


def _final_weights(out):
    state = load_train_state(out / "train_state.pt")
    return state["model"], state["ema"], load_file(str(out / "model" / "model.safetensors"))


def _assert_same(a, b):
    for x, y in zip(a, b, strict=True):
        assert x.keys() == y.keys()
        for k in x:
            assert torch.equal(x[k], y[k]), k


class _DiesAfter(Dataset):
    """Raises on the (n+1)-th item read: a run killed mid-training."""

    def __init__(self, inner, n):
        self.inner, self.n, self.reads = inner, n, 0

    def __len__(self):
        return len(self.inner)

    def __getitem__(self, i):
        self.reads += 1
        if self.reads > self.n:
            raise KeyboardInterrupt("killed")
        return self.inner[i]


def test_resume_matches_an_uninterrupted_run(make_cfg, tmp_path):
    _fit(make_cfg("schedule.steps=6", out=tmp_path / "a"))
    reference = _final_weights(tmp_path / "a")

    # Run 3 steps, then resume the same folder to 6.
    _fit(make_cfg("schedule.steps=3", out=tmp_path / "b"))
    _fit(make_cfg("schedule.steps=6", out=tmp_path / "b"))
    _assert_same(_final_weights(tmp_path / "b"), reference)
    assert [r["step"] for r in _rows(tmp_path / "b")] == [1, 2, 3, 4, 5, 6]

    # Saving every 2 steps, killed while reading step 5's batch; the rerun resumes at 4.
    cfg = make_cfg("schedule.steps=6", "schedule.save_every=2", out=tmp_path / "c")
    dying = _DiesAfter(SDFExamples(cfg.data.train, cfg.sdf_keys, 16), 4 * cfg.data.batch_size)
    with pytest.raises(KeyboardInterrupt):
        _fit(cfg, dying)
    assert load_train_state(tmp_path / "c" / "train_state.pt")["step"] == 4
    _fit(cfg)
    _assert_same(_final_weights(tmp_path / "c"), reference)
    assert [r["step"] for r in _rows(tmp_path / "c")] == [1, 2, 3, 4, 5, 6]


def test_resume_guards(make_cfg, tmp_path):
    _fit(make_cfg("schedule.steps=1"))
    with pytest.raises(ValueError, match="resume=true"):
        _fit(make_cfg("schedule.steps=2", "resume=false"))
    with pytest.raises(ValueError, match="trained with model="):
        _fit(make_cfg("schedule.steps=2", "model.middle_blocks=2"))
    with pytest.raises(ValueError, match="trained with seed="):
        _fit(make_cfg("schedule.steps=2", "seed=1"))


def test_loader_workers_do_not_change_the_result(make_cfg, tmp_path):
    _fit(make_cfg("schedule.steps=3", out=tmp_path / "w0"))
    _fit(make_cfg("schedule.steps=3", "data.workers=1", out=tmp_path / "w1"))
    _assert_same(_final_weights(tmp_path / "w0"), _final_weights(tmp_path / "w1"))


class _SignalsAfter(Dataset):
    """Sends SIGTERM to the training process on the (n+1)-th item read: a session ending
    (from a loader worker too: it signals its parent, the trainer)."""

    def __init__(self, inner, n, main_pid):
        self.inner, self.n, self.reads, self.main_pid = inner, n, 0, main_pid

    def __len__(self):
        return len(self.inner)

    def __getitem__(self, i):
        self.reads += 1
        if self.reads == self.n + 1:
            os.kill(self.main_pid, signal.SIGTERM)
        return self.inner[i]


@pytest.mark.parametrize("workers", [0, 1])
def test_sigterm_saves_the_step_in_flight_and_the_rerun_continues_exactly(
    make_cfg, tmp_path, workers
):
    _fit(make_cfg("schedule.steps=6", out=tmp_path / "a"))
    reference = _final_weights(tmp_path / "a")
    # Saving only at the end; SIGTERM arrives while step 3's batch is read (or prefetched).
    cfg = make_cfg("schedule.steps=6", "schedule.save_every=0", f"data.workers={workers}",
                   out=tmp_path / "b")
    data = SDFExamples(cfg.data.train, cfg.sdf_keys, 16)
    previous = signal.getsignal(signal.SIGTERM)
    result = _fit(cfg, _SignalsAfter(data, 2 * cfg.data.batch_size, os.getpid()))
    assert result.stopped_by == "SIGTERM"
    # in the main process: the step whose batch was being read; a worker reads ahead
    assert result.step == 3 if workers == 0 else 1 <= result.step < 6
    assert load_train_state(tmp_path / "b" / "train_state.pt")["step"] == result.step
    assert signal.getsignal(signal.SIGTERM) is previous  # the handler is put back
    _fit(cfg)  # the same command resumes and finishes
    _assert_same(_final_weights(tmp_path / "b"), reference)
    assert [r["step"] for r in _rows(tmp_path / "b")] == [1, 2, 3, 4, 5, 6]


class _BadAt(torch.nn.Module):
    """The VAE objective, with a non-finite loss (``"loss"``) or a finite loss whose gradient
    is NaN (``"grad"``) on the given 0-based calls."""

    def __init__(self, inner, calls, kind):
        super().__init__()
        self.inner, self.calls, self.kind, self.n = inner, set(calls), kind, 0

    def forward(self, batch, generator=None):
        loss, terms = self.inner(batch, generator=generator)
        bad, self.n = self.n in self.calls, self.n + 1
        if bad and self.kind == "loss":
            loss = loss * float("nan")
        elif bad:  # sqrt(u²) at u = 0: value 0, gradient 0/0
            x = next(self.inner.parameters()).sum()
            loss = loss + torch.sqrt((x - x.detach()) ** 2)
        return loss, terms


def _fit_bad(cfg, calls, kind):
    seed_everything(cfg.seed)
    model = StructureVAE(cfg.model.build())
    data = SDFExamples(cfg.data.train, cfg.sdf_keys, 16)
    return fit(cfg, model, lambda m: _BadAt(VAEObjective(m, cfg.loss), calls, kind), data, None,
               DistInfo())


@pytest.mark.parametrize("kind", ["loss", "grad"])
def test_a_non_finite_step_is_skipped_and_the_run_goes_on(make_cfg, tmp_path, kind):
    # Steps 1 and 2 as usual, step 3 bad: its update is skipped, so the weights, the EMA and
    # the optimiser end as after two steps.
    _fit(make_cfg("schedule.steps=2", out=tmp_path / "two"))
    result = _fit_bad(make_cfg("schedule.steps=3", out=tmp_path / "bad"), {2}, kind)
    assert result.step == 3
    _assert_same(_final_weights(tmp_path / "bad")[:2], _final_weights(tmp_path / "two")[:2])
    rows = _rows(tmp_path / "bad")
    assert rows[-1]["step"] == 3 and rows[-1]["skipped_steps"] == 1 and "loss" not in rows[-1]
    assert all(torch.isfinite(v).all() for v in _final_weights(tmp_path / "bad")[0].values())


def test_a_run_of_bad_steps_stops_the_training(make_cfg, tmp_path, monkeypatch):
    monkeypatch.setattr("physgen_ros.train.trainer.MAX_BAD_STEPS", 2)
    with pytest.raises(FloatingPointError, match="3 steps in a row"):
        _fit_bad(make_cfg("schedule.steps=6", out=tmp_path / "nan"), {1, 2, 3}, "loss")


def test_sigterm_to_the_process_group_ends_the_cli_run_with_its_state_saved(make_cfg, tmp_path):
    # What a session's end or `pkill -f` does: every process of the run, loader workers
    # included, gets SIGTERM. The trainer saves the last finished step and exits 143 (not 0:
    # not finished), promptly (a worker that ignored SIGTERM once hung its exit).
    cfg = make_cfg("schedule.steps=100000", "data.workers=1", out=tmp_path / "run")
    config = tmp_path / "vae.json"
    config.write_text(json.dumps(to_dict(cfg)))
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "physgen_ros.cli.main", "train", "vae",
                             "--config", str(config)], env=env, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    log = tmp_path / "run" / "log.jsonl"
    deadline = time.monotonic() + 120
    while not (log.is_file() and len(log.read_text().splitlines()) >= 3):
        assert proc.poll() is None and time.monotonic() < deadline, "the run did not start"
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGTERM)
    try:
        _, err = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        raise AssertionError("the run did not exit within 60 s of SIGTERM") from None
    assert proc.returncode == 143, err.decode()[-2000:]
    step = load_train_state(tmp_path / "run" / "train_state.pt")["step"]
    assert 3 <= step < 100000
    assert b"SIGTERM: saved" in err


def test_no_loader_worker_outlives_the_run(make_cfg, tmp_path):
    _fit(make_cfg("schedule.steps=2", "data.workers=1", out=tmp_path / "w"))
    assert multiprocessing.active_children() == []


def test_lr_scale_prefixes_put_named_parameters_in_their_own_group():
    from torch import nn

    from physgen_ros.train.config import OptimConfig
    from physgen_ros.train.trainer import param_groups

    model = nn.Sequential(nn.Linear(2, 3), nn.Linear(3, 1))  # names 0.weight … 1.bias
    plain = param_groups(model, OptimConfig())
    assert len(plain) == 1 and len(plain[0]["params"]) == 4 and plain[0]["lr_scale"] == 1.0
    groups = param_groups(model, OptimConfig(lr_scale_prefixes=("1.",), lr_scale=5.0))
    assert [len(g["params"]) for g in groups] == [2, 2]
    assert groups[1]["lr_scale"] == 5.0 and groups[1]["params"][0] is model[1].weight
    with pytest.raises(ValueError, match="match no trained parameter"):
        param_groups(model, OptimConfig(lr_scale_prefixes=("lifted_encoder.",)))


def test_a_scaled_group_moves_lr_scale_times_as_far(make_cfg, tmp_path):
    """Adam's first update is lr · sign(g) per weight (bias-corrected m/√v = g/|g|): after one
    step the decoder's output conv, scaled 10×, moved by 10 lr, everything else by lr."""
    cfg = make_cfg("schedule.steps=1", "schedule.warmup=0", "optim.lr=1e-4",
                   "optim.grad_clip=0", "optim.lr_scale_prefixes=[decoder.out.]",
                   "optim.lr_scale=10")
    seed_everything(cfg.seed)
    before = StructureVAE(cfg.model.build()).state_dict()
    result = _fit(cfg)
    after = result.model.state_dict()
    for name in ("decoder.out.weight", "encoder.out.weight"):
        delta = (after[name] - before[name]).abs()
        moved = delta[delta > 0]
        expected = 1e-3 if name.startswith("decoder.out.") else 1e-4
        assert moved.numel() > 0.9 * delta.numel()
        torch.testing.assert_close(moved.median(), torch.tensor(expected), rtol=1e-3, atol=0)
