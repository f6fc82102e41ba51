"""Flow training: latent sidecars, examples, the objective's physics terms, pretrain → finetune,
reflow pairs."""

import json

import numpy as np
import pytest
import torch

from physgen_ros.data.storage import ShardedDataset, shard_paths, write_shard
from physgen_ros.geometry.camera import Intrinsics
from physgen_ros.geometry.grid import GridPlacement
from physgen_ros.geometry.lifted import lifted_evidence
from physgen_ros.hand.model import HandModel
from physgen_ros.inference.sampler import sample
from physgen_ros.inference.sampler_config import GuidanceConfig, SamplerConfig
from physgen_ros.models.checkpoint import load_checkpoint, save_checkpoint
from physgen_ros.models.flow_matching import training_pair
from physgen_ros.models.precision import autocast, resolve_precision
from physgen_ros.models.vae import StructureVAE, VAEConfig
from physgen_ros.train.config import load_config
from physgen_ros.train.flow import (
    FlowObjective,
    build_flow_model,
    main,
    ni_weight,
    validate_checkpoint,
)
from physgen_ros.train.flow_config import FlowTrainConfig
from physgen_ros.train.flow_data import FlowExamples
from physgen_ros.train.latents import (
    check_latents,
    encode_latents,
    metadata_digest,
    read_latents_header,
    same_encoder,
    vae_fingerprint,
)
from physgen_ros.train.loader_latents import SampleEncoder
from physgen_ros.train.reflow import evenly_spread, pairs_main, teacher_latents
from physgen_ros.train.reflow_pairs import ReflowPairs, pair_noise, pair_seed

CANVAS = 64  # stored canvas; the tiny model's is 32 (pooled ×2)
PLACEMENT = GridPlacement(center=(0.0, 0.0, 0.4), half_extent=0.1)
INTRINSICS = Intrinsics.from_fov(80, 60, 60.0)  # the raw render's camera (lifted evidence)


