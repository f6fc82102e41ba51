"""Experiment configs: YAML/JSON loading, unknown keys rejected, typed dotted overrides;
the learning-rate schedule and the resumable data order."""

import dataclasses
import json
from pathlib import Path

import pytest
import torch

from physgen_ros.models.vae import VAEConfig, vae_small, vae_tiny
from physgen_ros.train.config import OptimConfig, ScheduleConfig, load_config
from physgen_ros.train.state import StreamSampler, lr_at, step_seed
from physgen_ros.train.vae import VAEModelSpec, VAETrainConfig, load_vae_config

CONFIG_DIR = Path(__file__).resolve().parents[2] / "config"


def test_defaults_and_shipped_configs_load():
    cfg = load_vae_config(None)
    assert cfg == VAETrainConfig() and cfg.model.build() == vae_small()
    small = load_vae_config(CONFIG_DIR / "train_vae_small.yaml")
    assert small.model.build() == vae_small() and small.optim.lr == 2e-4
    assert small.optim.betas == (0.9, 0.999) and small.schedule.decay == "cosine"
    decoder = load_vae_config(CONFIG_DIR / "train_vae_small_decoder.yaml")
    assert decoder.train_parts == "decoder" and decoder.init_from == "runs/vae_small/model"
    assert decoder.model.build() == vae_small() and decoder.loss == small.loss
    tiny = load_vae_config(CONFIG_DIR / "train_vae_tiny.yaml")
    assert tiny.model.build() == dataclasses.replace(vae_tiny(), resolution=32)


def test_yaml_sections_and_dotted_overrides(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("seed: 3\noptim:\n  lr: 3e-4\n  betas: [0.9, 0.95]\ndata:\n  train: d1\n")
    cfg = load_vae_config(
        path,
        ["optim.weight_decay=0.1", "model.channels=[4, 8, 8]", "schedule.steps=7", "data.val=[v]"],
    )
    assert cfg.seed == 3 and cfg.optim.lr == 3e-4  # YAML reads "3e-4" as a string: coerced
    assert cfg.optim.betas == (0.9, 0.95) and cfg.optim.weight_decay == 0.1
    assert cfg.model.channels == (4, 8, 8) and cfg.model.build().channels == (4, 8, 8)
    assert cfg.schedule.steps == 7 and cfg.schedule.warmup == ScheduleConfig().warmup
    assert cfg.data.train == ("d1",) and cfg.data.val == ("v",)
    assert load_vae_config(path, ["optim.lr=3e-4"]).optim.lr == 3e-4  # override wins or ties
    assert load_vae_config(path, ["optim.lr=0.5"]).optim.lr == 0.5


def test_json_config(tmp_path):
    path = tmp_path / "c.json"
    path.write_text(json.dumps({"model": {"preset": "tiny"}, "schedule": {"steps": 5}}))
    cfg = load_vae_config(path)
    assert cfg.model.preset == "tiny" and cfg.schedule.steps == 5


@pytest.mark.parametrize(
    ("text", "overrides", "message"),
    [
        ("optimm:\n  lr: 1.0\n", [], "unknown key 'optimm'.*did you mean 'optim'"),
        ("optim:\n  lrr: 1.0\n", [], "unknown key 'optim.lrr'.*did you mean 'lr'"),
        ("", ["optim.lrr=1"], "unknown key 'optim.lrr'"),
        ("", ["optim.lr.x=1"], "optim.lr is not a section"),
        ("", ["schedule.steps=abc"], "schedule.steps must be an integer"),
        ("", ["schedule.steps=2.5"], "schedule.steps must be an integer"),
        ("", ["resume=1"], "resume must be true or false"),
        ("", ["optim.betas=[0.9]"], "optim.betas must have 2 entries"),
        ("", ["optim.lr=-1"], "optim.lr must be > 0"),
        ("", ["model.preset=huge"], "model.preset must be one of"),
        ("", ["schedule.decay=linear"], "schedule.decay must be one of"),
        ("", ["device=tpu"], "device must be one of"),
        ("", ["noequals"], "must look like section.key=value"),
        ("- a\n- b\n", [], "top level must be a mapping"),
        ("optim: 3\n", [], "optim must be a mapping"),
    ],
)
def test_bad_configs_are_rejected(tmp_path, text, overrides, message):
    path = tmp_path / "c.yaml"
    path.write_text(text)
    with pytest.raises(ValueError, match=message):
        load_vae_config(path, overrides)


def test_missing_config_file(tmp_path):
    with pytest.raises(FileNotFoundError):
        load_config(VAETrainConfig, tmp_path / "none.yaml")


def test_model_spec_covers_every_vae_field():
    spec = {f.name for f in dataclasses.fields(VAEModelSpec)} - {"preset"}
    assert spec == {f.name for f in dataclasses.fields(VAEConfig)}


def test_lr_schedule():
    optim = OptimConfig(lr=1.0)
    const = ScheduleConfig(steps=100, warmup=4)
    assert [lr_at(s, optim, const) for s in range(6)] == [0.25, 0.5, 0.75, 1.0, 1.0, 1.0]
    cos = ScheduleConfig(steps=104, warmup=4, decay="cosine", min_lr_ratio=0.1)
    assert lr_at(4, optim, cos) == pytest.approx(1.0)
    assert lr_at(54, optim, cos) == pytest.approx(0.55)
    assert lr_at(104, optim, cos) == pytest.approx(0.1)


def test_stream_sampler_resumes_and_splits_ranks():
    data = list(range(10))

    def take(it, n):
        return [next(it) for _ in range(n)]

    full = take(iter(StreamSampler(data, 5, 0, 1)), 35)
    assert sorted(full[:10]) == data and sorted(full[10:20]) == data and full[:10] != full[10:20]
    assert take(iter(StreamSampler(data, 5, 0, 1, start=13)), 22) == full[13:]
    r0 = take(iter(StreamSampler(data, 5, 0, 2)), 5)
    r1 = take(iter(StreamSampler(data, 5, 1, 2)), 5)
    assert sorted(r0 + r1) == data  # one epoch, shared out without overlap
    assert take(iter(StreamSampler(data, 6, 0, 1)), 10) != full[:10]


def test_step_seeds_differ_and_repeat():
    seeds = {step_seed(0, r, s) for r in range(3) for s in range(100)}
    assert len(seeds) == 300 and step_seed(0, 1, 2) == step_seed(0, 1, 2)
    torch.Generator().manual_seed(step_seed(2**40, 7, 10**9))  # accepted by torch
