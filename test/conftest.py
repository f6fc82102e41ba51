"""Shared pytest setup: keep this minimal.

Each test process gets its own ROS_DOMAIN_ID (derived from the pid) so DDS tests of parallel
runs on this machine cannot see each other's topics.
"""

import os
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))  # blob_model, for any test

os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))


@pytest.fixture(scope="session")
def _can_grasp():
    """A small data-engine grasp of a can: (hand, sensors, object, grasp, volume, config)."""
    import torch

    from physgen_ros.data.grasps import GraspConfig, synthesize_grasps
    from physgen_ros.data.samples import SampleConfig
    from physgen_ros.data.shapes import make_object
    from physgen_ros.geometry.posed_sdf import build_object_volume
    from physgen_ros.hand.model import HandModel
    from physgen_ros.touch.sensor_file import load_sensor_file

    torch.manual_seed(0)
    torch.set_num_threads(1)
    hand = HandModel.from_description()
    sensors = load_sensor_file(hand.description.sensors_path())
    obj = make_object("can", 11)
    grasp = synthesize_grasps(
        hand, sensors, obj.mesh, seed=3, cfg=GraspConfig(candidates=12, steps=120, max_grasps=1)
    )[0]
    volume = build_object_volume(obj.mesh.vertices, obj.mesh.faces, resolution=48)
    return hand, sensors, obj, grasp, volume, SampleConfig(image_width=160, image_height=120)


def _views(can_grasp, n: int) -> list:
    import numpy as np

    from physgen_ros.data.samples import grasp_samples

    hand, sensors, obj, grasp, volume, cfg = can_grasp
    return list(grasp_samples(obj, volume, grasp, 0, hand, sensors, n, np.random.default_rng(0),
                              cfg))


@pytest.fixture(scope="session")
def grasp_sample(_can_grasp):
    """One small data-engine grasp sample of a can, shared by the pipeline and node tests:
    (hand, sensors, arrays, meta)."""
    arrays, meta = _views(_can_grasp, 1)[0]
    return _can_grasp[0], _can_grasp[1], arrays, meta


@pytest.fixture(scope="session")
def grasp_views(_can_grasp):
    """Three views of that grasp (the first is ``grasp_sample``'s): (hand, sensors,
    [(arrays, meta), ...])."""
    return _can_grasp[0], _can_grasp[1], _views(_can_grasp, 3)
