"""Flow transformer: stream combinations, zero-init guarantees, CFG helpers, configs, errors."""

import json
from dataclasses import replace

import pytest
import torch

from physgen_ros.models.flow import (
    FlowTransformer,
    TimestepEmbedder,
    guided_velocity,
    load_image_stream_state,
    widen_lifted_inputs,
)
from physgen_ros.models.flow_condition import (
    FlowCondition,
    cat_conditions,
    drop_condition,
    null_condition,
)
from physgen_ros.models.flow_config import FLOW_PRESETS, FlowConfig, flow_tiny, with_ablation
from physgen_ros.models.flow_matching import estimate_x0, flow_loss, training_pair

N = 2
ABLATIONS = ["full", "vision_only", "no_touch", "contact_only", "distance_only"]


def _inputs(cfg, n=N, seed=0):
    g = torch.Generator().manual_seed(seed)
    c = cfg.image.canvas
    return dict(
        image=torch.rand(n, 3, c, c, generator=g),
        object_mask=(torch.rand(n, 1, c, c, generator=g) > 0.3).float(),
        hand_mask=(torch.rand(n, 1, c, c, generator=g) > 0.7).float(),
        hand_latent=torch.randn(n, 8, 16, 16, 16, generator=g),
        touch=torch.cat([(torch.rand(n, 1, 64, 64, 64, generator=g) > 0.999).float(),
                         3 * torch.rand(n, 1, 64, 64, 64, generator=g)], dim=1),
    )


def _x_t(n=N, seed=1):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(n, 8, 16, 16, 16, generator=g), torch.rand(n, generator=g)


def _model(cfg=None, seed=0):
    torch.manual_seed(seed)
    return FlowTransformer(cfg or flow_tiny())


def _wake(model, seed=3, hand=False):
    """Randomise the zero-initialised layers (adaLN, output; hand branch if ``hand``)."""
    g = torch.Generator().manual_seed(seed)
    layers = [b.modulation[1] for b in model.blocks] + [model.out_layer]
    if hand:
        layers += [b.hand_attn.proj for b in model.blocks]
        if model.hand_encoder.fuse_conv is not None:
            layers.append(model.hand_encoder.fuse_conv)
    with torch.no_grad():
        for layer in layers:
            layer.weight.normal_(std=0.05, generator=g)
            layer.bias.normal_(std=0.05, generator=g)
    return model


def _drop(inputs, *keys):
    return {k: (None if k in keys else v) for k, v in inputs.items()}


@pytest.mark.parametrize("streams", ["image", "image+hand", "image+hand+touch"])
def test_forward_backward_every_stream_combination(streams):
    model = _wake(_model(), hand=True)
    inputs = _inputs(model.cfg)
    if streams == "image":
        inputs = _drop(inputs, "hand_latent", "touch")
    elif streams == "image+hand":
        inputs = _drop(inputs, "touch")
    cond = model.encode(**inputs)
    assert (cond.hand is None) == (streams == "image")
    x0 = torch.randn(N, 8, 16, 16, 16)
    x_t, t, target, _ = training_pair(x0, torch.Generator().manual_seed(0))
    v = model(x_t, t, cond)
    assert v.shape == x_t.shape
    flow_loss(v, target).backward()
    grads = {n: p.grad for n, p in model.named_parameters()}
    assert all(g is None or torch.isfinite(g).all() for g in grads.values())
    assert grads["image_encoder.backbone.stem.body.0.weight"].abs().sum() > 0
    hand_grad = grads["hand_encoder.embed.weight"]
    touch_grad = grads["hand_encoder.touch_encoder.body.0.weight"]
    assert (hand_grad is not None) == (streams != "image")
    assert (touch_grad is not None) == (streams == "image+hand+touch")


@pytest.mark.parametrize("ablation", ABLATIONS)
def test_every_ablation_runs_on_the_full_inputs(ablation):
    cfg = with_ablation(flow_tiny(), ablation)
    model = _model(cfg)
    cond = model.encode(**_inputs(cfg))
    assert (cond.hand is None) == (ablation == "vision_only")
    assert (model.hand_encoder is None) == (ablation == "vision_only")
    if model.hand_encoder is not None:
        assert (model.hand_encoder.touch_encoder is None) == (ablation == "no_touch")
    x_t, t = _x_t()
    v = model(x_t, t, cond)
    assert v.shape == x_t.shape
    v.square().sum().backward()
    assert model.out_layer.weight.grad is not None


