"""Dataset generation end to end: determinism, resume, masks, occlusion, SDF signs, bags."""

import json

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from msg_adapters.bag_layout import TOPICS
from msg_adapters.image import image_to_rgb
from physgen_ros.data.bags import sample_to_bag
from physgen_ros.data.generate import GenerateConfig, generate, mesh_split, parse_shard
from physgen_ros.data.grasps import GraspConfig
from physgen_ros.data.samples import SampleConfig
from physgen_ros.data.shapes import rebuild_object
from physgen_ros.data.storage import ShardedDataset
from physgen_ros.geometry.grid import GridPlacement
from physgen_ros.geometry.sdf import mesh_to_sdf
from physgen_ros.hand.description import HandDescription
from physgen_ros.touch.sensor_file import load_sensor_file

FAST = dict(
    sample=SampleConfig(volume_resolution=64, image_width=160, image_height=120),
    grasp=GraspConfig(candidates=12, steps=120),
)
GRASP = GenerateConfig(kind="grasp", objects=1, views=2, grasps_per_object=2, seed=1, **FAST)
PRETRAIN = GenerateConfig(kind="pretrain", objects=2, views=3, seed=5, **FAST)


@pytest.fixture(scope="module")
def grasp_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("grasp")
    summary = generate(GRASP, out, workers=1, progress=False)
    assert summary["samples_written"] >= 2
    return out


@pytest.fixture(scope="module")
def pretrain_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("pretrain")
    generate(PRETRAIN, out, workers=1, progress=False)
    return out


def test_same_seed_same_bytes_and_resume(grasp_dir, tmp_path):
    again = generate(GRASP, tmp_path, workers=1, progress=False)
    for name in ("shard_00000.npz", "shard_00000.json", "dataset.json"):
        assert (tmp_path / name).read_bytes() == (grasp_dir / name).read_bytes()
    # a rerun finds the shard complete and does nothing; other arguments are refused
    assert generate(GRASP, tmp_path, workers=1, progress=False)["shards_done"] == 0
    assert again["shards_done"] == 1
    with pytest.raises(ValueError, match="different arguments"):
        generate(GenerateConfig(**{**GRASP.to_dict(), "seed": 6, **FAST}), tmp_path, progress=False)


def test_grasp_samples_are_consistent(grasp_dir):
    ds = ShardedDataset(grasp_dir)
    for i in range(len(ds)):
        a, meta = ds[i]
        placement = GridPlacement.from_dict(meta["placement"])
        assert 0.0 <= meta["occlusion_ratio"] <= 1.0
        # masks: visible object and hand are disjoint, the canvas I is black outside them
        assert not (a["object_mask"] & a["hand_mask"]).any()
        union = a["cond_object_mask"] | a["cond_hand_mask"]
        assert (a["cond_image"][union == 0] == 0).all()
        assert a["object_mask"].sum() >= 30
        # the object SDF is negative at the object's centre, positive at the grid corner
        obj = rebuild_object(meta["object"])
        pose = np.asarray(meta["camera_T_object"])
        centre = pose[:3, :3] @ obj.mesh.bounds.mean(0) + pose[:3, 3]
        ix, iy, iz = np.round(placement.metric_to_index(centre)).astype(int)
        assert a["object_sdf"][iz, iy, ix] < 0 and a["object_sdf"][0, 0, 0] > 0
        # and matches the slow exact SDF of the posed mesh in the band
        posed = obj.mesh.copy().apply_transform(pose)
        exact = mesh_to_sdf(posed.vertices, posed.faces, placement)
        band = np.abs(exact) < 2 * placement.voxel_size_normalized
        err = np.abs(a["object_sdf"].astype(np.float32) - exact)[band]
        assert err.mean() <= 0.05 * placement.voxel_size_normalized
        # the hand is inside its own SDF at the contacts' link side: contacts sit on both
        assert len(a["contact_points"]) == len(meta["contact_taxels"]) >= 1
        assert placement.contains(a["contact_points"]).all()
        # scene canonicalisation: padding p = 2 voxels is kept by both SDFs
        for key in ("object_sdf", "hand_sdf"):
            inside = a[key] < 0
            assert not inside[:2].any() and not inside[-2:].any()


