"""Pose metrics of the paper's Table 2: 3D IoU, ICP-Rot, ADD-S and ADD-S@0.1.

All inputs are in one common frame. In evaluation that is the camera optical frame in metres
(DESIGN.md); every quantity here is either unitless, in degrees, or in the unit of the input
points. The definitions follow SAM 3D (Chen et al., 2025, appendix D.3.2 "Layout metrics"),
the paper's reference for these metrics:

- **3D IoU**: intersection over union of the two shapes' *axis-aligned* bounding boxes in the
  common (camera) frame. Axis-aligned, as SAM 3D uses, so that the metric needs no canonical
  object frame (the prediction has none) and penalises a wrong orientation through the box's
  change of extent.
- **ICP-Rot**: with both shapes posed (prediction at its predicted pose, ground truth at its
  true pose), rigid ICP aligns the prediction to the ground truth starting from the identity,
  i.e. from the predicted pose; ICP-Rot is the rotation angle of that ICP correction, degrees.
  Symmetric objects get no penalty for a rotation about a symmetry axis, since ICP has
  nothing to correct there.
- **ADD-S** (Xiang et al., PoseCNN, 2018): mean distance from each ground-truth-posed point to
  the closest predicted-posed point. SAM 3D, which predicts shape and pose jointly, symmetrises
  it (mean of both directions) and divides by the ground-truth diameter
  ``d = max ‖x − y‖`` over ground-truth points; ADD-S@0.1 is the per-sample indicator
  ``ADD-S < 0.1``, i.e. the distance is below 10 % of the ground-truth diameter.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.spatial import ConvexHull, QhullError, cKDTree
from scipy.spatial.distance import pdist

from physgen_ros.eval.closest_point import MeshClosestPoints, MovingClosestPoints
from physgen_ros.geometry.grid import check_rotation
from physgen_ros.geometry.sdf import check_mesh, check_points

ADDS_THRESHOLD = 0.1
ICP_MAX_ITERATIONS = 100
# ICP stops once an update rotates by less than this [rad] and moves by less than this
# fraction of the source's extent: well below any angle a table reports (0.01°).
ICP_STEP_TOLERANCE = 1e-7


def rotation_angle_deg(rotation: Any) -> float:
    """Angle of a rotation matrix, degrees in [0, 180].

    Uses ``atan2(|axis · sin θ|, cos θ)`` rather than ``arccos((tr R − 1) / 2)``, which loses
    all precision for the small angles a good pose has.
    """
    r = check_rotation(rotation)
    skew = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    return float(np.degrees(np.arctan2(0.5 * np.linalg.norm(skew), 0.5 * (np.trace(r) - 1.0))))


def kabsch(source: Any, target: Any) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares rigid transform with ``target ≈ R · source + t`` (Kabsch/Umeyama, no scale).

    Parameters
    ----------
    source, target : (N, 3) array_like
        Corresponding points, same unit and frame.

    Returns
    -------
    rotation : (3, 3) ndarray, proper (det = +1)
    translation : (3,) ndarray, unit of the input
    """
    src = check_points(source, "source", min_count=3)
    dst = check_points(target, "target", min_count=3)
    if src.shape != dst.shape:
        raise ValueError(f"source {src.shape} and target {dst.shape} must correspond 1:1")
    cs, cd = src.mean(axis=0), dst.mean(axis=0)
    u, _, vt = np.linalg.svd((src - cs).T @ (dst - cd))
    # The sign fix keeps a proper rotation when the best orthogonal map is a reflection.
    sign = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    rot = vt.T @ np.diag([1.0, 1.0, sign]) @ u.T
    return rot, cd - rot @ cs


def icp_to_mesh(
    source_points: Any,
    target_vertices: Any,
    target_faces: Any,
    max_iterations: int = ICP_MAX_ITERATIONS,
) -> tuple[np.ndarray, np.ndarray, int]:
    """Rigid point-to-surface ICP of a point set onto a triangle mesh, from the identity.

    Each iteration pairs every source point with its closest point on the target *surface*
    (not with target samples, so there is no sampling noise in the target and a perfect
    match converges to a zero residual), then applies the Kabsch update. All correspondences
    are kept (no distance gate): the result then depends on no tuning threshold.

    Parameters
    ----------
    source_points : (N, 3) array_like
        Points of the shape to move (the prediction), common frame.
    target_vertices : (V, 3) array_like
    target_faces : (F, 3) array_like of int
    max_iterations : int

    Returns
    -------
    rotation : (3, 3) ndarray
    translation : (3,) ndarray
        The correction ``x ↦ R x + t`` that aligns the source to the target.
    iterations : int
        Iterations run.
    """
    src = check_points(source_points, "source_points", min_count=3)
    v, f = check_mesh(target_vertices, target_faces)
    if int(max_iterations) < 1:
        raise ValueError(f"max_iterations must be ≥ 1, got {max_iterations}")
    extent = float(np.ptp(src, axis=0).max()) or 1.0
    rot, trans, cur = np.eye(3), np.zeros(3), src.copy()
    # The same closest points as libigl's query (a test), several times faster: the points
    # move little per iteration and keep their nearby faces (eval/closest_point.py).
    surface = MovingClosestPoints(MeshClosestPoints(v, f))
    iterations = 0
    while iterations < int(max_iterations):
        iterations += 1
        _, _, closest = surface(cur)
        d_rot, d_trans = kabsch(cur, closest)
        cur = cur @ d_rot.T + d_trans
        rot, trans = d_rot @ rot, d_rot @ trans + d_trans
        small_turn = np.radians(rotation_angle_deg(d_rot)) < ICP_STEP_TOLERANCE
        if small_turn and np.linalg.norm(d_trans) < ICP_STEP_TOLERANCE * extent:
            break
    return rot, trans, iterations