def test_output_is_exactly_zero_at_init():
    model = _model()
    x_t, t = _x_t()
    v = model(x_t, t, model.encode(**_inputs(model.cfg)))
    assert torch.equal(v, torch.zeros_like(v))


def test_hand_branch_changes_nothing_at_init():
    model = _wake(_model())  # adaLN and output live, hand branch still zero-initialised
    inputs = _inputs(model.cfg)
    x_t, t = _x_t()
    v_image = model(x_t, t, model.encode(**_drop(inputs, "hand_latent", "touch")))
    v_full = model(x_t, t, model.encode(**inputs))
    assert v_image.abs().max() > 0
    assert torch.equal(v_full, v_image)
    _wake(model, hand=True)
    assert not torch.equal(model(x_t, t, model.encode(**inputs)), v_image)


def test_image_only_checkpoint_loads_into_a_hand_model_unchanged():
    pretrained = _wake(_model(with_ablation(flow_tiny(), "vision_only"), seed=1), seed=4)
    finetune = _model(seed=2)
    load_image_stream_state(finetune, pretrained.state_dict())
    inputs = _inputs(finetune.cfg)
    x_t, t = _x_t()
    v_pre = pretrained(x_t, t, pretrained.encode(**inputs))
    v_fine = finetune(x_t, t, finetune.encode(**inputs))
    assert torch.equal(v_fine, v_pre)
    bad = dict(pretrained.state_dict())
    del bad["out_layer.weight"]
    with pytest.raises(ValueError, match=r"out_layer\.weight"):
        load_image_stream_state(finetune, bad)


def _lifted(n=N, seed=5):
    g = torch.Generator().manual_seed(seed)
    cls = torch.randint(0, 5, (n, 1, 64, 64, 64), generator=g)
    return torch.cat([(cls == k).float() for k in range(4)], dim=1)  # one-hot or none


def test_the_lifted_stream_leaves_the_paper_model_unchanged_at_init():
    paper = _wake(_model(seed=1), seed=4, hand=True)
    lifted = _model(replace(flow_tiny(), lifted=True), seed=2)
    load_image_stream_state(lifted, paper.state_dict())  # the lifted encoder keeps its init
    inputs = _inputs(paper.cfg)
    x_t, t = _x_t()
    v_paper = paper(x_t, t, paper.encode(**inputs))
    cond = lifted.encode(**inputs, lifted=_lifted())
    assert cond.lifted.shape == (N, lifted.cfg.num_tokens, lifted.cfg.width)
    assert torch.equal(lifted(x_t, t, cond), v_paper)
    # ... and is connected: a trained projection changes the output, per sample
    with torch.no_grad():
        lifted.lifted_encoder.proj.weight.normal_(std=0.05)
    v = lifted(x_t, t, lifted.encode(**inputs, lifted=_lifted()))
    assert not torch.equal(v, v_paper)
    v.square().sum().backward()
    assert lifted.lifted_encoder.body.body[0].weight.grad.abs().sum() > 0
    # the null condition drops it with the image; the paper model ignores it
    assert torch.equal(null_condition(cond).lifted, torch.zeros_like(cond.lifted))
    assert paper.encode(**inputs, lifted=_lifted()).lifted is None
    with pytest.raises(ValueError, match="pass lifted"):
        lifted.encode(**inputs)
    with pytest.raises(ValueError, match="lifted evidence must be"):
        lifted.encode(**inputs, lifted=torch.zeros(N, 3, 64, 64, 64))


