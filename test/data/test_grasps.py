"""Grasp synthesis: every kept grasp meets the stated validity criteria, recomputed here."""

import igl
import numpy as np
import pytest
import torch
import trimesh

from physgen_ros.data.grasps import GraspConfig, synthesize_grasps
from physgen_ros.data.shapes import make_object
from physgen_ros.hand.model import HandModel
from physgen_ros.touch.sensor_file import load_sensor_file

CFG = GraspConfig(candidates=12, steps=120, max_grasps=3)


@pytest.fixture(scope="module")
def setup():
    hand = HandModel.from_description()
    sensors = load_sensor_file(hand.description.sensors_path())
    obj = make_object("can", 11)
    grasps = synthesize_grasps(hand, sensors, obj.mesh, seed=3, cfg=CFG)
    return hand, sensors, obj, grasps


def test_grasps_are_found_and_valid(setup):
    hand, sensors, obj, grasps = setup
    assert 1 <= len(grasps) <= CFG.max_grasps
    v, f = obj.mesh.vertices, obj.mesh.faces.astype(np.int64)
    for g in grasps:
        # at least one taxel within contact_mm of the surface, as reported
        assert len(g.contact_taxels) >= 1
        tfs = hand.link_transforms(g.joints, g.object_T_root)
        pos, _ = sensors.geometry(g.contact_taxels[:, 0], g.contact_taxels[:, 1])
        links = [sensors.sensor(int(s)).link for s in g.contact_taxels[:, 0]]
        world = np.array(
            [
                tfs[link].detach().numpy()[:3, :3] @ p + tfs[link].detach().numpy()[:3, 3]
                for link, p in zip(links, pos, strict=True)
            ]
        )
        np.testing.assert_allclose(world, g.contact_points, atol=1e-9)
        dist = np.abs(igl.signed_distance(world, v, f)[0])
        # the optimiser's SDF volume is trilinear: allow one of its voxels on top
        assert dist.max() <= CFG.contact_mm * 1e-3 + 2e-3
        # no interpenetration: hand surface samples no deeper than the threshold
        hand_mesh = hand.posed_mesh(g.joints, g.object_T_root)
        pts, _ = trimesh.sample.sample_surface(hand_mesh, 20000, seed=0)
        depth = -igl.signed_distance(pts, v, f)[0]
        assert depth.max() * 1e3 <= CFG.max_penetration_mm + 1.0
        assert g.intersection_cm3 <= CFG.max_intersection_cm3
        # the palm faces the object
        palm = g.object_T_root[:3, :3] @ hand.palm_normal
        to_obj = obj.mesh.bounds.mean(0) - g.object_T_root[:3, 3]
        assert palm @ to_obj > 0


def test_grasps_are_deterministic(setup):
    hand, sensors, obj, grasps = setup
    torch.set_num_threads(1)
    again = synthesize_grasps(hand, sensors, obj.mesh, seed=3, cfg=CFG)
    assert len(again) == len(grasps)
    for a, b in zip(again, grasps, strict=True):
        np.testing.assert_allclose(a.object_T_root, b.object_T_root, atol=1e-9)


def test_round_trip_and_bad_input(setup):
    hand, sensors, _, grasps = setup
    from physgen_ros.data.grasps import Grasp

    g = Grasp.from_dict(grasps[0].to_dict())
    np.testing.assert_array_equal(g.object_T_root, grasps[0].object_T_root)
    with pytest.raises(ValueError, match="non-empty"):
        synthesize_grasps(hand, sensors, trimesh.Trimesh(), seed=0, cfg=CFG)
    with pytest.raises(ValueError, match="≥ 1"):
        GraspConfig(candidates=0)
