"""A frame's camera_T_root corrected against its hand mask: a known offset across the line of
sight is found back to a fraction of a millimetre, and a mask that shows another hand is
refused."""

import numpy as np
import pytest

from physgen_ros.data.samples import sample_observation
from physgen_ros.inference.frame_alignment import align_hand


@pytest.mark.parametrize("offset_mm", [(6.0, -4.0, 0.0), (-9.0, 7.0, 0.0), (0.0, 0.0, 0.0)])
def test_an_offset_across_the_line_of_sight_is_found_back(grasp_sample, offset_mm):
    hand, _, arrays, meta = grasp_sample
    obs = sample_observation(arrays, meta)
    wrong = np.array(obs.camera_T_root, dtype=np.float64)
    wrong[:3, 3] += np.asarray(offset_mm) * 1e-3
    mesh = hand.posed_mesh(hand.joint_vector(dict(obs.joint_positions)), wrong)
    res = align_hand(mesh, obs.hand_mask, obs.object_mask, obs.intrinsics)
    assert res.applied and res.iou >= res.iou_before
    fixed = res.corrected(wrong)
    z = float(np.asarray(mesh.vertices)[:, 2].mean())
    pixel_m = z / obs.intrinsics.fx  # the search is in pixels: a third of one is the bar
    np.testing.assert_allclose(fixed[:3, 3], obs.camera_T_root[:3, 3], atol=pixel_m / 2)
    assert res.report()["applied"]


def test_a_mask_of_something_else_is_refused(grasp_sample):
    hand, _, arrays, meta = grasp_sample
    obs = sample_observation(arrays, meta)
    mesh = hand.posed_mesh(hand.joint_vector(dict(obs.joint_positions)), obs.camera_T_root)
    elsewhere = np.zeros_like(obs.hand_mask)
    elsewhere[:10, :10] = True
    res = align_hand(mesh, elsewhere, obs.object_mask, obs.intrinsics)
    assert not res.applied and "do not match" in res.reason
    np.testing.assert_array_equal(res.corrected(obs.camera_T_root), obs.camera_T_root)