def test_the_depth_prior_channel_starts_at_zero_weight_on_a_four_channel_model():
    # as for model 0.8.0: a trained four-channel lifted model widened to read the depth prior
    # computes exactly what it did, whatever the fifth channel holds, and the new weights learn
    four = _wake(_model(replace(flow_tiny(), lifted=True), seed=1), seed=4, hand=True)
    with torch.no_grad():
        for p in four.lifted_encoder.parameters():
            p.normal_(std=0.05)
    five = _model(replace(flow_tiny(), lifted=True, lifted_depth_prior=True), seed=2)
    assert five.lifted_encoder.in_channels == 5 and five.cfg.lifted_in_channels == 5
    load_image_stream_state(five, widen_lifted_inputs(five, four.state_dict()))
    inputs = _inputs(four.cfg)
    x_t, t = _x_t()
    lifted4 = _lifted()
    band = (torch.rand(N, 1, 64, 64, 64, generator=torch.Generator().manual_seed(9)) > 0.5)
    v4 = four(x_t, t, four.encode(**inputs, lifted=lifted4))
    v5 = five(x_t, t, five.encode(**inputs, lifted=torch.cat([lifted4, band.float()], 1)))
    assert torch.equal(v5, v4)
    v5.square().sum().backward()
    assert five.lifted_encoder.body.body[0].weight.grad[:, 4].abs().sum() > 0
    # a five-channel state cannot start a four-channel model; other states pass unchanged
    with pytest.raises(ValueError, match="depth-prior model cannot start"):
        widen_lifted_inputs(four, five.state_dict())
    same = four.state_dict()
    assert widen_lifted_inputs(four, same) is same


def test_batch_samples_are_independent():
    model = _wake(_model(), hand=True)
    inputs = _inputs(model.cfg)
    x_t, t = _x_t()
    v = model(x_t, t, model.encode(**inputs))
    one = {k: v_[:1] for k, v_ in inputs.items()}
    v0 = model(x_t[:1], t[:1], model.encode(**one))
    torch.testing.assert_close(v[:1], v0, rtol=1e-5, atol=1e-6)


def test_mask_bias_reaches_the_cross_attention():
    model = _wake(_model())
    inputs = _drop(_inputs(model.cfg), "hand_latent", "touch")
    x_t, t = _x_t()
    cond = model.encode(**inputs)
    flat = FlowCondition(cond.image, torch.zeros_like(cond.image_bias))
    assert not torch.allclose(model(x_t, t, cond), model(x_t, t, flat))


def test_null_and_dropped_conditions():
    model = _model()
    cond = model.encode(**_inputs(model.cfg))
    null = null_condition(cond)
    assert torch.equal(null.image, torch.zeros_like(cond.image))
    assert torch.equal(null.image_bias, torch.zeros_like(cond.image_bias))
    assert torch.equal(null.hand, torch.zeros_like(cond.hand))
    assert torch.equal(null_condition(cond, keep_hand=True).hand, cond.hand)
    g = torch.Generator
    assert torch.equal(drop_condition(cond, g().manual_seed(0), p=0.0).image, cond.image)
    assert torch.equal(drop_condition(cond, g().manual_seed(0), p=1.0).image, null.image)
    big = FlowCondition(torch.ones(4000, 3, 2), torch.ones(4000, 3), torch.ones(4000, 5, 2))
    a = drop_condition(big, g().manual_seed(9))
    b = drop_condition(big, g().manual_seed(9))
    assert torch.equal(a.image, b.image) and torch.equal(a.hand, b.hand)
    dropped = a.image[:, 0, 0] == 0
    assert abs(dropped.float().mean().item() - 0.1) < 0.02
    assert torch.equal(a.hand[:, 0, 0] == 0, dropped)  # image and hand drop together
    assert torch.equal(a.image_bias[:, 0] == 0, dropped)
    kept_hand = drop_condition(big, g().manual_seed(9), keep_hand=True)
    assert torch.equal(kept_hand.hand, big.hand)
    with pytest.raises(ValueError, match="probability"):
        drop_condition(big, g().manual_seed(0), p=1.5)


def test_guided_velocity_matches_separate_calls():
    model = _wake(_model(), hand=True)
    cond = model.encode(**_inputs(model.cfg))
    uncond = null_condition(cond)
    x_t, t = _x_t()
    v_c, v_u = model(x_t, t, cond), model(x_t, t, uncond)
    torch.testing.assert_close(guided_velocity(model, x_t, t, cond, uncond, 5.0),
                               6.0 * v_c - 5.0 * v_u, rtol=1e-4, atol=1e-5)
    assert torch.equal(guided_velocity(model, x_t, 0.5, cond, uncond, 0.0),
                       model(x_t, 0.5, cond))
    with pytest.raises(ValueError, match="hand tokens"):
        cat_conditions(cond, FlowCondition(cond.image, cond.image_bias))


