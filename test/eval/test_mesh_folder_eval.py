"""Users' own objects: a grasp set from a folder of two meshes (one off-centre) is evaluated
with per-bin and per-object rows; a changed or moved mesh file is named in the error."""

import json
import math
import shutil

import numpy as np
import pytest
import torch
import trimesh
import yaml

from physgen_ros.cli import main
from physgen_ros.data.catalog import rebuild_object
from physgen_ros.data.generate import GenerateConfig, generate
from physgen_ros.data.grasps import GraspConfig
from physgen_ros.data.samples import SampleConfig
from physgen_ros.data.storage import ShardedDataset

OFFSET = np.array([0.30, 0.10, -0.20])


@pytest.fixture(scope="module")
def mesh_set(tmp_path_factory):
    torch.set_num_threads(1)
    base = tmp_path_factory.mktemp("own_objects")
    folder = base / "meshes"
    folder.mkdir()
    trimesh.creation.box((0.05, 0.04, 0.08)).export(folder / "crate.obj")
    cylinder = trimesh.creation.cylinder(radius=0.03, height=0.09, sections=24)
    cylinder.apply_translation(OFFSET)  # a scan that is not centred on its origin
    cylinder.export(folder / "tin.stl")
    cfg = GenerateConfig(
        kind="grasp",
        objects=2,
        views=1,
        grasps_per_object=1,
        split="test",
        seed=2,
        mesh_folder=str(folder),
        sample=SampleConfig(volume_resolution=48, image_width=160, image_height=120),
        grasp=GraspConfig(candidates=16, steps=120),
    )
    data = base / "grasps"
    generate(cfg, data, workers=1, progress=False)
    return folder, data


def test_samples_record_the_file_its_sha256_and_the_centring(mesh_set):
    folder, data = mesh_set
    ds = ShardedDataset(data)
    metas = {ds.metadata(i)["object"]["instance_id"]: ds.metadata(i)["object"]
             for i in range(len(ds))}
    assert set(metas) == {"meshes/crate.obj", "meshes/tin.stl"}, "both objects need a grasp"
    tin = metas["meshes/tin.stl"]
    assert tin["file"] == "tin.stl" and len(tin["sha256"]) == 64
    np.testing.assert_allclose(tin["offset"], OFFSET, atol=1e-7)
    # the ground truth is the centred file, exactly
    mesh = rebuild_object(tin).mesh
    np.testing.assert_allclose(mesh.bounds.mean(axis=0), 0.0, atol=1e-7)
    src = trimesh.load(folder / "tin.stl")
    np.testing.assert_allclose(mesh.vertices, src.vertices - OFFSET, atol=1e-7)  # float32 STL
    # a moved folder is found again with mesh_folder; a missing one names the file
    moved = folder.parent / "moved"
    shutil.copytree(folder, moved)
    assert len(rebuild_object(tin, moved).mesh.faces) == len(mesh.faces)
    with pytest.raises(FileNotFoundError, match=r"tin\.stl.*--mesh-folder"):
        rebuild_object(tin, folder.parent / "nowhere")


def test_eval_on_own_objects_has_per_bin_and_per_object_rows(mesh_set, tmp_path, capsys):
    folder, data = mesh_set
    config = tmp_path / "own.yaml"
    config.write_text(yaml.safe_dump({"test": str(data), "methods": ["baseline"], "seeds": [0],
                                      "qualitative": 0}))
    assert main(["eval", "--config", str(config), "--out", str(tmp_path / "out")]) == 0
    results = json.loads((tmp_path / "out" / "results.json").read_text())
    per_object = json.loads((tmp_path / "out" / "per_object.json").read_text())
    assert set(per_object["baseline"]) == {"meshes/crate.obj", "meshes/tin.stl"}
    for cells in (results["baseline"], per_object["baseline"]):
        for name, cell in cells.items():
            if cell["n"]:
                for key in ("cd", "voxel_iou", "fscore"):
                    assert math.isfinite(cell[key]), (name, key)
    assert results["baseline"]["All"]["n"] == 2
    assert "## Per object" in (tmp_path / "out" / "tables.md").read_text()

    # a mesh changed after the dataset was made: eval refuses, naming the file
    trimesh.creation.box((0.05, 0.04, 0.09)).export(folder / "crate.obj")
    capsys.readouterr()
    assert main(["eval", "--config", str(config), "--out", str(tmp_path / "again")]) == 2
    err = capsys.readouterr().err
    assert "crate.obj" in err and "changed" in err and "sha256" in err
    assert len(err.strip().splitlines()) == 1
