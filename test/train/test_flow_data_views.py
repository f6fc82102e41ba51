"""Training examples that fuse several frames of a grasp: the stored views' lifted evidence
through the hand root, by the function the live path calls; one frame is today's."""

import numpy as np

from physgen_ros.geometry.camera import Intrinsics
from physgen_ros.geometry.fused import FrameEvidence, fused_lifted_evidence, relative_pose
from physgen_ros.geometry.grid import GridPlacement
from physgen_ros.geometry.lifted import lifted_evidence
from physgen_ros.geometry.render import look_at
from physgen_ros.train.flow_data import sample_lifted_evidence

INTR = Intrinsics.from_fov(80, 60, 60.0)


def _view(eye, seed):
    rng = np.random.default_rng(seed)
    camera_T_root = np.linalg.inv(look_at(np.asarray(eye, float), np.zeros(3)))
    arrays = {"object_mask": (rng.random((60, 80)) < 0.5).astype(np.uint8),
              "hand_mask": (rng.random((60, 80)) < 0.1).astype(np.uint8),
              "contact_points": np.zeros((0, 3), np.float32)}
    meta = {"intrinsics": {**INTR.__dict__, "distortion": []},
            "camera_T_root": camera_T_root.tolist()}
    return arrays, meta


def test_a_stored_example_fuses_its_grasps_other_views_like_the_live_path():
    ref, other = _view([0.0, -0.4, 0.0], 0), _view([0.4, 0.0, 0.05], 1)
    placement = GridPlacement(np.array([0.0, 0.0, 0.4]), 0.08, np.eye(3), 16)
    one = sample_lifted_evidence(*ref, placement)
    want_one = lifted_evidence(ref[0]["object_mask"], ref[0]["hand_mask"], INTR, placement)
    np.testing.assert_array_equal(one, want_one)
    two = sample_lifted_evidence(*ref, placement, others=[other])
    ref_T = relative_pose(ref[1]["camera_T_root"], other[1]["camera_T_root"])
    want = fused_lifted_evidence(
        [FrameEvidence(ref[0]["object_mask"], ref[0]["hand_mask"], INTR),
         FrameEvidence(other[0]["object_mask"], other[0]["hand_mask"], INTR, ref_T)], placement)
    np.testing.assert_array_equal(two, want)
    assert two[2].sum() > one[2].sum()  # the second view carves
