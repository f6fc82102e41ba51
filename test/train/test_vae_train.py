"""VAE training pieces: the example mix of object and hand SDFs, resampling, occupancy IoU."""

import numpy as np
import pytest
import torch

from physgen_ros.data.storage import write_shard
from physgen_ros.models.vae import StructureVAE, VAEConfig
from physgen_ros.train.vae import SDFExamples, occupancy_iou, vae_occupancy_iou

KEYS = ("object_sdf", "hand_sdf")


def test_every_object_and_hand_sdf_is_one_example(datasets):
    train, val = datasets
    ds = SDFExamples([train], KEYS, 64)
    assert len(ds) == 8 and ds.counts() == {"object_sdf": 6, "hand_sdf": 2}
    assert [k for _, _, k in ds.examples][4:] == ["object_sdf", "hand_sdf"] * 2
    x = ds[5]  # sample 4's hand
    assert x.dtype == torch.float32 and x.shape == (1, 64, 64, 64)
    stored = ds.sets[0][4][0]["hand_sdf"]
    assert np.array_equal(x[0].numpy(), stored.astype(np.float32))
    assert len(SDFExamples([train, val], KEYS, 64)) == 12
    assert len(SDFExamples([train], ("hand_sdf",), 64)) == 2
    with pytest.raises(ValueError, match="holds any of"):
        SDFExamples([train], ("depth",), 64)
    with pytest.raises(ValueError, match="no dataset folders"):
        SDFExamples([], KEYS, 64)


def test_finer_grids_are_pooled_to_the_model_resolution(datasets, shapes, tmp_path):
    sphere_sdf, _ = shapes
    centre, radius = (0.1, -0.05, 0.02), 0.4
    fine = sphere_sdf(centre, radius, res=64).astype(np.float16)
    write_shard(tmp_path, 0, [({"object_sdf": fine}, {})])
    x = SDFExamples([tmp_path], KEYS, 32)[0]
    assert x.shape == (1, 32, 32, 32)
    # The mean over a 2×2×2 cell ≈ the SDF at the coarse centre: exact for a plane, off by
    # ~ offset² / (2 d) for a sphere (≤ √3/64 ≈ 0.027 at its very centre).
    err = np.abs(x[0].numpy() - sphere_sdf(centre, radius, res=32))
    near = np.abs(sphere_sdf(centre, radius, res=32)) < 0.1
    assert err.max() < 0.03 and err[near].max() < 0.005
    with pytest.raises(ValueError, match="multiple of the model resolution 48"):
        SDFExamples([datasets[0]], KEYS, 48)[0]


def test_occupancy_iou_closed_forms(shapes):
    sphere_sdf, _ = shapes

    def t(a):
        return torch.from_numpy(a.astype(np.float32))[None, None]

    big, small = t(sphere_sdf((0, 0, 0), 0.5)), t(sphere_sdf((0, 0, 0), 0.4))
    far = t(sphere_sdf((0.7, 0.7, 0.7), 0.2))
    empty = torch.ones_like(big)
    iou = occupancy_iou(torch.cat([big, small, far, empty]), torch.cat([big, big, big, empty]))
    assert iou[0] == 1.0 and iou[2] == 0.0 and iou[3] == 1.0
    assert iou[1] == pytest.approx(0.8**3, abs=0.02)  # nested spheres: (r₁/r₂)³


def test_vae_occupancy_iou_is_the_mean_of_posterior_mean_reconstructions(datasets):
    torch.manual_seed(0)
    vae = StructureVAE(VAEConfig(resolution=16, channels=(2, 4, 4), blocks=(0, 0, 1)))
    ds = SDFExamples([datasets[1]], KEYS, 16)
    got = vae_occupancy_iou(vae, ds, n=10, batch_size=3)  # n is capped at the 4 examples
    x = torch.stack([ds[i] for i in range(4)])
    with torch.no_grad():
        want = occupancy_iou(vae.decode(vae.encode(x, sample=False)[0]), x).mean()
    assert got == pytest.approx(float(want)) and 0.0 <= got <= 1.0
    assert vae.training  # the mode is restored


def test_decoder_stage_keeps_the_encoder_bit_exact(make_cfg, tmp_path):
    from physgen_ros.models.checkpoint import load_checkpoint
    from physgen_ros.train.vae import main

    first = main(make_cfg("schedule.steps=2", out=tmp_path / "joint"))
    cfg = make_cfg(
        "schedule.steps=3",
        f"init_from={first['checkpoint']}",
        "train_parts=decoder",
        out=tmp_path / "decoder",
    )
    second = main(cfg)
    a, _ = load_checkpoint(first["checkpoint"], expected_kind="structure_vae")
    b, _ = load_checkpoint(second["checkpoint"], expected_kind="structure_vae")
    for name, tensor in a.encoder.state_dict().items():
        assert torch.equal(tensor, b.encoder.state_dict()[name]), name  # EMA of a constant
    moved = [
        n
        for n, t in a.decoder.state_dict().items()
        if not torch.equal(t, b.decoder.state_dict()[n])
    ]
    assert moved  # the decoder trained


def test_decoder_stage_needs_a_matching_init(make_cfg, tmp_path):
    from physgen_ros.train.vae import main

    with pytest.raises(ValueError, match="needs init_from"):
        make_cfg("train_parts=decoder")
    with pytest.raises(ValueError, match="train_parts must be"):
        make_cfg("train_parts=encoder")
    first = main(make_cfg("schedule.steps=1", out=tmp_path / "joint"))
    with pytest.raises(ValueError, match="differs from this run"):
        main(
            make_cfg(
                "model.latent_channels=4",
                f"init_from={first['checkpoint']}",
                out=tmp_path / "other",
            )
        )


def test_decoder_stage_posterior_scale_decodes_a_scaled_posterior_sample(datasets):
    from physgen_ros.models.vae_loss import VAELossConfig
    from physgen_ros.train.vae import VAEObjective

    torch.manual_seed(0)
    vae = StructureVAE(VAEConfig(resolution=16, channels=(2, 4, 4), blocks=(0, 0, 1)))
    x = torch.stack([SDFExamples([datasets[1]], KEYS, 16)[i] for i in range(2)])
    loss = VAELossConfig()

    def l1(scale, train, seed=0):
        obj = VAEObjective(vae, loss, freeze_encoder=True, posterior_scale=scale).train(train)
        return obj(x, generator=torch.Generator().manual_seed(seed))[1]["l1"]

    assert l1(0.0, True) == l1(0.5, False)  # eval mode and scale 0 both decode the mean
    assert l1(0.5, True) != l1(0.0, True)
    assert l1(0.5, True, seed=1) == l1(0.5, True, seed=1)  # the step's generator draws ε


def test_posterior_scale_config_rules(make_cfg):
    with pytest.raises(ValueError, match="in \\[0, 1\\]"):
        make_cfg("train_parts=decoder", "init_from=x", "decoder_posterior_scale=2")
    with pytest.raises(ValueError, match="train_parts=decoder only"):
        make_cfg("decoder_posterior_scale=0.5")
