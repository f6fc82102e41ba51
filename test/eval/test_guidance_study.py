"""The guidance study's setting parser and one tiny run (untrained tiny models)."""

from dataclasses import replace

import pytest

from physgen_ros.eval.guidance_study import parse_setting, run_study
from physgen_ros.inference.pipeline import Reconstructor, ReconstructorConfig
from physgen_ros.inference.sampler_config import SamplerConfig
from physgen_ros.models.flow import FlowTransformer
from physgen_ros.models.flow_config import flow_tiny
from physgen_ros.models.vae import StructureVAE, vae_tiny


def test_parse_setting_replaces_guidance_fields():
    base = SamplerConfig()
    name, cfg = parse_setting("late=start_step:15,interval:2,eta:0.03,refine:1,steps:12", base)
    assert name == "late"
    assert cfg.guidance.start_step == 15 and cfg.guidance.interval == 2
    assert cfg.guidance.eta == pytest.approx(0.03) and cfg.refine.enabled and cfg.steps == 12
    assert cfg.guidance.rho == base.guidance.rho  # untouched fields keep the base's
    _, heun = parse_setting("h=solver:heun,steps:8,decoder:distilled", base)
    assert heun.solver == "heun" and heun.steps == 8 and heun.guidance.decoder == "distilled"
    _, cfg3 = parse_setting("c=cfg_strength:3,time_shift:2", base)
    assert cfg3.cfg_strength == 3.0 and cfg3.time_shift == 2.0
    assert cfg3.guidance == base.guidance  # sampler fields, not guidance ones
    for bad in ("noequals", "x=", "x=bogus:1", "x=solver:rk4", "x=decoder:tiny"):
        with pytest.raises((ValueError, TypeError)):
            parse_setting(bad, base)


def test_run_study_reports_every_setting(grasp_sample):
    hand, sensors, arrays, meta = grasp_sample
    fast = SamplerConfig(steps=3)
    rec = Reconstructor(
        StructureVAE(vae_tiny()),
        FlowTransformer(flow_tiny()),
        hand,
        sensors,
        ReconstructorConfig(sampler=fast),
    )
    settings = {
        "off": replace(fast, guidance=replace(fast.guidance, enabled=False)),
        "on": replace(fast, guidance=replace(fast.guidance, start_step=0)),
    }
    out = run_study(rec, [(arrays, meta)], settings)
    assert set(out) == {"off", "on"}
    for res in out.values():
        (row,) = res["rows"]
        assert row["interpenetration_cm3"] >= 0 and row["cd"] > 0
        assert res["mean"]["energy"] == pytest.approx(row["energy"])
