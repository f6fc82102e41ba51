"""The shipped parameter files name exactly the parameters the nodes declare, with their types."""

from pathlib import Path

import rclpy
import yaml
from rclpy.parameter import Parameter

from physgen_ros.nodes.xela_can_bridge import XelaCanBridge

CONFIG = Path(__file__).resolve().parents[2] / "config"


def test_xela_can_bridge_yaml_matches_declared_parameters():
    params = yaml.safe_load((CONFIG / "xela_can_bridge.yaml").read_text())["/**"]["ros__parameters"]
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        # a virtual bus, so the node starts without hardware
        overrides = {**params, "interface": "virtual", "channel": "cfg-test"}
        node = XelaCanBridge(
            context=context,
            parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()],
        )
        try:
            builtin = {"use_sim_time", "start_type_description_service"}
            declared = set(node._parameters) - builtin
            assert declared == set(params)
            for name, value in params.items():
                if name not in ("interface", "channel"):
                    assert node.get_parameter(name).value == value
        finally:
            node.source.stop()
            node.destroy_node()
    finally:
        rclpy.shutdown(context=context)


def test_reconstruction_node_yaml_matches_declared_parameters():
    from physgen_ros.nodes.parameters import PARAMETERS

    text = (CONFIG / "reconstruction_node.yaml").read_text()
    params = yaml.safe_load(text)["/**"]["ros__parameters"]
    assert params == PARAMETERS


def test_the_precision_parameter_replaces_the_checkpoints_and_rejects_unknown_ones():
    from types import SimpleNamespace

    import pytest

    from physgen_ros.inference.pipeline import ReconstructorConfig
    from physgen_ros.nodes.parameters import PARAMETERS, configure_reconstructor

    def configured(precision: str) -> str:
        rec = SimpleNamespace(cfg=ReconstructorConfig())  # only rec.cfg is read and replaced
        configure_reconstructor(rec, {**PARAMETERS, "precision": precision})
        return rec.cfg.sampler.precision

    checkpoints = ReconstructorConfig().sampler.precision
    assert configured("") == checkpoints  # empty: the checkpoint's
    assert configured("fp32") == "fp32" and configured("bf16") == "bf16"
    with pytest.raises(ValueError, match="precision must be one of"):
        configured("fp16")


def test_the_fusion_model_evidence_parameter_keeps_the_checkpoints_unless_set():
    from dataclasses import replace
    from types import SimpleNamespace

    import pytest

    from physgen_ros.inference.grasp_frames import FusionConfig
    from physgen_ros.inference.pipeline import ReconstructorConfig
    from physgen_ros.nodes.parameters import PARAMETERS, configure_reconstructor

    def configured(value: str) -> str:
        # a checkpoint trained on fused evidence says so in its stage_a.json ("fusion")
        fused_model = replace(ReconstructorConfig(), fusion=FusionConfig(model_evidence="fused"))
        rec = SimpleNamespace(cfg=fused_model)
        configure_reconstructor(rec, {**PARAMETERS, "fusion_model_evidence": value})
        return rec.cfg.fusion.model_evidence

    assert configured("") == "fused" and configured("reference") == "reference"
    with pytest.raises(ValueError, match="model_evidence"):
        configured("all")


def test_the_fusion_fill_parameter_sets_the_votes_and_zero_turns_it_off():
    from types import SimpleNamespace

    import pytest

    from physgen_ros.inference.pipeline import ReconstructorConfig
    from physgen_ros.nodes.parameters import PARAMETERS, configure_reconstructor

    def configured(value: int) -> int | None:
        rec = SimpleNamespace(cfg=ReconstructorConfig())
        configure_reconstructor(rec, {**PARAMETERS, "fusion_fill_min_views": value})
        return rec.cfg.fusion.fill_min_views

    assert configured(PARAMETERS["fusion_fill_min_views"]) == 2
    assert configured(1) == 1 and configured(0) is None
    with pytest.raises(ValueError, match="fusion_fill_min_views"):
        configured(-1)