def icp_rotation_error(
    pred_points: Any,
    gt_vertices: Any,
    gt_faces: Any,
    max_iterations: int = ICP_MAX_ITERATIONS,
) -> float:
    """ICP-Rot [degrees]: angle of the ICP correction that aligns the posed prediction to the
    posed ground truth, ICP started at the predicted pose (SAM 3D, appendix D.3.2).

    Parameters
    ----------
    pred_points : (N, 3) array_like
        Surface samples of the prediction at its predicted pose (camera frame).
    gt_vertices, gt_faces
        Ground-truth mesh at its true pose, same frame.
    """
    rot, _, _ = icp_to_mesh(pred_points, gt_vertices, gt_faces, max_iterations)
    return rotation_angle_deg(rot)


def aabb_iou_3d(pred_points: Any, gt_points: Any) -> float:
    """3D IoU of the axis-aligned bounding boxes of two point sets (or mesh vertex sets).

    Parameters
    ----------
    pred_points, gt_points : (N, 3) array_like
        Same frame (camera frame, metres, in evaluation); IoU is unitless.

    Returns
    -------
    float in [0, 1]. Raises ``ValueError`` when both boxes have zero volume.
    """
    p = check_points(pred_points, "pred_points")
    g = check_points(gt_points, "gt_points")
    p_lo, p_hi, g_lo, g_hi = p.min(0), p.max(0), g.min(0), g.max(0)
    inter = float(np.prod(np.clip(np.minimum(p_hi, g_hi) - np.maximum(p_lo, g_lo), 0.0, None)))
    union = float(np.prod(p_hi - p_lo) + np.prod(g_hi - g_lo)) - inter
    if union <= 0.0:
        raise ValueError("both bounding boxes have zero volume: 3D IoU is undefined")
    return inter / union


def object_diameter(points: Any) -> float:
    """Diameter ``max ‖x − y‖`` of a point set (for a mesh, of its vertices), input unit.

    The maximum is attained on the convex hull, so only hull vertices are compared.
    """
    p = check_points(points, "points", min_count=2)
    try:
        p = p[ConvexHull(p).vertices]
    except QhullError:
        # Flat or degenerate sets have no 3D hull; compare all points (they are few or
        # the caller passed a planar shape, where the quadratic cost is acceptable).
        pass
    return float(pdist(p).max())


def add_s_points(pred_points: Any, gt_points: Any, symmetric: bool = False) -> float:
    """ADD-S between two posed point sets, in the unit of the input.

    Parameters
    ----------
    pred_points : (N, 3) array_like
        Model points at the predicted pose.
    gt_points : (M, 3) array_like
        Model points at the ground-truth pose.
    symmetric : bool
        False: PoseCNN's ADD-S, the mean over ground-truth points of the distance to the
        closest predicted point. True: SAM 3D's form for a predicted *shape*, the mean of that
        and the reverse direction.

    Returns
    -------
    float, not divided by the diameter (see :func:`add_s_normalised`).
    """
    p = check_points(pred_points, "pred_points")
    g = check_points(gt_points, "gt_points")
    gt_to_pred = float(cKDTree(p).query(g)[0].mean())
    if not symmetric:
        return gt_to_pred
    return 0.5 * (gt_to_pred + float(cKDTree(g).query(p)[0].mean()))


def add_s_pose(
    model_points: Any,
    rotation_pred: Any,
    translation_pred: Any,
    rotation_gt: Any,
    translation_gt: Any,
) -> float:
    """PoseCNN's ADD-S of one known model under a predicted and a ground-truth pose.

    ``x ↦ R x + t`` maps model coordinates to the camera frame; the result is in the unit of
    ``model_points`` and ``translation_*``.
    """
    m = check_points(model_points, "model_points")
    poses = []
    for rot, trans, name in (
        (rotation_pred, translation_pred, "pred"),
        (rotation_gt, translation_gt, "gt"),
    ):
        r = check_rotation(rot, f"rotation_{name}")
        t = np.asarray(trans, dtype=np.float64)
        if t.shape != (3,) or not np.isfinite(t).all():
            raise ValueError(f"translation_{name} must be a finite (3,) vector, got {t!r}")
        poses.append(m @ r.T + t)
    return add_s_points(poses[0], poses[1], symmetric=False)


def add_s_normalised(add_s: float, diameter: float) -> float:
    """ADD-S divided by the ground-truth diameter (SAM 3D's unitless ADD-S)."""
    if not np.isfinite(diameter) or diameter <= 0.0:
        raise ValueError(f"diameter must be positive and finite, got {diameter}")
    return float(add_s) / float(diameter)


def add_s_accuracy(add_s_unitless: Any, threshold: float = ADDS_THRESHOLD) -> float:
    """ADD-S@threshold: fraction of samples whose diameter-normalised ADD-S is below it.

    One sample gives its indicator (0.0 or 1.0); an array gives the fraction.
    """
    a = np.asarray(add_s_unitless, dtype=np.float64).reshape(-1)
    if a.size == 0 or not np.isfinite(a).all():
        raise ValueError("add_s values must be a non-empty finite array")
    return float(np.mean(a < threshold))
