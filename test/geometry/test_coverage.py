"""Silhouette coverage and the fill of uncovered rays against closed forms: a ball covers its
own silhouette from every side, half a ball half of it from the side it was cut on; a ball
without its top cap, seen from two orthogonal views, gets the cap's piece of the views' hull
back (both views' rays cross there) and nothing else."""

import numpy as np
import pytest
from closed_forms import camera_looking_at_origin, sphere_mask

from physgen_ros.geometry.camera import Intrinsics
from physgen_ros.geometry.coverage import fill_silhouettes, fill_uncovered, silhouette_coverage
from physgen_ros.geometry.fused import (
    FrameEvidence,
    fused_lifted_evidence,
    occupancy_to_sdf,
    relative_pose,
)
from physgen_ros.geometry.grid import GridPlacement

INTR = Intrinsics.from_fov(160, 120, 60.0)
RADIUS = 0.05
DIST = 0.4
RES = 32


_camera_T_root = camera_looking_at_origin


REF = _camera_T_root([0.0, -DIST, 0.0])
SIDE = _camera_T_root([DIST, 0.0, 0.0])  # 90° around the ball
PLACEMENT = GridPlacement(REF[:3, 3], 0.08, np.eye(3), RES)


def _frames() -> list[FrameEvidence]:
    ref = FrameEvidence(sphere_mask(INTR, REF[:3, 3], RADIUS), None, INTR)
    side = FrameEvidence(sphere_mask(INTR, SIDE[:3, 3], RADIUS), None, INTR,
                         relative_pose(REF, SIDE))
    return [ref, side]


def _root_points() -> np.ndarray:
    """Every voxel centre in the hand root's frame (the ball's), (R, R, R, 3)."""
    pts = PLACEMENT.metric_points().reshape(-1, 3)
    root_T_ref = np.linalg.inv(REF)
    return (pts @ root_T_ref[:3, :3].T + root_T_ref[:3, 3]).reshape(RES, RES, RES, 3)


def _ball() -> np.ndarray:
    return np.linalg.norm(_root_points(), axis=-1) < RADIUS


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / (a | b).sum())


def test_a_ball_covers_its_silhouette_and_half_a_ball_half_of_it_from_the_cut_side():
    frames = _frames()
    assert silhouette_coverage(_ball(), frames, PLACEMENT) == [pytest.approx(1.0, abs=0.03)] * 2
    # cut at the root's x = 0: the reference (looking along +y) sees x across its image and
    # loses half the disc; the side camera (looking along −x) sees the whole disc still
    half = _ball() & (_root_points()[..., 0] < 0)
    ref_cov, side_cov = silhouette_coverage(half, frames, PLACEMENT)
    assert ref_cov == pytest.approx(0.5, abs=0.08)
    assert side_cov == pytest.approx(1.0, abs=0.03)
    assert silhouette_coverage(np.zeros_like(half), frames, PLACEMENT) == [0.0, 0.0]


def test_the_missing_cap_seen_by_both_views_comes_back_from_the_hull_and_nothing_else():
    frames = _frames()
    hull = fused_lifted_evidence(frames, PLACEMENT)[2] == 0  # what no view saw through
    ball, z = _ball(), _root_points()[..., 2]
    capless = ball & (z < 0.5 * RADIUS)
    filled = fill_uncovered(capless, frames, PLACEMENT, hull, min_views=2)
    added = filled & ~capless
    assert added.sum() > 20
    assert (filled & ~hull).sum() == (capless & ~hull).sum()  # only hull voxels are added
    block = 1.5 * PLACEMENT.voxel_size * 2  # a coverage block is ~1.5 projected voxels
    assert z[added].min() > 0.5 * RADIUS - block  # only where the cap was
    assert _iou(filled, ball) > _iou(capless, ball) + 0.05
    assert min(silhouette_coverage(filled, frames, PLACEMENT)) > 0.97
    # a smaller hull bounds what is added
    low = hull & (z < 0.8 * RADIUS)
    assert not (fill_uncovered(capless, frames, PLACEMENT, low, 2) & ~low & ~capless).any()
    # a whole ball leaves nothing uncovered: nothing is added
    assert (fill_uncovered(ball, frames, PLACEMENT, hull, 2) == ball).all()


def test_a_piece_one_view_misses_needs_one_vote():
    frames = _frames()
    hull = fused_lifted_evidence(frames, PLACEMENT)[2] == 0
    half = _ball() & (_root_points()[..., 0] < 0)  # uncovered in the reference only
    assert (fill_uncovered(half, frames, PLACEMENT, hull, 2) == half).all()
    one = fill_uncovered(half, frames, PLACEMENT, hull, 1)
    assert (one & ~half).sum() > 20 and _iou(one, _ball()) > _iou(half, _ball())


def test_the_sdf_keeps_the_model_surface_and_joins_the_added_voxels():
    frames = _frames()
    hull = fused_lifted_evidence(frames, PLACEMENT)[2] == 0
    ball, z = _ball(), _root_points()[..., 2]
    capless = ball & (z < 0.5 * RADIUS)
    sdf = occupancy_to_sdf(capless)
    out = fill_silhouettes(sdf, frames, PLACEMENT, hull, 2)
    assert (out <= sdf).all()  # a union: nothing of the shape is removed
    assert ((out < 0) == fill_uncovered(capless, frames, PLACEMENT, hull, 2)).all()
    whole = occupancy_to_sdf(ball)
    assert np.array_equal(fill_silhouettes(whole, frames, PLACEMENT, hull, 2), whole)


def test_bad_arguments_are_refused():
    frames = _frames()
    with pytest.raises(ValueError, match="differ"):
        fill_uncovered(_ball(), frames, PLACEMENT, np.ones((4, 4, 4), bool))
    with pytest.raises(ValueError, match="min_views"):
        fill_uncovered(_ball(), frames, PLACEMENT, np.ones_like(_ball()), 0)


def test_a_small_added_piece_away_from_the_shape_is_dropped_and_the_rest_kept():
    from physgen_ros.geometry.coverage import MIN_PIECE_VOXELS, drop_specks

    occ = np.zeros((24, 24, 24), bool)
    occ[4:10, 4:10, 4:10] = True  # the shape
    added = np.zeros_like(occ)
    added[10, 4:6, 4:6] = True  # 4 voxels, touching the shape: kept
    added[16:17, 16:18, 16:18] = True  # 4 voxels, alone: dropped
    added[14:18, 2:6, 14:16] = True  # 32 voxels, alone: kept
    assert added[14:18, 2:6, 14:16].sum() == MIN_PIECE_VOXELS
    out = drop_specks(added, occ)
    assert out[10, 4:6, 4:6].all() and out[14:18, 2:6, 14:16].all()
    assert not out[16:17, 16:18, 16:18].any()
    assert out.sum() == added.sum() - 4
    assert not drop_specks(np.zeros_like(occ), occ).any()
