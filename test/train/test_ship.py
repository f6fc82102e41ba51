"""`physgen train ship`: two checkpoints → a Stage A folder the Reconstructor loads."""

import json

import pytest
import torch

from physgen_ros.cli import main
from physgen_ros.inference.pipeline import Reconstructor
from physgen_ros.models.checkpoint import save_checkpoint
from physgen_ros.models.flow import FlowTransformer
from physgen_ros.models.flow_config import flow_tiny
from physgen_ros.models.vae import StructureVAE, vae_tiny
from physgen_ros.resources import config_path


@pytest.fixture()
def runs(tmp_path):
    torch.manual_seed(0)
    vae_dir = save_checkpoint(tmp_path / "vae_run" / "model", StructureVAE(vae_tiny()))
    flow_dir = save_checkpoint(tmp_path / "flow_run" / "model", FlowTransformer(flow_tiny()))
    (tmp_path / "flow_run" / "experiment.json").write_text(json.dumps({"vae": str(vae_dir)}))
    (tmp_path / "vae_run" / "log.jsonl").write_text(
        json.dumps({"step": 10, "split": "val", "iou": 0.5}) + "\n"
    )
    return tmp_path, vae_dir, flow_dir


def _student(tmp, vae_dir):
    """A (untrained) guidance decoder recorded as distilled from ``vae_dir``'s VAE."""
    from physgen_ros.models.checkpoint import load_checkpoint
    from physgen_ros.models.vae import Decoder

    vae, _ = load_checkpoint(vae_dir, expected_kind="structure_vae")
    sha = json.loads((vae_dir / "config.json").read_text())["weights"]["sha256"]
    return save_checkpoint(tmp / "student" / "model", Decoder(vae.decoder.cfg),
                           config={"teacher_sha256": sha})


def test_ship_writes_a_loadable_folder_with_inference_defaults(runs, capsys):
    tmp, vae_dir, flow_dir = runs
    out = tmp / "stage_a"
    inference = str(config_path("stage_a_inference.yaml"))
    argv = ["train", "ship", "--vae", str(vae_dir), "--flow", str(flow_dir), "--out", str(out),
            "--inference", inference, "--version", "1.2.3"]
    # the shipped defaults guide through the distilled decoder: without one the folder could
    # not be loaded, so ship refuses it
    assert main(argv) == 2
    assert "--guidance-decoder" in capsys.readouterr().err
    assert not out.exists()
    assert main([*argv, "--guidance-decoder", str(_student(tmp, vae_dir))]) == 0
    meta = json.loads((out / "stage_a.json").read_text())
    assert meta["hand"] == "icub_left_hand_mk3" and meta["version"] == "1.2.3"
    assert meta["trained"]["vae"]["last_val"]["iou"] == 0.5
    rec = Reconstructor.from_checkpoint(out)
    assert rec.version == "1.2.3"
    assert rec.cfg.sampler.guidance.decoder == "distilled" and rec.guide is not None
    assert rec.cfg.sampler.precision == "auto"
    assert rec.cfg.sampler.guidance.interval == meta["sampler"]["guidance"]["interval"]
    assert rec.cfg.seed == 42
    # overrides still win over the folder's defaults
    assert Reconstructor.from_checkpoint(out, seed=7).cfg.seed == 7


def test_ship_refuses_a_flow_trained_on_another_vae(runs, capsys):
    tmp, _, flow_dir = runs
    torch.manual_seed(1)
    other = save_checkpoint(tmp / "other_vae" / "model", StructureVAE(vae_tiny()))
    argv = ["train", "ship", "--vae", str(other), "--flow", str(flow_dir), "--out", str(tmp / "x"),
            "--version", "0.1.0"]
    assert main(argv) == 2
    assert "trained on the latents" in capsys.readouterr().err
    assert not (tmp / "x").exists()


def test_ship_takes_a_vae_whose_decoder_alone_changed(runs, capsys):
    tmp, vae_dir, flow_dir = runs
    from physgen_ros.models.checkpoint import load_checkpoint

    vae, _ = load_checkpoint(vae_dir, expected_kind="structure_vae")
    with torch.no_grad():
        next(vae.decoder.parameters()).add_(0.01)
    decoder_stage = save_checkpoint(tmp / "vae_dec" / "model", vae)
    out = tmp / "stage_a"
    argv = [
        "train",
        "ship",
        "--vae",
        str(decoder_stage),
        "--flow",
        str(flow_dir),
        "--out",
        str(out),
        "--version",
        "0.1.0",
    ]
    assert main(argv) == 0
    meta = json.loads((out / "stage_a.json").read_text())
    assert meta["vae_encoder_sha256"] and Reconstructor.from_checkpoint(out) is not None


def test_ship_into_the_folder_that_holds_its_vae(runs, capsys):
    """The documented re-ship: --vae inside --out (the shipped folder's own VAE) is kept."""
    tmp, vae_dir, flow_dir = runs
    out = tmp / "stage_a"
    argv = ["train", "ship", "--vae", str(vae_dir), "--flow", str(flow_dir), "--out", str(out),
            "--version", "1.0.0"]
    assert main(argv) == 0
    vae_bytes = (out / "vae" / "model.safetensors").read_bytes()
    torch.manual_seed(2)
    newer = save_checkpoint(tmp / "flow_run2" / "model", FlowTransformer(flow_tiny()))
    argv = ["train", "ship", "--vae", str(out / "vae"), "--flow", str(newer), "--out", str(out),
            "--version", "1.1.0"]
    assert main(argv) == 0
    assert (out / "vae" / "model.safetensors").read_bytes() == vae_bytes
    assert (out / "flow" / "model.safetensors").read_bytes() == (
        newer / "model.safetensors"
    ).read_bytes()
    assert not (tmp / ".stage_a.shipping").exists()
    Reconstructor.from_checkpoint(out)


def test_a_version_names_one_model(runs, capsys):
    """The version is required and well formed, and other weights never ship under the version
    the folder already has (a result's version must say which model made it)."""
    tmp, vae_dir, flow_dir = runs
    out = tmp / "stage_a"
    argv = ["train", "ship", "--vae", str(vae_dir), "--flow", str(flow_dir), "--out", str(out)]
    assert main(argv) == 2
    assert "--version" in capsys.readouterr().err
    assert main([*argv, "--version", "v1"]) == 2
    assert "MAJOR.MINOR.PATCH" in capsys.readouterr().err
    assert main([*argv, "--version", "2.0.0"]) == 0
    assert main([*argv, "--version", "2.0.0"]) == 0  # the same weights again: a re-ship
    torch.manual_seed(3)
    newer = save_checkpoint(tmp / "flow_run3" / "model", FlowTransformer(flow_tiny()))
    again = ["train", "ship", "--vae", str(vae_dir), "--flow", str(newer), "--out", str(out)]
    assert main([*again, "--version", "2.0.0"]) == 2
    assert "new version" in capsys.readouterr().err
    assert main([*again, "--version", "2.0.1-rc.1"]) == 0
    assert Reconstructor.from_checkpoint(out).version == "2.0.1-rc.1"