def test_clean_estimate_from_the_model_output_has_the_latent_shape():
    model = _wake(_model(), hand=True)
    x_t, t = _x_t()
    v = model(x_t, t, model.encode(**_inputs(model.cfg)))
    assert estimate_x0(x_t, v, t).shape == x_t.shape


def test_time_is_rescaled_before_the_embedding():
    torch.manual_seed(0)
    scaled = TimestepEmbedder(16, 256, 1000.0)
    plain = TimestepEmbedder(16, 256, 1.0)
    plain.load_state_dict(scaled.state_dict())
    t = torch.tensor([0.0, 0.25, 1.0])
    torch.testing.assert_close(scaled(t), plain(1000.0 * t))
    assert FlowConfig().time_scale == 1000.0 and FlowConfig().time_embed_dim == 256


def test_same_seed_same_model():
    inputs = _inputs(flow_tiny())
    x_t, t = _x_t()
    outs = []
    for _ in range(2):
        model = _wake(_model(seed=11), hand=True)
        outs.append(model(x_t, t, model.encode(**inputs)))
    assert torch.equal(outs[0], outs[1])


def test_config_round_trip_and_unknown_keys():
    for name, make in FLOW_PRESETS.items():
        cfg = make()
        d = json.loads(json.dumps(cfg.to_dict()))
        assert FlowConfig.from_dict(d) == cfg, name
    assert flow_tiny().num_tokens == 64 and FLOW_PRESETS["small"]().num_tokens == 512
    with pytest.raises(ValueError, match="unknown FlowConfig keys"):
        FlowConfig.from_dict({"widht": 3})
    with pytest.raises(ValueError, match="unknown ImageEncoderConfig keys"):
        FlowConfig.from_dict({"image": {"canvass": 64}})
    with pytest.raises(ValueError, match="unknown HandTouchConfig keys"):
        FlowConfig.from_dict({"hand": {"touchh": "both"}})
    with pytest.raises(ValueError, match="unknown ablation"):
        with_ablation(flow_tiny(), "no_vision")
    with pytest.raises(ValueError, match="divisible"):
        replace(flow_tiny(), patch_size=3)


def test_small_preset_builds_with_512_latent_tokens():
    model = _model(FLOW_PRESETS["small"]())
    assert model.pos.shape == (512, model.cfg.width)
    assert model.image_encoder.num_tokens == 1 + 256 + 64
    assert model.hand_encoder.num_tokens == 512


def test_dinov2_backbone_keeps_its_weights(fake_dinov2):
    path, state = fake_dinov2
    cfg = replace(flow_tiny(), image=replace(flow_tiny().image, dinov2_weights=str(path),
                                             dinov2_resolution=56))
    model = _model(cfg)
    assert torch.equal(model.image_encoder.backbone.blocks[0].attn.qkv.weight,
                       state["blocks.0.attn.qkv.weight"])
    model.train()
    assert not model.image_encoder.backbone.training
    x_t, t = _x_t()
    assert model(x_t, t, model.encode(**_inputs(cfg))).shape == x_t.shape


def test_wrong_shapes_raise():
    model = _model()
    inputs = _inputs(model.cfg)
    cond = model.encode(**inputs)
    x_t, t = _x_t()
    with pytest.raises(ValueError, match="x_t must be"):
        model(x_t[:, :4], t, cond)
    with pytest.raises(ValueError, match="t must be"):
        model(x_t, t[:1], cond)
    with pytest.raises(ValueError, match="condition batch"):
        model(x_t[:1], t[:1], cond)
    with pytest.raises(ValueError, match="image must be"):
        model.encode(**(inputs | {"image": inputs["image"][:, :1]}))
    with pytest.raises(ValueError, match="hand_latent must be"):
        model.encode(**(inputs | {"hand_latent": torch.zeros(N, 8, 8, 8, 8)}))
    with pytest.raises(ValueError, match="hand_latent batch"):
        model.encode(**(inputs | {"hand_latent": inputs["hand_latent"][:1]}))
    with pytest.raises(ValueError, match="touch must be"):
        model.encode(**(inputs | {"touch": torch.zeros(N, 2, 32, 32, 32)}))
    vision = _model(with_ablation(flow_tiny(), "vision_only"))
    with pytest.raises(ValueError, match="without a hand stream"):
        vision(x_t, t, cond)


