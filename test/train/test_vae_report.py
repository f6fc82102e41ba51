"""``physgen train vae-iou``: spread subsets, per-example IoUs, the CLI's JSON report."""

import json

import numpy as np
import pytest
import torch

from physgen_ros.cli import main as cli
from physgen_ros.models.checkpoint import save_checkpoint
from physgen_ros.models.vae import StructureVAE, VAEConfig
from physgen_ros.train.vae import SDFExamples, occupancy_iou
from physgen_ros.train.vae_report import (
    parse_set,
    per_example_iou,
    posterior_diagnostics,
    spread_indices,
)


def test_spread_indices_cover_the_set_evenly():
    assert spread_indices(10, 3) == [0, 4, 9]  # round half to even: 4.5 → 4
    assert spread_indices(4, 80) == [0, 1, 2, 3]  # capped at the set's size
    assert spread_indices(1, 5) == [0]
    with pytest.raises(ValueError, match="no examples"):
        spread_indices(0, 3)


def test_parse_set():
    assert parse_set("datasets/grasp_test:hand_sdf") == ("datasets/grasp_test", "hand_sdf")
    assert parse_set("datasets/grasp_test") == ("datasets/grasp_test", "object_sdf")
    with pytest.raises(ValueError, match="FOLDER:KEY"):
        parse_set(":hand_sdf")


def test_cli_report_matches_direct_reconstructions(datasets, tmp_path, capsys):
    torch.manual_seed(0)
    vae = StructureVAE(VAEConfig(resolution=16, channels=(2, 4, 4), blocks=(0, 0, 1)))
    save_checkpoint(tmp_path / "vae", vae)
    out = tmp_path / "iou.json"
    rc = cli(
        [
            "train",
            "vae-iou",
            "--vae",
            str(tmp_path / "vae"),
            "--set",
            f"{datasets[0]}:object_sdf",
            "--set",
            f"{datasets[0]}:hand_sdf",
            "--n",
            "3",
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    report = json.loads(out.read_text())
    assert json.loads(capsys.readouterr().out) == report
    objects = report["sets"][f"{datasets[0]}:object_sdf"]
    assert objects["n"] == 3 and objects["of"] == 6
    assert report["sets"][f"{datasets[0]}:hand_sdf"]["n"] == 2  # only two hands exist
    # The same figure by hand: examples 0, 2 or 3, 5 of the six objects, float32.
    ds = SDFExamples([datasets[0]], ["object_sdf"], 16)
    idx = spread_indices(6, 3)
    x = torch.stack([ds[i] for i in idx])
    with torch.no_grad():
        want = occupancy_iou(vae.decode(vae.encode(x, sample=False)[0]), x).numpy()
    assert objects["fp32"]["mean"] == pytest.approx(float(want.mean()), abs=1e-4)
    assert objects["fp32"]["median"] == pytest.approx(float(np.median(want)), abs=1e-4)
    with torch.no_grad():
        r = vae.decode(vae.encode(x, sample=False)[0])
    inter, union = ((r < 0) & (x < 0)).sum(), ((r < 0) | (x < 0)).sum()
    assert objects["fp32"]["pooled"] == pytest.approx(float(inter / union), abs=1e-4)
    got_bf16 = per_example_iou(vae, ds, idx, "bf16")
    assert objects["bf16"]["mean"] == pytest.approx(float(got_bf16.mean()), abs=1e-4)


def test_cli_errors_are_clear(tmp_path, capsys):
    assert cli(["train", "vae-iou", "--set", "x:object_sdf"]) == 2
    assert "needs --vae" in capsys.readouterr().err
    assert cli(["train", "vae-iou", "--vae", str(tmp_path / "missing"), "--set", "x"]) == 2


def test_posterior_diagnostics_closed_forms(datasets):
    torch.manual_seed(0)
    vae = StructureVAE(VAEConfig(resolution=16, channels=(2, 4, 4), blocks=(0, 0, 1)))
    ds = SDFExamples([datasets[0]], ["object_sdf"], 16)
    x = torch.stack([ds[i] for i in range(6)])
    # batches of 4 + 2: the pooled figures must equal the figures over all six at once
    diag = posterior_diagnostics(vae, ds, range(6), batch_size=4)
    with torch.no_grad():
        _, mean, logvar = vae.encode(x, sample=False)
        recon = vae.decode(mean)
    want_sigma = torch.exp(0.5 * logvar).mean(dim=(0, 2, 3, 4))
    assert diag["posterior_sigma"] == pytest.approx(want_sigma.tolist(), abs=1e-3)
    want_std = mean.transpose(0, 1).flatten(1).std(dim=1)
    assert diag["latent_mean_std"] == pytest.approx(want_std.tolist(), abs=1e-3)
    h = 2.0 / 16
    band = x.abs() < 2 * h
    want = float((recon - x)[band].mean() / h)
    assert diag["band_signed_error_voxels"] == pytest.approx(want, abs=1e-3)
