"""The distilled guidance decoder (train/distill.py): it learns the teacher, ships beside
it, and guides like the teacher when it equals it."""

import json

import numpy as np
import pytest
import torch

from physgen_ros.data.storage import write_shard
from physgen_ros.models.checkpoint import load_checkpoint, save_checkpoint
from physgen_ros.models.vae import Decoder, StructureVAE, VAEConfig
from physgen_ros.train.config import load_config
from physgen_ros.train.distill import DistillConfig, LatentExamples, channel_std, main
from physgen_ros.train.ship import assemble_stage_a

TINY = VAEConfig(resolution=16, latent_channels=8, channels=(2, 4, 4), blocks=(0, 0, 1),
                 middle_blocks=0)


def _teacher(seed=0):
    torch.manual_seed(seed)
    return StructureVAE(TINY)  # untrained: a smooth random function of the latent


def _latents(root, n, seed):
    g = np.random.default_rng(seed)
    scale = np.linspace(0.5, 2.0, 8, dtype=np.float32).reshape(8, 1, 1, 1)
    samples = [({"object_latent": (scale * g.standard_normal((8, 4, 4, 4))).astype(np.float16)},
                {"i": i}) for i in range(n)]
    write_shard(root, 0, samples)
    return root


def _cfg(tmp_path, teacher_dir, *overrides):
    base = [f"out={tmp_path / 'student'}", f"teacher={teacher_dir}",
            f"data.train=[{_latents(tmp_path / 'lat_train', 16, 0)}]",
            f"data.val=[{_latents(tmp_path / 'lat_val', 4, 1)}]",
            "data.batch_size=4", "data.val_examples=4",
            "model.channels=[4,8,8]", "model.blocks=[0,1,1]", "model.middle_blocks=1",
            "optim.lr=3e-3", "optim.ema_decay=0.5", "schedule.warmup=0",
            "schedule.log_every=5", "schedule.save_every=0", "schedule.val_every=0",
            "precision=fp32"]  # the same arithmetic on every CPU (auto is bf16 on some)
    return load_config(DistillConfig, None, [*base, *overrides])


def test_latent_examples_and_channel_std(tmp_path):
    root = _latents(tmp_path / "lat", 16, 0)
    ds = LatentExamples([root], ["object_latent"])
    assert len(ds) == 16 and ds[3].shape == (8, 4, 4, 4) and ds[3].dtype == torch.float32
    stack = torch.stack([ds[i] for i in range(16)]).double()
    expected = stack.transpose(0, 1).reshape(8, -1).std(dim=1, unbiased=False)
    torch.testing.assert_close(channel_std([root], "object_latent").double(), expected,
                               rtol=1e-4, atol=1e-6)


def test_the_student_learns_the_teacher_and_ships_beside_it(tmp_path):
    teacher_dir = save_checkpoint(tmp_path / "teacher", _teacher())
    summary = main(_cfg(tmp_path, teacher_dir, "schedule.steps=200"))
    rows = [json.loads(x) for x in (tmp_path / "student" / "log.jsonl").read_text().splitlines()]
    train = [r["l1_band"] for r in rows if r["split"] == "train"]
    assert train[-1] < 0.5 * train[0]
    assert summary["val"]["iou"] > 0 and summary["val"]["l1"] > 0
    student, info = load_checkpoint(tmp_path / "student" / "model", expected_kind="sdf_decoder")
    assert isinstance(student, Decoder) and student.cfg.channels == (4, 8, 8)
    sha = json.loads((teacher_dir / "config.json").read_text())["weights"]["sha256"]
    assert info["train_config"]["teacher_sha256"] == sha
    # ship: accepted beside its teacher, refused beside another VAE
    flow_dir = tmp_path / "flow"
    _tiny_flow(flow_dir)
    assemble_stage_a(teacher_dir, flow_dir, tmp_path / "stage_a",
                     guidance_decoder=tmp_path / "student" / "model", version="0.0.1")
    assert (tmp_path / "stage_a" / "guidance_decoder" / "config.json").is_file()
    other = save_checkpoint(tmp_path / "other", _teacher(seed=1))
    with pytest.raises(ValueError, match="distilled from the VAE"):
        assemble_stage_a(other, flow_dir, tmp_path / "stage_b",
                         guidance_decoder=tmp_path / "student" / "model", version="0.0.1")


def _tiny_flow(folder):
    from physgen_ros.models.flow import FlowTransformer
    from physgen_ros.models.flow_config import flow_tiny

    cfg = flow_tiny()
    import dataclasses

    cfg = dataclasses.replace(cfg, latent_resolution=4)
    save_checkpoint(folder, FlowTransformer(cfg))


