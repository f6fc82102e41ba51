"""A grasp seen from a moving viewpoint as a bag: to-bag writes every frame's view and pose,
replay reads the poses from the bag (not the ground truth), gets the same frames back, and
its last frame fuses the earlier views of the grasp; a bag whose grasp changes midway fuses
only the frames of the last grasp."""

import json

import numpy as np
import pytest
from blob_model import blob_reconstructor
from rosbags.highlevel import AnyReader

from msg_adapters.transform import transform_to_matrix
from physgen_ros.data.bags import BagConfig, views_to_bag
from physgen_ros.replay.bag_replay import replay_bag


@pytest.fixture(scope="module")
def moving_bag(grasp_views, tmp_path_factory):
    hand, sensors, views = grasp_views
    out = views_to_bag(views, tmp_path_factory.mktemp("mv") / "bag", sensors, hand.root_link,
                       BagConfig(frames=3, rate_hz=2.0))
    return views, out


def test_to_bag_writes_each_frames_view_and_pose(moving_bag):
    views, bag = moving_bag
    with AnyReader([bag]) as reader:
        conn = next(c for c in reader.connections if c.topic == "camera_T_root")
        poses = [transform_to_matrix(reader.deserialize(raw, conn.msgtype))
                 for _, _, raw in reader.messages(connections=[conn])]
    assert len(poses) == 3
    for pose, (_, meta) in zip(poses, views, strict=True):
        np.testing.assert_allclose(pose, meta["camera_T_root"], atol=1e-9)
    gt = json.loads((bag / "ground_truth.json").read_text())
    assert [f["view_index"] for f in gt["frames"]] == [0, 1, 2]
    assert gt["view_index"] == 2  # the last frame's metadata, the reference of a replay


def test_replay_takes_the_bags_poses_and_fuses_the_grasps_frames(moving_bag, tmp_path):
    views, bag = moving_bag
    rec = blob_reconstructor(0)
    every = replay_bag(bag, rec, tmp_path / "every")
    assert every["reconstructed"] == 3
    assert [f["views"] for f in every["frames"]] == [1, 2, 3]
    for entry, (_, meta) in zip(every["frames"], views, strict=True):
        pose = json.loads((tmp_path / "every" / entry["folder"].split("/")[-1] /
                           "pose.json").read_text())["camera_T_root"]
        np.testing.assert_allclose(pose, meta["camera_T_root"], atol=1e-9)  # the bag's
    last = replay_bag(bag, rec, tmp_path / "last", last_only=True)
    assert last["reconstructed"] == 1 and last["frames"][0]["views"] == 3
    folder = tmp_path / "last" / "frame_0000"
    assert (folder / "views.png").stat().st_size > 0  # every fused view with the mesh on it


def test_a_grasp_that_changes_midway_fuses_only_the_last_grasps_frames(grasp_views, tmp_path):
    hand, sensors, views = grasp_views
    (a0, m0), rest = views[0], views[1:]
    moved = dict(m0["joints"])
    first = next(iter(moved))
    moved[first] = moved[first] + 0.2  # the fingers moved: another grasp
    changed = [(a0, {**m0, "joints": moved}), *rest]
    bag = views_to_bag(changed, tmp_path / "bag", sensors, hand.root_link,
                       BagConfig(frames=3, rate_hz=2.0))
    out = replay_bag(bag, blob_reconstructor(0), tmp_path / "out", last_only=True)
    pose = json.loads((tmp_path / "out" / "frame_0000" / "pose.json").read_text())
    assert pose["views"] == 2
    assert [f["fused"] for f in pose["frames"]] == [True, True, False]
    assert "another grasp" in pose["frames"][2]["reason"]
    assert out["frames"][0]["views"] == 2
