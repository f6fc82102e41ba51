"""Issue 29's variants: each builds the model with exactly the streams it names, all four
start from one model (the image stream of ``init_from``, ``init_streams: image``), and a
model with a stream removed never reads that input."""

import pytest
import torch

from physgen_ros.models.checkpoint import save_checkpoint
from physgen_ros.models.flow import FlowTransformer
from physgen_ros.models.vae import StructureVAE, vae_tiny
from physgen_ros.train.ablation_variants import CONFIG, VARIANTS, variant_overrides
from physgen_ros.train.flow import build_flow_model
from physgen_ros.train.flow_config import load_flow_config
from physgen_ros.train.trainer import param_groups

TINY = ["model.preset=tiny", "model.patch_size=2", "model.hand.patch_size=2"]
# variant → (hand stream, touch encoder, lifted stream)
STREAMS = {"full": (True, True, True), "no_touch": (True, False, True),
           "vision_only": (False, False, True), "paper": (True, True, False)}


def _streams(model: FlowTransformer) -> tuple[bool, bool, bool]:
    hand = model.hand_encoder is not None
    touch = hand and model.hand_encoder.touch_encoder is not None
    return hand, touch, model.lifted_encoder is not None


@pytest.mark.parametrize("name", sorted(VARIANTS))
def test_each_variants_config_builds_exactly_the_streams_it_names(name):
    cfg = load_flow_config(CONFIG, variant_overrides(name))
    assert cfg.out == f"runs/flow_ablation_{name}" and cfg.init_streams == "image"
    assert cfg.schedule.steps >= 1500  # issue 29's budget
    model = FlowTransformer(cfg.model.build(64, 8, cfg.model_ablation))  # the shipped VAE's
    assert _streams(model) == STREAMS[name]
    # the recipe's optimiser builds for it: every parameter trained, the hand stream's
    # (where there is one) at the recipe's scale
    groups = param_groups(model, cfg.optim)
    assert sum(len(g["params"]) for g in groups) == len(list(model.parameters()))
    assert [g["lr_scale"] for g in groups] == ([1.0, 5.0] if STREAMS[name][0] else [1.0])
    with pytest.raises(ValueError, match="unknown variant"):
        variant_overrides("no_vision")


@pytest.fixture(scope="module")
def started(tmp_path_factory):
    """Every variant built (tiny) from one random full-stream model."""
    torch.manual_seed(0)
    vae = StructureVAE(vae_tiny())
    spec = load_flow_config(CONFIG, TINY).model
    init = FlowTransformer(spec.build(vae.cfg.resolution, vae.cfg.latent_channels, "full"))
    with torch.no_grad():  # every weight non-zero, the zero-initialised ones included
        for p in init.parameters():
            p.normal_(std=0.05)
    folder = save_checkpoint(tmp_path_factory.mktemp("init") / "flow", init)
    models = {}
    for name in VARIANTS:
        cfg = load_flow_config(CONFIG, [*variant_overrides(name), *TINY, f"init_from={folder}"])
        models[name] = build_flow_model(cfg, vae).eval()
    return init, models


def _inputs(model: FlowTransformer, seed: int) -> dict:
    g = torch.Generator().manual_seed(seed)
    c, r = model.cfg.image.canvas, model.cfg.latent_resolution
    t = model.cfg.hand.touch_resolution
    return dict(
        image=torch.rand(1, 3, c, c, generator=g),
        object_mask=(torch.rand(1, 1, c, c, generator=g) > 0.3).float(),
        hand_mask=(torch.rand(1, 1, c, c, generator=g) > 0.7).float(),
        hand_latent=torch.randn(1, model.cfg.latent_channels, r, r, r, generator=g),
        touch=torch.cat([(torch.rand(1, 1, t, t, t, generator=g) > 0.99).float(),
                         torch.rand(1, 1, t, t, t, generator=g)], dim=1),
        lifted=(torch.rand(1, 5, t, t, t, generator=g) > 0.5).float(),
    )


def _velocity(model: FlowTransformer, inputs: dict) -> torch.Tensor:
    g = torch.Generator().manual_seed(9)
    r, ch = model.cfg.latent_resolution, model.cfg.latent_channels
    x_t, t = torch.randn(1, ch, r, r, r, generator=g), torch.full((1,), 0.5)
    lifted = inputs["lifted"] if model.lifted_encoder is not None else None
    with torch.no_grad():
        return model(x_t, t, model.encode(**{**inputs, "lifted": lifted}))


def test_every_variant_starts_from_the_one_models_image_stream(started):
    init, models = started
    ref = init.state_dict()
    for name, model in models.items():
        state = model.state_dict()
        image_keys = [k for k in state if k.startswith(("image_encoder.", "blocks.0.attn."))]
        assert image_keys and all(torch.equal(state[k], ref[k]) for k in image_keys), name
        if model.hand_encoder is not None:  # the hand stream at its (zero) init, not init's
            assert all((state[k] == 0).all() for k in state if ".hand_attn.proj." in k), name
    # with the hand stream at zero, the three lifted variants compute one function
    inputs = _inputs(models["full"], 1)
    v = _velocity(models["full"], inputs)
    for name in ("no_touch", "vision_only"):
        torch.testing.assert_close(_velocity(models[name], inputs), v, rtol=0, atol=0)


def test_a_model_with_a_stream_removed_never_reads_that_input(started):
    _, models = started
    woken = {}
    for name, model in models.items():
        m = FlowTransformer(model.cfg)
        m.load_state_dict(model.state_dict())
        with torch.no_grad():  # as if trained: the hand stream reads its inputs
            for k, p in m.named_parameters():
                if k.startswith("hand_encoder.") or ".hand_attn." in k:
                    p.normal_(std=0.05)
        woken[name] = m.eval()
    a, b = _inputs(woken["full"], 1), _inputs(woken["full"], 2)
    other_touch = {**a, "touch": b["touch"]}
    other_hand = {**a, "touch": b["touch"], "hand_latent": b["hand_latent"]}
    assert not torch.equal(_velocity(woken["full"], a), _velocity(woken["full"], other_touch))
    assert torch.equal(_velocity(woken["no_touch"], a), _velocity(woken["no_touch"], other_touch))
    assert not torch.equal(_velocity(woken["no_touch"], a),
                           _velocity(woken["no_touch"], other_hand))
    assert torch.equal(_velocity(woken["vision_only"], a),
                       _velocity(woken["vision_only"], other_hand))
    other_lifted = {**a, "lifted": b["lifted"]}
    assert torch.equal(_velocity(woken["paper"], a), _velocity(woken["paper"], other_lifted))
    assert not torch.equal(_velocity(woken["full"], a), _velocity(woken["full"], other_lifted))