def test_pretrain_samples(pretrain_dir):
    ds = ShardedDataset(pretrain_dir)
    assert len(ds) == 6
    for i in range(len(ds)):
        a, meta = ds[i]
        assert meta["kind"] == "pretrain" and meta["occlusion_ratio"] == 0.0
        assert "hand_sdf" not in a and not a["cond_hand_mask"].any()
        assert 0.5 <= meta["similarity"]["scale"] <= 1.0
        inside = a["object_sdf"] < 0
        assert inside.any() and not inside[:2].any() and not inside[:, :, -2:].any()


def test_sample_bag_carries_the_node_topics(grasp_dir, tmp_path):
    arrays, meta = ShardedDataset(grasp_dir)[0]
    desc = HandDescription.load("icub_left_hand_mk3")
    out = sample_to_bag(
        arrays,
        meta,
        tmp_path / "bag",
        load_sensor_file(desc.sensors_path()),
        desc.root_link,
        object_mesh=rebuild_object(meta["object"]).mesh,
    )
    with AnyReader([out]) as reader:
        assert {c.topic for c in reader.connections} == {t for t, _ in TOPICS.values()}
        for conn, t, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
            assert stamp == t
            if conn.topic == "camera/image":
                assert msg.header.frame_id == "camera_color_optical_frame"
                np.testing.assert_array_equal(image_to_rgb(msg), arrays["rgb"])
            if conn.topic == "tactile":
                assert msg.header.frame_id == desc.root_link
    assert json.loads((out / "ground_truth.json").read_text())["camera_T_object"]
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with next(out.glob("*.mcap")).open("rb") as fh:
        decoded = list(
            make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages()
        )
    assert len(decoded) == len(TOPICS) * 3
    with pytest.raises(ValueError, match="exists"):
        sample_to_bag(arrays, meta, out, load_sensor_file(), desc.root_link)


def test_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="views must be ≥ 1"):
        GenerateConfig(kind="grasp", objects=1, views=0)
    with pytest.raises(ValueError, match="mesh folder not found"):
        GenerateConfig(kind="grasp", objects=1, views=1, mesh_folder=str(tmp_path / "none"))
    with pytest.raises(ValueError, match="kind must be"):
        GenerateConfig(kind="video", objects=1, views=1)
    with pytest.raises(ValueError, match="i/N"):
        parse_shard("3")
    with pytest.raises(ValueError, match="0 ≤ i < N"):
        parse_shard("4/4")
    (tmp_path / "bad.obj").write_text("this is not a mesh")
    with pytest.raises(ValueError, match=r"bad\.obj"):
        generate(
            GenerateConfig(kind="pretrain", objects=1, views=1, mesh_folder=str(tmp_path)),
            tmp_path / "out",
            workers=1,
            progress=False,
        )


def test_mesh_split_holds_out_a_fixed_tenth(tmp_path):
    names = [f"m{i:02d}" for i in range(43)]
    val, train = mesh_split(names, "val"), mesh_split(names, "train")
    assert val == ["m05", "m15", "m25", "m35"]  # every tenth from the sixth, by name
    assert sorted(val + train) == names and not set(val) & set(train)
    assert mesh_split(names, "all") == names
    with pytest.raises(ValueError, match="mesh split must be"):
        mesh_split(names, "test")
    with pytest.raises(ValueError, match="needs a mesh folder"):
        GenerateConfig(kind="grasp", objects=1, views=1, mesh_split="val")


def test_a_folder_written_before_mesh_split_resumes(tmp_path):
    cfg = GenerateConfig(kind="grasp", objects=1, views=1)
    old = {k: v for k, v in cfg.to_dict().items() if k != "mesh_split"}
    tmp_path.mkdir(exist_ok=True)
    (tmp_path / "dataset.json").write_text(json.dumps(old))
    # shard 1 of 2 holds no object of a one-object set: only the arguments are checked
    generate(cfg, tmp_path, (1, 2), workers=1, progress=False)
    with pytest.raises(ValueError, match="different arguments"):
        generate(GenerateConfig(kind="grasp", objects=1, views=1, seed=3), tmp_path, (1, 2),
                 workers=1, progress=False)


def test_views_whose_footprint_is_under_a_canvas_pixel_are_redrawn():
    # a flat utensil seen edge-on has a sub-pixel footprint no canvas can show; such a view
    # used to stop a whole dataset (fit_sprite raises), now it is redrawn
    from physgen_ros.data.samples import _degenerate

    assert _degenerate((31.44, 46.63, 32.23, 105.04))  # a case met in a real run: 0.79 px wide
    assert _degenerate((10.0, 20.0, 40.0, 20.5))
    assert not _degenerate((10.0, 20.0, 11.0, 21.0))