def test_a_resumed_run_refuses_another_teacher(tmp_path):
    teacher_dir = save_checkpoint(tmp_path / "teacher", _teacher())
    main(_cfg(tmp_path, teacher_dir, "schedule.steps=2", "schedule.save_every=1"))
    save_checkpoint(tmp_path / "teacher", _teacher(seed=1))  # same path, other weights
    with pytest.raises(ValueError, match="not the VAE this run was started with"):
        main(_cfg(tmp_path, teacher_dir, "schedule.steps=4"))


def test_init_from_starts_the_student_from_a_shipped_one(tmp_path):
    """init_from: the student starts as the given guidance decoder (a session's shipped
    piece); another teacher's or another width's decoder is refused."""
    teacher_dir = save_checkpoint(tmp_path / "teacher", _teacher())
    main(_cfg(tmp_path, teacher_dir, "schedule.steps=20"))
    first, _ = load_checkpoint(tmp_path / "student" / "model", expected_kind="sdf_decoder")
    # lr 1e-12: the one step changes nothing measurable, so the export is the starting weights
    cfg = _cfg(tmp_path, teacher_dir, f"out={tmp_path / 'next'}", "schedule.steps=1",
               "optim.lr=1e-12", f"init_from={tmp_path / 'student' / 'model'}")
    main(cfg)
    second, _ = load_checkpoint(tmp_path / "next" / "model", expected_kind="sdf_decoder")
    for (name, a), b in zip(first.state_dict().items(), second.state_dict().values(),
                            strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-9, msg=name)
    fresh = _cfg(tmp_path, teacher_dir, f"out={tmp_path / 'fresh'}", "schedule.steps=1",
                 "optim.lr=1e-12")
    main(fresh)
    third, _ = load_checkpoint(tmp_path / "fresh" / "model", expected_kind="sdf_decoder")
    assert not all(torch.equal(a, b) for a, b in zip(first.state_dict().values(),
                                                      third.state_dict().values(), strict=True))
    other = save_checkpoint(tmp_path / "other", _teacher(seed=1))
    with pytest.raises(ValueError, match=r"init_from .* distilled from the VAE"):
        main(_cfg(tmp_path, other, f"out={tmp_path / 'o1'}", "schedule.steps=1",
                  f"init_from={tmp_path / 'student' / 'model'}"))
    with pytest.raises(ValueError, match="does not match model"):
        main(_cfg(tmp_path, teacher_dir, f"out={tmp_path / 'o2'}", "schedule.steps=1",
                  "model.channels=[4,8,16]", f"init_from={tmp_path / 'student' / 'model'}"))


def test_band_l1_closed_form():
    from physgen_ros.train.distill import band_l1

    target = torch.tensor([0.1, 0.1, 0.5, 0.5, -0.5, -0.5, 0.3])
    pred = torch.tensor([0.15, -0.2, 0.4, -1.0, -0.1, -2.0, 0.0])
    # inside the band: |p − t|; beyond: the distance to the band's edge on t's side, if short
    expected = torch.tensor([0.05, 0.3, 0.0, 1.3, 0.2, 0.0, 0.3]).mean()
    assert float(band_l1(pred, target, 0.3)) == pytest.approx(float(expected))


def test_gradient_agreement_is_one_for_the_teacher_itself():
    import numpy as np

    from physgen_ros.geometry.grid import voxel_centers
    from physgen_ros.train.distill import gradient_agreement

    teacher = _teacher().decoder.requires_grad_(False)
    with torch.no_grad():
        teacher.out.bias -= teacher(torch.zeros(1, 8, 4, 4, 4)).median()  # both signs
    pts = torch.from_numpy(voxel_centers(16).astype(np.float32))
    hand = (torch.linalg.norm(pts - torch.tensor([0.3, 0.0, 0.0]), dim=-1) - 0.5)[None, None]
    contacts = torch.zeros(1, 1, 16, 16, 16)
    contacts[0, 0, 8, 8, 2:5] = 1
    z = torch.randn(3, 8, 4, 4, 4, generator=torch.Generator().manual_seed(0))
    hand, contacts = hand.expand(3, -1, -1, -1, -1), contacts.expand(3, -1, -1, -1, -1)
    same = gradient_agreement(teacher, teacher, z, hand, contacts)
    assert same["n"] == 3 and same["cosine"] == pytest.approx(1.0, abs=1e-5)
    assert same["energy_student"] == pytest.approx(same["energy_teacher"])
    other = Decoder(teacher.cfg)  # an untrained student: its gradients point elsewhere
    diff = gradient_agreement(other, teacher, z, hand, contacts)
    assert diff["cosine"] < 0.9