def _write_dataset(root, shapes, kind, n, seed, per_shard=2, joints=None):
    """``n`` samples of ``kind`` in shards of ``per_shard``: a sphere object; for grasps a box
    "hand" through its +x side and 3 contacts on the sphere surface (and ``joints``, the
    stored joint angles, where given)."""
    sphere_sdf, box_sdf = shapes
    rng = np.random.default_rng(seed)
    samples = []
    for i in range(n):
        c, r = rng.uniform(-0.15, 0.15, 3), rng.uniform(0.3, 0.45)
        arrays = {
            "object_sdf": sphere_sdf(c, r).astype(np.float16),
            "cond_image": rng.integers(0, 256, (CANVAS, CANVAS, 3), dtype=np.uint8),
            "cond_object_mask": (rng.random((CANVAS, CANVAS)) < 0.6).astype(np.uint8),
            "cond_hand_mask": np.zeros((CANVAS, CANVAS), np.uint8),
            "object_mask": np.zeros((60, 80), np.uint8),
            "hand_mask": np.zeros((60, 80), np.uint8),
        }
        arrays["object_mask"][20:40, 25:50] = 1
        if kind == "grasp":
            arrays["hand_mask"][28:32, 20:60] = 1  # a finger across the object
            arrays["object_mask"][28:32] = 0
            arrays["hand_sdf"] = box_sdf(c + (r, 0.0, 0.0), (0.2, 0.1, 0.1)).astype(np.float16)
            arrays["cond_hand_mask"] = (rng.random((CANVAS, CANVAS)) < 0.2).astype(np.uint8)
            dirs = rng.normal(size=(3, 3))
            dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
            arrays["contact_points"] = PLACEMENT.normalized_to_metric(c + r * dirs).astype(
                np.float32
            )
        meta = {"kind": kind, "id": i, "placement": PLACEMENT.to_dict(),
                "intrinsics": {**INTRINSICS.__dict__, "distortion": []}}
        if kind == "grasp":  # the views of a shard are one grasp seen from two viewpoints
            yaw = np.deg2rad(40.0 * (i % per_shard))
            c_, s_ = np.cos(yaw), np.sin(yaw)
            pose = np.eye(4)
            pose[:3, :3] = [[c_, 0, s_], [0, 1, 0], [-s_, 0, c_]]
            pose[:3, 3] = (0.0, 0.0, 0.4)
            meta.update(object={"instance_id": f"sphere-{i // per_shard}"}, grasp_index=0,
                        camera_T_root=pose.tolist())
            if joints is not None:
                meta["joints"] = dict(joints)
        samples.append((arrays, meta))
    for s in range(0, n, per_shard):
        write_shard(root, s // per_shard, samples[s : s + per_shard])
    return root


def _tiny_vae(seed, out_bias=None):
    torch.manual_seed(seed)
    vae = StructureVAE(
        VAEConfig(resolution=16, channels=(2, 4, 4), blocks=(0, 0, 1), middle_blocks=0)
    )
    if out_bias is not None:  # decoder output ≡ out_bias everywhere
        with torch.no_grad():
            vae.decoder.out.weight.zero_()
            vae.decoder.out.bias.fill_(out_bias)
    return vae


@pytest.fixture(scope="module")
def world(tmp_path_factory, shapes):
    """Pretrain + grasp train/val folders, a tiny VAE checkpoint, and their latents."""
    base = tmp_path_factory.mktemp("flow")
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    hand = HandModel.from_description("icub_left_hand_mk3")
    joints = dict(zip(hand.joint_names, ((hand.lower + hand.upper) / 2).tolist(), strict=True))
    folders = {
        "pre": _write_dataset(base / "pre", shapes, "pretrain", 4, 0),
        "grasp": _write_dataset(base / "grasp", shapes, "grasp", 4, 1, joints=joints),
        "grasp_val": _write_dataset(base / "grasp_val", shapes, "grasp", 2, 2, joints=joints),
    }
    vae_dir = save_checkpoint(base / "vae", _tiny_vae(0))
    for name, folder in folders.items():
        encode_latents(folder, base / f"{name}_lat", vae_dir, batch_size=3, progress=False)
    torch.set_num_threads(threads)
    return {"base": base, "vae": vae_dir, "hand": hand, **folders}


def _cfg(world, tmp_path, stage, *overrides):
    train, val = ("pre", "pre") if stage == "pretrain" else ("grasp", "grasp_val")
    b = world["base"]
    base = [
        f"out={tmp_path / stage}",
        f"stage={stage}",
        f"vae={world['vae']}",
        f"data.train=[{world[train]}]",
        f"data.train_latents=[{b / (train + '_lat')}]",
        f"data.val=[{world[val]}]",
        f"data.val_latents=[{b / (val + '_lat')}]",
        "data.batch_size=2",
        "data.val_examples=2",
        "model.preset=tiny",
        "model.patch_size=2",
        "model.hand.patch_size=2",
        "optim.lr=1e-3",
        "optim.ema_decay=0.9",
        "schedule.steps=3",
        "schedule.warmup=0",
        "schedule.log_every=1",
        "schedule.save_every=0",
        "schedule.val_every=0",
        "loss.ni_warmup=2",
    ]
    return load_config(FlowTrainConfig, None, [*base, *overrides])


def _batch(ds, idx):
    items = [ds[i] for i in idx]
    return {k: torch.stack([it[k] for it in items]) for k in items[0]}


# ---------------------------------------------------------------------------- latents


def test_latents_are_posterior_means_and_resume(world):
    vae, _ = load_checkpoint(world["vae"], expected_kind="structure_vae")
    lat = check_latents(
        world["base"] / "grasp_lat", ShardedDataset(world["grasp"]), vae_fingerprint(world["vae"])
    )
    arrays, _ = lat[1]
    assert set(arrays) == {"object_latent", "hand_latent"}
    assert arrays["object_latent"].dtype == np.float16
    src = ShardedDataset(world["grasp"])[1][0]["object_sdf"].astype(np.float32)
    x = torch.nn.functional.avg_pool3d(torch.from_numpy(src)[None, None], 4)  # 64³ → 16³
    # in the precision the encoder ran in (auto: bf16 on a CPU that does bf16 faster)
    with torch.no_grad(), autocast(resolve_precision("auto", x.device), x.device):
        want = vae.encode(x, sample=False)[1][0].float().numpy()
    assert arrays["object_latent"].shape == (8, 4, 4, 4)
    np.testing.assert_allclose(
        arrays["object_latent"].astype(np.float32), want, rtol=2e-3, atol=2e-3
    )
    header = read_latents_header(world["base"] / "grasp_lat")
    assert header["vae"]["sha256"] == vae_fingerprint(world["vae"])["sha256"]
    stats = json.loads((world["base"] / "grasp_lat" / "latent_stats.json").read_text())
    assert stats["hand_latent"]["count"] == 4 and len(stats["object_latent"]["channel_std"]) == 8
    # pretrain samples have no hand latent
    assert set(ShardedDataset(world["base"] / "pre_lat")[0][0]) == {"object_latent"}
    # rerun: everything is skipped
    again = encode_latents(
        world["grasp"], world["base"] / "grasp_lat", world["vae"], progress=False
    )
    assert again["encoded_shards"] == 0 and again["skipped_shards"] == 2


def test_stale_or_incomplete_latents_are_refused(world, tmp_path):
    other = save_checkpoint(tmp_path / "vae2", _tiny_vae(1))
    with pytest.raises(ValueError, match="stale latents"):
        encode_latents(world["grasp"], world["base"] / "grasp_lat", other, progress=False)
    with pytest.raises(ValueError, match="stale latents"):
        FlowExamples(
            [world["grasp"]],
            [world["base"] / "grasp_lat"],
            vae_fingerprint(other),
            "finetune",
            16,
            32,
        )
    # an interrupted encode: one shard missing → refused, then finished by a rerun
    lat = tmp_path / "lat"
    encode_latents(world["grasp"], lat, world["vae"], progress=False)
    for p in shard_paths(lat, 1):
        p.unlink()
    vae_id = vae_fingerprint(world["vae"])
    with pytest.raises(ValueError, match="incomplete"):
        FlowExamples([world["grasp"]], [lat], vae_id, "finetune", 16, 32)
    assert encode_latents(world["grasp"], lat, world["vae"], progress=False)["encoded_shards"] == 1
    assert len(FlowExamples([world["grasp"]], [lat], vae_id, "finetune", 16, 32)) == 4
    with pytest.raises(FileNotFoundError, match="encode them first"):
        FlowExamples([world["grasp"]], [tmp_path / "none"], vae_id, "finetune", 16, 32)


def test_latents_stay_valid_for_a_vae_with_the_same_encoder(world, tmp_path):
    # A decoder-only stage changes the weights file, not the encoder: the latents still fit.
    vae, _ = load_checkpoint(world["vae"], expected_kind="structure_vae")
    with torch.no_grad():
        vae.decoder.out.bias.add_(0.01)
    new = save_checkpoint(tmp_path / "vae_dec", vae)
    old_id, new_id = vae_fingerprint(world["vae"]), vae_fingerprint(new)
    assert old_id["sha256"] != new_id["sha256"]
    assert old_id["encoder_sha256"] == new_id["encoder_sha256"]
    lat = world["base"] / "grasp_lat"
    assert len(FlowExamples([world["grasp"]], [lat], new_id, "finetune", 16, 32)) == 4
    # A header written before the encoder digest existed is matched through its checkpoint.
    header = read_latents_header(lat)
    legacy = {k: v for k, v in header["vae"].items() if k != "encoder_sha256"}
    assert same_encoder(legacy, new_id)
    assert not same_encoder({**legacy, "checkpoint": str(tmp_path / "gone")}, new_id)
    # Any change to the encoder makes them stale.
    with torch.no_grad():
        next(vae.encoder.parameters()).add_(0.01)
    changed = save_checkpoint(tmp_path / "vae_enc", vae)
    with pytest.raises(ValueError, match="stale latents"):
        FlowExamples([world["grasp"]], [lat], vae_fingerprint(changed), "finetune", 16, 32)


def test_latents_encoded_in_the_loader_are_the_sidecars(world, tmp_path):
    # data.encode_in_loader: each example encodes its own grids, and gets what the sidecar holds
    vae, vae_id = load_checkpoint(world["vae"], expected_kind="structure_vae")[0], \
        vae_fingerprint(world["vae"])
    side = FlowExamples([world["grasp"]], [world["base"] / "grasp_lat"], vae_id, "finetune",
                        16, 32)
    live = FlowExamples([world["grasp"]], [], vae_id, "finetune", 16, 32,
                        encoder=SampleEncoder(vae))
    assert live.latents is None
    for j in range(len(side)):
        a, b = side[j], live[j]
        assert set(a) == set(b)
        for k in ("x0", "hand_latent"):  # float16 both; only the encoder's batch differs
            torch.testing.assert_close(b[k], a[k], rtol=2e-3, atol=2e-3)
            assert (b[k] == a[k]).float().mean() > 0.9
        torch.testing.assert_close(b["touch"], a["touch"])
    pre = FlowExamples([world["pre"]], [], vae_id, "pretrain", 16, 32, encoder=SampleEncoder(vae))
    assert pre[0]["x0"].shape == (8, 4, 4, 4)  # object-only samples: no hand latent needed
    with pytest.raises(ValueError, match="not both"):
        FlowExamples([world["grasp"]], [world["base"] / "grasp_lat"], vae_id, "finetune", 16, 32,
                     encoder=SampleEncoder(vae))
    # a run that encodes in its loader worker trains on the same examples as one that reads
    # the sidecar: the same losses step by step, and it needs no sidecar on disk
    loader = ["data.encode_in_loader=true", "data.train_latents=[]", "data.val_latents=[]",
              "data.workers=1"]
    a = main(_cfg(world, tmp_path, "finetune", f"out={tmp_path / 'sidecar'}", "data.workers=1"))
    b = main(_cfg(world, tmp_path, "finetune", f"out={tmp_path / 'loader'}", *loader))
    assert b["step"] == a["step"] == 3
    assert b["train"] == pytest.approx(a["train"], rel=1e-2, abs=1e-4)
    assert b["val"] == pytest.approx(a["val"], rel=1e-2, abs=1e-4)
    with pytest.raises(ValueError, match="leave data"):
        _cfg(world, tmp_path, "finetune", "data.encode_in_loader=true")
    assert _cfg(world, tmp_path, "finetune", *loader).data.pairs() == []


# ---------------------------------------------------------------------------- examples


def test_examples_per_stage(world):
    vae_id = vae_fingerprint(world["vae"])
    b = world["base"]
    pre = FlowExamples([world["pre"]], [b / "pre_lat"], vae_id, "pretrain", 16, 32)
    item = pre[0]
    assert set(item) == {"x0", "image", "object_mask", "hand_mask"}
    assert item["x0"].shape == (8, 4, 4, 4) and item["image"].shape == (3, 32, 32)
    ft = FlowExamples([world["grasp"]], [b / "grasp_lat"], vae_id, "finetune", 16, 32)
    item = ft[2]
    assert {"hand_latent", "touch", "hand_sdf"} <= set(item)
    assert item["touch"].shape == (2, 16, 16, 16) and item["hand_sdf"].shape == (1, 16, 16, 16)
    assert item["touch"][0].sum() >= 1 and item["touch"][1].min() == 0  # contacts in the grid
    # I_o = I ⊙ M_o, then pooled 64 → 32
    arrays, _ = ft.sets[0][2]
    full = torch.from_numpy(arrays["cond_image"] / 255.0).float().permute(2, 0, 1)
    visible = full * torch.from_numpy(arrays["cond_object_mask"]).float()
    want = torch.nn.functional.avg_pool2d(visible[None], 2)[0]
    torch.testing.assert_close(item["image"], want)
    with pytest.raises(ValueError, match="not grasp scenes"):
        FlowExamples([world["pre"]], [b / "pre_lat"], vae_id, "finetune", 16, 32)


# ---------------------------------------------------------------------------- objective


def _objective(world, tmp_path, vae, *overrides, stage="finetune"):
    cfg = _cfg(world, tmp_path, stage, *overrides)
    torch.manual_seed(0)
    model = build_flow_model(cfg, vae)
    ds = FlowExamples(
        cfg.data.train,
        cfg.data.train_latents,
        vae_fingerprint(world["vae"]),
        cfg.stage,
        16,
        model.cfg.image.canvas,
    )
    return FlowObjective(model, vae, cfg.loss, cfg.physics), _batch(ds, [0, 1, 2, 3])


def _run(obj, batch, seed=3):
    return obj(batch, generator=torch.Generator().manual_seed(seed))


def test_physics_terms_follow_the_overlap_and_the_switch(world, tmp_path):
    # decoded object ≡ solid (SDF −0.5): inside the hand → L_NI > 0; |S| = 0.5 at contacts
    obj, batch = _objective(world, tmp_path, _tiny_vae(0, out_bias=-0.5), "loss.p_uncond=0")
    loss, terms = _run(obj, batch)
    assert terms["ni"] > 0 and terms["contact"] > 0
    x_t_gen = torch.Generator().manual_seed(3)
    t = torch.sigmoid(1.0 + torch.randn(4, generator=x_t_gen))  # the times training_pair drew
    w = ((1 - t) ** 2).mean()
    assert terms["contact"] == pytest.approx(0.5 * float(w), rel=1e-4)
    assert terms["ni"] == pytest.approx(0.1 * np.tanh(5.0) * float(w), rel=1e-4)
    assert terms["lambda_ni"] == pytest.approx(0.5)  # update 0 of a 2-update warm-up
    assert float(loss.detach()) == pytest.approx(terms["fm"] + 0.5 * terms["ni"] + terms["contact"])
    # decoded object ≡ empty (SDF +0.5): no overlap
    obj, batch = _objective(world, tmp_path, _tiny_vae(0, out_bias=0.5))
    _, terms = _run(obj, batch)
    assert terms["ni"] == 0.0 and terms["contact"] > 0
    # the switch off: L = L_FM, no physics terms
    obj, batch = _objective(world, tmp_path, _tiny_vae(0, out_bias=-0.5), "loss.physics=false")
    loss, terms = _run(obj, batch)
    assert "ni" not in terms and float(loss.detach()) == pytest.approx(terms["fm"])


def test_physics_gradients_reach_the_flow_model_not_the_vae(world, tmp_path):
    vae = _tiny_vae(0)
    grads = {}
    for physics in (True, False):
        obj, batch = _objective(
            world,
            tmp_path,
            vae,
            f"loss.physics={str(physics).lower()}",
            "loss.lambda_c=100",
            "loss.p_uncond=0",
        )
        loss, _ = _run(obj, batch)
        loss.backward()
        grads[physics] = obj.model.out_layer.weight.grad.clone()
    assert not torch.allclose(grads[True], grads[False])
    assert all(p.grad is None for p in vae.parameters())


def test_region_decode_trains_on_the_full_decodes_loss_and_gradients(world, tmp_path):
    """loss.region_decode (the default) decodes only the hand and contact boxes: the same
    loss, terms and flow-model gradients as the paper's full decode."""
    vae = _tiny_vae(0)
    with torch.no_grad():  # an SDF with both signs inside the hands, so L_NI is not 0
        for p in vae.decoder.parameters():
            p.normal_(0.0, 0.2)
        vae.decoder.out.bias -= vae.decode(torch.zeros(1, 8, 16, 16, 16)).median()
    runs = {}
    for region in (True, False):
        obj, batch = _objective(world, tmp_path, vae, f"loss.region_decode={str(region).lower()}",
                                "loss.p_uncond=0")
        loss, terms = _run(obj, batch)
        loss.backward()
        runs[region] = (float(loss.detach()), terms, obj.model.out_layer.weight.grad.clone())
    (la, ta, ga), (lb, tb, gb) = runs[True], runs[False]
    assert ta["ni"] > 0 and ta["contact"] > 0
    assert la == pytest.approx(lb, rel=1e-5)
    for key in ("fm", "ni", "contact"):
        assert ta[key] == pytest.approx(tb[key], rel=1e-4)
    torch.testing.assert_close(ga, gb, rtol=1e-4, atol=3e-5 * float(gb.abs().max()))


def test_ni_warmup_and_update_count():
    assert [ni_weight(2.0, 4, u) for u in (0, 1, 3, 10)] == [0.5, 1.0, 2.0, 2.0]
    assert ni_weight(2.0, 0, 0) == 2.0


def test_flow_loss_falls_when_overfitting_one_batch(world, tmp_path):
    obj, batch = _objective(world, tmp_path, _tiny_vae(0), "loss.p_uncond=0", stage="pretrain")
    opt = torch.optim.AdamW(obj.model.parameters(), lr=3e-3)
    losses = []
    for _ in range(30):
        loss, terms = _run(obj, batch)  # the same t and ε every step
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(terms["fm"])
    assert obj.updates == 30
    assert losses[-1] < 0.5 * losses[0]


# ---------------------------------------------------------------------------- end to end


def test_pretrain_then_finetune_write_loadable_checkpoints(world, tmp_path):
    pre = main(_cfg(world, tmp_path, "pretrain"))
    assert pre["step"] == 3 and pre["ablation"] == "vision_only" and not pre["physics"]
    model, info = load_checkpoint(pre["checkpoint"], expected_kind="flow_transformer")
    assert not model.cfg.hand.enabled and info["train_config"]["stage"] == "pretrain"

    ft_cfg = _cfg(world, tmp_path, "finetune", f"init_from={pre['checkpoint']}")
    start = build_flow_model(ft_cfg, load_checkpoint(world["vae"])[0])
    torch.testing.assert_close(start.out_layer.weight, model.out_layer.weight)  # image stream
    ft = main(ft_cfg)
    assert ft["step"] == 3 and ft["physics"] and {"fm", "ni", "contact"} <= set(ft["train"])
    assert np.isfinite(ft["val_loss"])
    tuned, _ = load_checkpoint(ft["checkpoint"], expected_kind="flow_transformer")
    assert tuned.cfg.hand.enabled and tuned.cfg.hand.touch_resolution == 16
    rows = [json.loads(r) for r in (tmp_path / "finetune" / "log.jsonl").read_text().splitlines()]
    assert [r["lambda_ni"] for r in rows if r["split"] == "train"] == [0.5, 1.0, 1.0]
    # each train row names the precision its steps ran in, as this machine resolved the config's
    from physgen_ros.models.precision import resolve_precision

    assert {r["precision"] for r in rows if r["split"] == "train"} == {
        resolve_precision(ft_cfg.precision)}

    # a resumed run continues the λ_NI warm-up where it stopped (updates 2, 3 of 4)
    warm = ["loss.ni_warmup=4", f"out={tmp_path / 'resumed'}"]
    main(_cfg(world, tmp_path, "finetune", *warm, "schedule.steps=2"))
    main(_cfg(world, tmp_path, "finetune", *warm, "schedule.steps=4"))
    rows = [json.loads(r) for r in (tmp_path / "resumed" / "log.jsonl").read_text().splitlines()]
    assert [r["lambda_ni"] for r in rows if r["split"] == "train"] == [0.25, 0.5, 0.75, 1.0]

    # an init_from of another size is refused with a clear message
    bad = _cfg(
        world,
        tmp_path,
        "finetune",
        f"init_from={pre['checkpoint']}",
        "model.width=64",
        "model.heads=2",
    )
    with pytest.raises(ValueError, match="differs from this one"):
        build_flow_model(bad, load_checkpoint(world["vae"])[0])


def test_the_lifted_stream_trains_in_both_stages(world, tmp_path):
    vae_id = vae_fingerprint(world["vae"])
    b = world["base"]
    ft = FlowExamples([world["grasp"]], [b / "grasp_lat"], vae_id, "finetune", 16, 32,
                      lifted=True)
    item = ft[1]
    assert item["lifted"].shape == (4, 16, 16, 16)
    arrays, meta = ft.sets[0][1]
    placement = GridPlacement.from_dict({**meta["placement"], "resolution": 16})
    want = lifted_evidence(arrays["object_mask"], arrays["hand_mask"], INTRINSICS, placement)
    torch.testing.assert_close(item["lifted"], torch.from_numpy(want))
    assert item["lifted"][0].sum() > 0 and item["lifted"][1].sum() > 0  # cone and behind-hand

    pre = main(_cfg(world, tmp_path, "pretrain", "model.lifted=true"))
    model, _ = load_checkpoint(pre["checkpoint"], expected_kind="flow_transformer")
    assert model.cfg.lifted and model.cfg.lifted_resolution == 16
    assert model.lifted_encoder.proj.weight.abs().sum() > 0  # it learnt from its zero init
    ft_cfg = _cfg(world, tmp_path, "finetune", "model.lifted=true",
                  f"init_from={pre['checkpoint']}")
    start = build_flow_model(ft_cfg, load_checkpoint(world["vae"])[0])
    torch.testing.assert_close(start.lifted_encoder.proj.weight, model.lifted_encoder.proj.weight)
    tuned = main(ft_cfg)
    assert np.isfinite(tuned["val_loss"])
    # a lifted model may also start from a paper (unlifted) pretraining
    plain = main(_cfg(world, tmp_path, "pretrain", f"out={tmp_path / 'plain'}"))
    warm = build_flow_model(
        _cfg(world, tmp_path, "finetune", "model.lifted=true", f"init_from={plain['checkpoint']}"),
        load_checkpoint(world["vae"])[0],
    )
    assert warm.lifted_encoder.proj.weight.abs().sum() == 0
    # the depth-prior channel (model 0.8.0 on) starts on a four-channel lifted model at zero weight
    prior_cfg = _cfg(world, tmp_path, "finetune", "model.lifted=true",
                     "model.lifted_depth_prior=true", f"init_from={pre['checkpoint']}",
                     f"out={tmp_path / 'p5'}")
    prior = build_flow_model(prior_cfg, load_checkpoint(world["vae"])[0])
    first = prior.lifted_encoder.body.body[0].weight
    torch.testing.assert_close(first[:, :4], model.lifted_encoder.body.body[0].weight)
    assert first[:, 4].abs().sum() == 0
    ft5 = FlowExamples([world["grasp"]], [b / "grasp_lat"], vae_id, "finetune", 16, 32,
                       lifted=True, lifted_depth_prior=True)
    item5 = ft5[1]
    assert item5["lifted"].shape == (5, 16, 16, 16)
    torch.testing.assert_close(item5["lifted"][:4], item["lifted"])
    anchor = arrays["contact_points"]
    want5 = lifted_evidence(arrays["object_mask"], arrays["hand_mask"], INTRINSICS, placement,
                            anchor)
    torch.testing.assert_close(item5["lifted"], torch.from_numpy(want5))
    tuned5 = main(prior_cfg)
    assert np.isfinite(tuned5["val_loss"])
    five, _ = load_checkpoint(tuned5["checkpoint"], expected_kind="flow_transformer")
    assert five.cfg.lifted_depth_prior and five.lifted_encoder.in_channels == 5


def test_flow_val_scores_a_checkpoint_as_the_run_logged_it(world, tmp_path):
    # `physgen train flow-val`: the exported EMA model, scored again, gives the run's last
    # validation row exactly (same examples, same noise draws, physics terms included).
    cfg = _cfg(world, tmp_path, "finetune", "model.lifted=true")
    run = main(cfg)
    again = validate_checkpoint(cfg, run["checkpoint"])
    assert again["lifted"] and again["val_examples"] == 2
    assert again["val"] == pytest.approx(run["val"], rel=1e-6, abs=1e-9)
    assert {"fm", "ni", "contact"} <= set(again["val"])
    with pytest.raises(ValueError, match="no validation set"):
        no_val = _cfg(world, tmp_path, "finetune", "data.val=[]", "data.val_latents=[]")
        validate_checkpoint(no_val, run["checkpoint"])


# ---------------------------------------------------------------------------- reflow (issue 15)
# train/reflow.py: the teacher is the deployed sampler, pairs resume and are checked, and a
# flow run trains on them (here beside the tiny world the module builds).

SAMPLER = SamplerConfig(steps=6, guidance=GuidanceConfig(enabled=False), precision="fp32")


def _teacher(world, tmp_path):
    """A tiny finetuning flow model with every weight moved off its init (non-zero velocity)."""
    cfg = _cfg(world, tmp_path, "finetune")
    vae = load_checkpoint(world["vae"])[0]
    torch.manual_seed(3)
    flow = build_flow_model(cfg, vae)
    with torch.no_grad():
        for p in flow.parameters():
            p.add_(0.05 * torch.randn_like(p))
    return cfg, vae, flow.eval().requires_grad_(False)


def _cond(flow, items):
    batch = {k: torch.stack([it[k] for it in items]) for k in items[0]}
    with torch.no_grad():
        return flow.encode(batch["image"], batch["object_mask"], batch["hand_mask"],
                           batch["hand_latent"], batch["touch"]), batch["x0"].shape[1:]


def test_the_teacher_is_the_sampler_without_guidance_batched_or_not(world, tmp_path):
    _, vae, flow = _teacher(world, tmp_path)
    ex = FlowExamples([world["grasp"]], [world["base"] / "grasp_lat"],
                      vae_fingerprint(world["vae"]), "finetune", 16, 32, hand_sdf=False)
    items = [ex[0], ex[3]]
    seeds = [11, 12]
    cond, shape = _cond(flow, items)
    noise = torch.stack([pair_noise(s, shape) for s in seeds])
    both = teacher_latents(flow, cond, noise, SAMPLER)
    assert both.abs().max() > 0 and not torch.allclose(both[0], both[1])
    for j, s in enumerate(seeds):
        one, _ = _cond(flow, [items[j]])
        ref = sample(flow, vae, one, SAMPLER, [s]).latents[0]
        torch.testing.assert_close(both[j], ref, rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="Euler"):
        teacher_latents(flow, cond, noise, SamplerConfig(solver="heun"))


def test_views_and_seeds_are_chosen_deterministically():
    assert evenly_spread(10, 3) == [0, 4, 9] and evenly_spread(2, 8) == [0, 1]
    assert evenly_spread(5, 0) == []
    assert pair_seed("ffffffff00") == 0x7FFFFFFF and pair_seed("0000000a") == 10
    torch.testing.assert_close(pair_noise(5, (2, 3)), pair_noise(5, (2, 3)))
    assert not torch.equal(pair_noise(5, (2, 3)), pair_noise(6, (2, 3)))


def test_pairs_resume_are_checked_and_train_a_flow_model(world, tmp_path):
    _, _, flow = _teacher(world, tmp_path)
    teacher_dir = save_checkpoint(tmp_path / "teacher", flow)
    pairs_dir = tmp_path / "pairs"
    rcfg = _cfg(world, tmp_path, "finetune", f"data.train_pairs=[{pairs_dir}]",
                "loss.p_uncond=0", f"out={tmp_path / 'student'}")
    first = pairs_main(rcfg, teacher_dir, SAMPLER, views_per_shard=1)
    assert first[0]["pairs"] == 2 and first[0]["made_shards"] == 2  # 2 shards of 2 views
    again = pairs_main(rcfg, teacher_dir, SAMPLER, views_per_shard=1)
    assert again[0]["skipped_shards"] == 2 and again[0]["made_shards"] == 0

    # two processes share a folder by part (shard number mod n), each shard made once
    split_dir = tmp_path / "pairs_split"
    scfg = _cfg(world, tmp_path, "finetune", f"data.train_pairs=[{split_dir}]")
    odd = pairs_main(scfg, teacher_dir, SAMPLER, views_per_shard=1, part=(1, 2))
    assert odd[0]["made_shards"] == 1 and (split_dir / "shard_00001.json").is_file()
    assert not (split_dir / "shard_00000.json").exists()
    even = pairs_main(scfg, teacher_dir, SAMPLER, views_per_shard=1, part=(0, 2))
    assert even[0]["made_shards"] == 1 and even[0]["skipped_shards"] == 0
    for name in ("shard_00000.npz", "shard_00001.npz"):  # the same pairs as one process's
        with np.load(split_dir / name) as a, np.load(pairs_dir / name) as b:
            assert np.array_equal(a["latent"], b["latent"]) and np.array_equal(a["seed"], b["seed"])
    with pytest.raises(ValueError, match="part"):
        pairs_main(scfg, teacher_dir, SAMPLER, views_per_shard=1, part=(2, 2))

    # the examples are the views with a pair: x0 the teacher's sample, ε its noise
    vae_id = vae_fingerprint(world["vae"])
    ex = FlowExamples([world["grasp"]], [world["base"] / "grasp_lat"], vae_id, "finetune",
                      16, 32, hand_sdf=False, pair_roots=[pairs_dir])
    assert len(ex) == 2
    pairs = ReflowPairs(pairs_dir, ex.sets[0], vae_id)
    j = ex.index[1][1]
    item = ex[1]
    latent, seed = pairs[j]
    torch.testing.assert_close(item["x0"], torch.from_numpy(latent))
    torch.testing.assert_close(item["eps"], pair_noise(seed, latent.shape))
    cond, _ = _cond(flow, [ex[1]])
    want = teacher_latents(flow, cond, item["eps"][None], SAMPLER)[0]
    torch.testing.assert_close(item["x0"], want, rtol=1e-3, atol=2e-3)  # stored float16
    x_t, t, target, eps = training_pair(item["x0"][None], torch.Generator().manual_seed(0),
                                        eps=item["eps"][None])
    assert torch.equal(eps[0], item["eps"])  # the pair's noise, not a fresh draw
    torch.testing.assert_close(x_t, (1 - t) * item["x0"][None] + (1e-5 + (1 - 1e-5) * t)
                               * item["eps"][None])
    torch.testing.assert_close(target, (1 - 1e-5) * item["eps"][None] - item["x0"][None])

    # a student trains on them (validation stays plain flow matching on real latents)
    run = main(rcfg)
    assert run["train_examples"] == 2 and np.isfinite(run["val_loss"])

    # stale pairs are refused: another teacher, a sample that no longer matches
    other = flow.__class__(flow.cfg)
    other_dir = save_checkpoint(tmp_path / "other", other)
    with pytest.raises(ValueError, match="another teacher"):
        pairs_main(rcfg, other_dir, SAMPLER, views_per_shard=1)
    meta_path = pairs_dir / "shard_00000.json"
    doc = json.loads(meta_path.read_text())
    doc["samples"][0]["source"] = "0" * 16
    meta_path.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match="does not match"):
        ReflowPairs(pairs_dir, ex.sets[0], vae_id)


