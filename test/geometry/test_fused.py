"""Fused evidence of several frames against closed forms: a sphere seen from two orthogonal
views carves to the intersection of their viewing cones; what any view sees as free stays
free; one frame is today's single-view volume; contacts of one grasp seen twice count once."""

import numpy as np
import pytest
from closed_forms import camera_looking_at_origin, sphere_mask

from physgen_ros.geometry.camera import Intrinsics
from physgen_ros.geometry.fused import (
    FrameEvidence,
    fused_contacts,
    fused_lifted_evidence,
    relative_pose,
    viewpoint_angle_deg,
)
from physgen_ros.geometry.grid import GridPlacement
from physgen_ros.geometry.lifted import PIXEL_FREE, lifted_evidence, pixel_classes, point_pixels

INTR = Intrinsics.from_fov(160, 120, 60.0)
RADIUS = 0.05
DIST = 0.4


_camera_T_root = camera_looking_at_origin


def _sphere_frame(camera_T_root: np.ndarray, camera_ref_T_root: np.ndarray) -> FrameEvidence:
    centre = camera_T_root[:3, 3]  # the sphere sits at the root's origin
    return FrameEvidence(
        sphere_mask(INTR, centre, RADIUS), None, INTR,
        relative_pose(camera_ref_T_root, camera_T_root),
    )


def _half_angle_margin(points_cam: np.ndarray, centre_cam: np.ndarray) -> np.ndarray:
    """Angle of each point's ray off the ray to the sphere centre minus the cone's half angle
    [rad] (< 0 inside the viewing cone)."""
    c = centre_cam / np.linalg.norm(centre_cam)
    p = points_cam / np.linalg.norm(points_cam, axis=-1, keepdims=True)
    return np.arccos(np.clip(p @ c, -1, 1)) - np.arcsin(RADIUS / np.linalg.norm(centre_cam))


def test_a_sphere_seen_from_two_orthogonal_views_carves_to_the_intersection_of_its_cones():
    ref = _camera_T_root([0.0, -DIST, 0.0])
    side = _camera_T_root([DIST, 0.0, 0.0])  # 90° around the sphere
    frames = [_sphere_frame(ref, ref), _sphere_frame(side, ref)]
    frames[0] = FrameEvidence(frames[0].object_mask, None, INTR)  # the reference: no pose
    assert viewpoint_angle_deg(frames[1].ref_T_frame, ref[:3, 3]) == pytest.approx(90.0)
    placement = GridPlacement(ref[:3, 3], 0.08, np.eye(3), 32)
    visible, hidden, free, outside = fused_lifted_evidence(frames, placement)

    pts_ref = placement.metric_points().reshape(-1, 3)
    side_T_ref = np.linalg.inv(frames[1].ref_T_frame)
    pts_side = pts_ref @ side_T_ref[:3, :3].T + side_T_ref[:3, 3]
    m_ref = _half_angle_margin(pts_ref, ref[:3, 3])
    m_side = _half_angle_margin(pts_side, side[:3, 3])
    pixel = 1.0 / INTR.fx  # nearest-pixel lookup: a pixel's angle of slack at the boundary
    in_both = (m_ref < -pixel) & (m_side < -pixel)
    out_of_one = (m_ref > pixel) | (m_side > pixel)
    assert in_both.sum() > 500 and out_of_one.sum() > 5000
    visible, free = visible.ravel(), free.ravel()
    assert (visible[in_both] == 1).all() and (free[in_both] == 0).all()
    assert (visible[out_of_one] == 0).all() and (free[out_of_one] == 1).all()
    # the intersection is bounded in depth, unlike one view's cone
    column = visible.reshape(32, 32, 32)[:, 16, 16]
    assert 0 < column.sum() < 32 and column[0] == 0 and column[-1] == 0
    assert (hidden == 0).all() and (outside == 0).all()


def test_a_voxel_free_in_any_view_is_free_in_the_fusion():
    rng = np.random.default_rng(3)
    ref = _camera_T_root([0.0, -DIST, 0.05])
    placement = GridPlacement(ref[:3, 3], 0.1, np.eye(3), 24)
    frames = [FrameEvidence(rng.random((120, 160)) < 0.7, rng.random((120, 160)) < 0.2, INTR)]
    for eye in ([0.3, -0.3, 0.1], [-0.35, -0.2, -0.1]):
        cam = _camera_T_root(eye)
        frames.append(FrameEvidence(rng.random((120, 160)) < 0.7, rng.random((120, 160)) < 0.2,
                                    INTR, relative_pose(ref, cam)))
    fused = fused_lifted_evidence(frames, placement)
    assert ((fused[:3].sum(0) + fused[3]) <= 1).all()  # the channels stay exclusive
    free = fused[2].ravel()
    pts = placement.metric_points().reshape(-1, 3)
    for f in frames:
        pose = np.eye(4) if f.ref_T_frame is None else np.linalg.inv(f.ref_T_frame)
        rows, cols, inside = point_pixels(INTR, pts @ pose[:3, :3].T + pose[:3, 3])
        classes = pixel_classes(f.object_mask, f.hand_mask, INTR)
        seen_free = inside & (classes[rows, cols] == PIXEL_FREE)
        assert seen_free.sum() > 100 and (free[seen_free] == 1).all()


