"""The flow-training config: its cross-field rules, and the shipped configs parse."""

from pathlib import Path

import pytest

from physgen_ros.train.flow_config import load_flow_config


def test_config_rules(tmp_path):
    with pytest.raises(ValueError, match="one latent folder per"):
        load_flow_config(None, ["data.train=[a, b]", "data.train_latents=[a_lat]"])
    with pytest.raises(ValueError, match="applies to finetuning"):
        load_flow_config(None, ["stage=pretrain", "ablation=no_touch"])
    with pytest.raises(ValueError, match="hand_sdf"):
        load_flow_config(None, ["loss.hand_sdf=mesh"])
    cfg = load_flow_config(None, ["stage=finetune", "ablation=contact_only"])
    assert cfg.model_ablation == "contact_only" and cfg.physics
    configs = Path(__file__).resolve().parents[2] / "config"
    for name in ("pretrain_small", "finetune_small", "tiny"):
        load_flow_config(configs / f"train_flow_{name}.yaml")  # the shipped configs parse


def test_every_shipped_flow_and_inference_config_loads():
    # the configs the scripts and docs/DEVELOPING.md name must parse (unknown keys raise)
    from physgen_ros.inference.sampler_config import SamplerConfig
    from physgen_ros.train.config import read_config_file

    root = Path(__file__).resolve().parents[2] / "config"
    flows = sorted(root.glob("train_flow_*.yaml"))
    assert any(p.name == "train_flow_reflow.yaml" for p in flows)
    for path in flows:
        load_flow_config(path)
    reflow = load_flow_config(root / "train_flow_reflow.yaml")
    assert reflow.data.train_pairs and reflow.loss.p_uncond == 0.0
    for path in sorted(root.glob("stage_a_inference*.yaml")):
        SamplerConfig.from_dict(read_config_file(path)["sampler"])
    student = SamplerConfig.from_dict(
        read_config_file(root / "stage_a_inference_reflow.yaml")["sampler"])
    assert student.cfg_strength == 0.0 and student.steps < 25