def test_pairs_of_fused_views_record_their_frames_and_the_student_fuses_the_same(world, tmp_path):
    """With data.max_views > 1 a pair's condition fuses other views of its grasp, drawn from
    the pair's seed and recorded, and the student's example fuses exactly those: the student
    learns (ε, x0) under the teacher's condition."""
    views = ("model.lifted=true", "data.max_views=2")
    cfg = _cfg(world, tmp_path, "finetune", *views)
    torch.manual_seed(3)
    flow = build_flow_model(cfg, load_checkpoint(world["vae"])[0])
    with torch.no_grad():
        for p in flow.parameters():
            p.add_(0.05 * torch.randn_like(p))
    teacher_dir = save_checkpoint(tmp_path / "lifted_teacher", flow.eval())
    pairs_dir = tmp_path / "pairs_views"
    rcfg = _cfg(world, tmp_path, "finetune", *views, f"data.train_pairs=[{pairs_dir}]")
    assert pairs_main(rcfg, teacher_dir, SAMPLER, views_per_shard=2)[0]["pairs"] == 4
    vae_id = vae_fingerprint(world["vae"])
    ex = FlowExamples([world["grasp"]], [world["base"] / "grasp_lat"], vae_id, "finetune", 16,
                      32, hand_sdf=False, lifted=True, pair_roots=[pairs_dir], max_views=2)
    pairs = ReflowPairs(pairs_dir, ex.sets[0], vae_id)
    recorded = {j: pairs.frames(j) for _, j in ex.index}
    assert any(recorded.values()) and not all(recorded.values())  # 1 or 2 views a pair
    for j, frames in recorded.items():
        assert all(k != j and k // 2 == j // 2 for k in frames)  # other views of its grasp
        seed = pair_seed(metadata_digest(ex.sets[0].metadata(j)))
        assert frames == ex.draw_frames(0, j, torch.Generator().manual_seed(seed))
    for k, (_, j) in enumerate(ex.index):
        item, want = ex[k], ex.example(0, j, recorded[j])
        torch.testing.assert_close(item["lifted"], want["lifted"], rtol=0, atol=0)
        if recorded[j]:  # another view's evidence carves: not the single view's
            assert not torch.equal(item["lifted"], ex.example(0, j, [])["lifted"])
        # the stored sample is the teacher's under that fused condition
        with torch.no_grad():
            batch = {key: v[None] for key, v in item.items()}
            cond = flow.encode(batch["image"], batch["object_mask"], batch["hand_mask"],
                               batch["hand_latent"], batch["touch"], batch["lifted"])
        torch.testing.assert_close(item["x0"], teacher_latents(flow, cond, batch["eps"],
                                                               SAMPLER)[0], rtol=1e-3, atol=2e-3)


def test_a_model_that_reads_no_touch_gets_its_depth_prior_at_the_fingertips(world):
    # issue 29: no contact reaches a no-touch model through the lifted depth prior either;
    # its anchor is the fingertips, as the live path's with no tactile source
    hand, vae_id = world["hand"], vae_fingerprint(world["vae"])
    seeing, blind = (FlowExamples([world["grasp"]], [world["base"] / "grasp_lat"], vae_id,
                                  "finetune", 16, 32, lifted=True, lifted_depth_prior=True,
                                  touch=t)[1]
                     for t in (True, False))
    arrays, meta = ShardedDataset(world["grasp"])[1]
    placement = GridPlacement.from_dict({**meta["placement"], "resolution": 16})
    tips = hand.fingertip_positions(meta["joints"], np.asarray(meta["camera_T_root"])).numpy()
    contacts = arrays["contact_points"]
    assert abs(tips[:, 2].mean() - contacts[:, 2].mean()) > 0.01  # the two anchors differ
    for item, anchor in ((seeing, contacts), (blind, tips)):
        want = lifted_evidence(arrays["object_mask"], arrays["hand_mask"], INTRINSICS,
                               placement, anchor)
        torch.testing.assert_close(item["lifted"], torch.from_numpy(want))
    torch.testing.assert_close(blind["lifted"][:4], seeing["lifted"][:4])
    assert not torch.equal(blind["lifted"][4], seeing["lifted"][4])
    torch.testing.assert_close(blind["touch"], seeing["touch"])  # the loss L_C still has them


@pytest.mark.parametrize("ablation, reads_touch", [("full", True), ("no_touch", False),
                                                   ("vision_only", False)])
def test_a_model_that_reads_no_touch_trains_on_examples_without_contacts(
        world, tmp_path, monkeypatch, ablation, reads_touch):
    # issue 29: a variant trained without touch must not see contacts through another input
    # (the lifted depth prior's anchor); train and validation examples alike
    import physgen_ros.train.flow as flow_module

    seen, real = [], flow_module.FlowExamples

    def spy(*args, **kwargs):
        seen.append(kwargs["touch"])
        return real(*args, **kwargs)

    monkeypatch.setattr(flow_module, "FlowExamples", spy)
    main(_cfg(world, tmp_path, "finetune", f"ablation={ablation}", "model.lifted=true",
              "model.lifted_depth_prior=true", "schedule.steps=1"))
    assert seen == [reads_touch, reads_touch]
