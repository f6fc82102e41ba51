"""A frame's hand is rendered link by link (each link's own mesh at its FK pose, so its BVH is
built once), with the mask and depth of the merged posed hand mesh."""

from dataclasses import replace

import numpy as np

from physgen_ros.data.samples import sample_observation
from physgen_ros.geometry.render import SceneItem, render
from physgen_ros.inference.frames import pose_frame


def test_the_hand_rendered_link_by_link_is_the_merged_posed_hand(grasp_sample):
    hand, sensors, arrays, meta = grasp_sample
    obs = replace(sample_observation(arrays, meta), hand_mask=None)  # rendered from FK
    frame = pose_frame(hand, sensors, obs)
    assert len(frame.hand_items) == len(hand.link_meshes) > 1
    merged = render(obs.intrinsics, [SceneItem(frame.hand_mesh, np.eye(4), "hand")])
    mask, depth = frame.hand_render()
    assert merged.hand_mask.sum() > 100
    np.testing.assert_array_equal(mask, merged.hand_mask)
    np.testing.assert_array_equal(frame.hand_mask, merged.hand_mask)  # the mask it made
    np.testing.assert_allclose(depth[mask], merged.depth[mask], atol=1e-5)
    assert not depth[~mask].any()
    # nearest surface: no hit is nearer than the nearest vertex of the posed hand
    assert depth[mask].min() >= np.asarray(frame.hand_mesh.vertices)[:, 2].min() - 1e-6


def test_every_frame_renders_the_model_s_own_link_meshes(grasp_sample):
    hand, sensors, arrays, meta = grasp_sample
    obs = sample_observation(arrays, meta)
    moved = replace(obs, camera_T_root=obs.camera_T_root @ _shifted(0.01))
    a, b = pose_frame(hand, sensors, obs), pose_frame(hand, sensors, moved)
    own = list(hand.link_meshes.values())
    for items in (a.hand_items, b.hand_items):
        assert all(i.mesh is m for i, m in zip(items, own, strict=True))  # BVHs reused
        assert all(item.role == "hand" for item in items)
    # only the poses differ: by the root's shift
    np.testing.assert_allclose(b.hand_items[0].pose, moved.camera_T_root @ np.linalg.inv(
        obs.camera_T_root) @ a.hand_items[0].pose, atol=1e-9)


def _shifted(dx: float) -> np.ndarray:
    t = np.eye(4)
    t[0, 3] = dx
    return t