@pytest.mark.parametrize("with_anchor", [False, True])
def test_one_frame_is_exactly_the_single_view_volume(with_anchor):
    rng = np.random.default_rng(0)
    obj, hand = rng.random((120, 160)) < 0.3, rng.random((120, 160)) < 0.2
    placement = GridPlacement(np.array([0.0, 0.01, 0.4]), 0.08, np.eye(3), 32)
    anchor = np.array([[0.0, 0.0, 0.41], [0.01, 0.0, 0.39]]) if with_anchor else None
    one = fused_lifted_evidence([FrameEvidence(obj, hand, INTR)], placement, anchor)
    np.testing.assert_array_equal(one, lifted_evidence(obj, hand, INTR, placement, anchor))
    same = fused_lifted_evidence([FrameEvidence(obj, hand, INTR, np.eye(4))], placement, anchor)
    np.testing.assert_array_equal(same, one)


def test_the_same_frame_twice_changes_nothing():
    rng = np.random.default_rng(1)
    obj, hand = rng.random((120, 160)) < 0.3, rng.random((120, 160)) < 0.2
    placement = GridPlacement(np.array([0.0, 0.0, 0.4]), 0.08, np.eye(3), 16)
    frame = FrameEvidence(obj, hand, INTR)
    twice = fused_lifted_evidence([frame, FrameEvidence(obj, hand, INTR, np.eye(4))], placement)
    np.testing.assert_array_equal(twice, lifted_evidence(obj, hand, INTR, placement))


def test_relative_pose_goes_through_the_hand_root():
    ref, k = _camera_T_root([0.0, -DIST, 0.0]), _camera_T_root([DIST, 0.0, 0.1])
    ref_T_k = relative_pose(ref, k)
    p_root = np.array([0.01, -0.02, 0.03])  # a point fixed in the hand
    p_k = k[:3, :3] @ p_root + k[:3, 3]
    np.testing.assert_allclose(ref_T_k[:3, :3] @ p_k + ref_T_k[:3, 3],
                               ref[:3, :3] @ p_root + ref[:3, 3], atol=1e-12)
    with pytest.raises(ValueError, match="camera_k_T_root"):
        relative_pose(ref, np.full((4, 4), np.nan))


def test_contacts_of_the_same_grasp_count_once_and_new_ones_are_added():
    ref, k = _camera_T_root([0.0, -DIST, 0.0]), _camera_T_root([DIST, 0.0, 0.1])
    root_pts = np.array([[0.02, 0.0, 0.0], [-0.02, 0.0, 0.0]])
    in_ref = root_pts @ ref[:3, :3].T + ref[:3, 3]
    in_k = np.vstack([root_pts, [[0.0, 0.03, 0.0]]]) @ k[:3, :3].T + k[:3, 3]
    frames = [FrameEvidence(np.ones((2, 2), bool), None, INTR, None, in_ref),
              FrameEvidence(np.ones((2, 2), bool), None, INTR, relative_pose(ref, k), in_k)]
    fused = fused_contacts(frames)
    assert fused.shape == (3, 3)
    np.testing.assert_array_equal(fused[:2], in_ref)  # the reference's exactly
    new = ref[:3, :3] @ np.array([0.0, 0.03, 0.0]) + ref[:3, 3]
    np.testing.assert_allclose(fused[2], new, atol=1e-12)
    assert fused_contacts([FrameEvidence(np.ones((2, 2), bool), None, INTR)]).shape == (0, 3)
    with pytest.raises(ValueError, match="NaN"):
        fused_contacts([FrameEvidence(np.ones((2, 2), bool), None, INTR, None,
                                      np.full((1, 3), np.nan))])


def test_fusion_refuses_a_posed_reference_and_no_frames():
    placement = GridPlacement(np.array([0.0, 0.0, 0.4]), 0.08, np.eye(3), 8)
    obj = np.ones((120, 160), bool)
    with pytest.raises(ValueError, match="at least"):
        fused_lifted_evidence([], placement)
    moved = np.eye(4)
    moved[0, 3] = 0.1
    with pytest.raises(ValueError, match="reference"):
        fused_lifted_evidence([FrameEvidence(obj, None, INTR, moved)], placement)


def test_the_space_between_the_camera_and_the_fingers_it_sees_is_free():
    from physgen_ros.geometry.fused import in_front_of_hand

    placement = GridPlacement(np.array([0.0, 0.0, 0.4]), 0.08, np.eye(3), 16)
    hand = np.zeros((120, 160), bool)
    hand[:, :80] = True  # the hand covers the left half of the image, 0.4 m away
    obj = np.zeros_like(hand)
    obj[50:70, 70:90] = True  # the object in front of it at the centre
    depth = np.where(hand, 0.4, 0.0)
    free = in_front_of_hand([FrameEvidence(obj, hand, INTR, hand_depth=depth)], placement)
    pts = placement.metric_points()
    uv = INTR.project(pts.reshape(-1, 3)).reshape(*pts.shape[:3], 2)
    on_hand = (np.round(uv[..., 0]) < 80) & ~((np.round(uv[..., 1]) >= 50)
                                              & (np.round(uv[..., 1]) < 70)
                                              & (np.round(uv[..., 0]) >= 70))
    nearer = pts[..., 2] < 0.4 - placement.voxel_size
    np.testing.assert_array_equal(free, on_hand & nearer)
    assert free.sum() > 100
    # no depth image, or no hand mask: no evidence
    assert not in_front_of_hand([FrameEvidence(obj, hand, INTR)], placement).any()
    assert not in_front_of_hand([FrameEvidence(obj, None, INTR, hand_depth=depth)],
                                placement).any()