def test_the_null_rows_shortcut_gives_the_velocity_of_the_full_computation():
    # issue 15: with every context token zero, a cross-attention's output is its projected
    # value bias for every query, so FlowBlock skips it for null_condition's rows. The
    # velocity must be the full computation's; random biases make the constant non-trivial.
    from physgen_ros.bench.benchmark import flop_counter

    model = _wake(_model(), hand=True)
    g = torch.Generator().manual_seed(5)
    with torch.no_grad():
        for block in model.blocks:
            for attn in (block.image_attn, block.hand_attn):
                for layer in (attn.q, attn.kv, attn.proj):
                    layer.bias.normal_(std=0.3, generator=g)
        # under no_grad as in the sampler (torch's module tracker, which the FLOP counter
        # uses, cannot hook a slice taken under no_grad of a tensor that requires grad)
        cond = model.encode(**_inputs(model.cfg))
    uncond = null_condition(cond)
    assert (uncond.null_image_from, uncond.null_hand_from) == (0, 0)
    both = cat_conditions(cond, uncond)
    assert (both.null_image_from, both.null_hand_from) == (N, N)
    assert null_condition(cond, keep_hand=True).null_hand_from is None  # its hand is live
    full = replace(both, null_image_from=None, null_hand_from=None)
    x_t, t = _x_t()
    x2, t2 = torch.cat([x_t, x_t]), torch.cat([t, t])
    with torch.no_grad():
        with flop_counter() as fast_count:
            fast = model(x2, t2, both)
        with flop_counter() as full_count:
            reference = model(x2, t2, full)
        torch.testing.assert_close(fast, reference, rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(model(x_t, t, uncond),
                                   model(x_t, t, replace(uncond, null_image_from=None,
                                                          null_hand_from=None)),
                                   rtol=1e-5, atol=1e-6)
    # what was skipped: the null rows' q, kv and output projections and their attention
    cfg, w = model.cfg, model.cfg.width
    li, lh, lq = cond.image.shape[1], cond.hand.shape[1], x_t[0].numel() // (
        cfg.latent_channels * cfg.patch_size**3)
    ci, ch = cond.image.shape[2], cond.hand.shape[2]
    per_row = sum(2 * (2 * lq * w * w + lk * c * 2 * w) + 4 * lq * lk * w
                  for lk, c in ((li, ci), (lh, ch)))
    skipped = full_count.get_total_flops() - fast_count.get_total_flops()
    # less what the shortcut itself costs: one projection of the value bias per
    # cross-attention (two a block)
    assert skipped == N * cfg.depth * per_row - cfg.depth * 2 * (2 * w * w)
    # a null block in the middle of a batch is computed like any other row
    assert cat_conditions(uncond, cond).null_image_from is None


def test_the_kv_cache_gives_the_same_velocities_for_fewer_flops():
    from physgen_ros.bench.benchmark import flop_counter

    model = _wake(_model(), hand=True)
    with torch.no_grad():
        cond = model.encode(**_inputs(model.cfg))
        cached = model.with_kv_cache(cond)
        uncond = null_condition(cond)
        x_t, t = _x_t()
        with flop_counter() as plain_count:
            plain = guided_velocity(model, x_t, t, cond, uncond, 5.0)
        with flop_counter() as cached_count:
            fast = guided_velocity(model, x_t, t, cached, null_condition(cached), 5.0)
        torch.testing.assert_close(fast, plain, rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(model(x_t, t, cached), model(x_t, t, cond),
                                   rtol=1e-5, atol=1e-6)
    w, depth = model.cfg.width, model.cfg.depth
    (li, ci), (lh, ch) = cond.image.shape[1:], cond.hand.shape[1:]
    kv = 2 * N * depth * (li * ci + lh * ch) * 2 * w  # the live rows' K/V projections
    assert plain_count.get_total_flops() - cached_count.get_total_flops() == kv
    with pytest.raises(ValueError, match="null rows"):
        model.with_kv_cache(uncond)
