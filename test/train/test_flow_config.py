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
