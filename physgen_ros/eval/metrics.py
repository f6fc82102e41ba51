"""Reconstruction metrics (paper Tables 1, 4) and the per-sample evaluation (the physical
diagnostics, interpenetration and contact residual, are ``inference.diagnostics``).

Normalisation (fixed; :func:`shape_normalization` is the one place it is defined)
    Shape metrics are computed after one similarity taken from the ground truth alone and
    applied to both meshes: ``u = (p − c) / L`` with ``c`` the centre and ``L`` the longest
    side of the ground-truth mesh's axis-aligned box in the camera frame. The ground truth
    then fits the unit cube [-0.5, 0.5]³ (TRELLIS/Amodal3R practice) and the F-score
    threshold 0.02 is 2 % of the object's longest side. There is no rotation and no
    per-mesh rescaling or ICP (which SAM 3D applies before its shape metrics): the paper's
    claim is a metric-scale, pose-aware reconstruction, so scale and placement errors must
    stay in CD/F/IoU/EMD. The paper's numbers support this reading: across all 12 rows of its
    Table 2 and the matching rows of Table 1, ADD-S ≈ 0.45 · √CD (ratio 0.39–0.57), whereas
    ADD-S / CD varies from 1.2 to 4.0 — i.e. ADD-S and CD measure the same errors, and CD is
    a *squared* distance in a frame of about the object's size (with [-1, 1]³ the implied
    mean/RMS distance ratio would be ≥ 0.9, implausibly uniform errors; with the unit cube
    it is ≈ 0.5–0.6). This is our inference from the tables; the paper does not state it.

Definitions (``P``: samples of the prediction, ``G``: of the ground truth; distances are
point-to-*surface*, ``d(x, S)`` to the closest point of the other mesh, so identical meshes
score exactly 0 and there is no sampling noise floor; point-to-point on 10⁶ samples, as SAM 3D
does, has the same limit)
    - CD = ½ (mean_P d² + mean_G d²): squared L2, each direction averaged, the two averaged.
      ``cd_l1`` is the same with unsquared distances (concentric spheres: |r₁ − r₂| / L).
    - NC = ½ (mean_P |n·n'| + mean_G |n·n'|), n' the normal of the closest face.
    - F@τ: precision = share of P within τ of the ground truth, recall = share of G within τ
      of the prediction, F = 2PR / (P + R); τ = 0.02.
    - Voxel IoU: solid occupancy (ray parity for closed meshes, else generalised winding
      number > ½) at the centres of a lattice of pitch 1/64 (64 cells across the ground
      truth's longest side, the paper's R), extended beyond the unit cube wherever the
      prediction reaches. The parity is taken along the lattice's z columns, one ray per
      column for all its cells (exact, float64; ≈ 0.1 s for a 10⁵-face marching-cubes mesh
      over 3·10⁶ cells, where a ray per cell took 15 s).
    - EMD: exact optimal bijection (``linear_sum_assignment``) between 2048 samples of each
      surface, mean unsquared matched distance. Sampling floor measured on identical meshes
      (2048 points, 3 seeds): sphere 0.037–0.048, cube 0.057–0.060, against table values
      0.16–0.41; a true EMD of 0.1 (translated sphere) reads 0.092. ≈ 0.4–0.6 s per pair.
      (Farthest-point subsampling halves the floor but under-samples thin double walls,
      e.g. mugs, so it is not used.)
    - Pose metrics (3D IoU, ICP-Rot, ADD-S, ADD-S@0.1) are SAM 3D's, see
      :mod:`physgen_ros.eval.pose_metrics`; computed in the camera frame in metres (ADD-S is
      also reported in metres as ``add_s_m``; ``add_s`` is divided by the ground-truth
      diameter).

Sampling is area-weighted with explicit seeds (independent streams per mesh and per metric);
same inputs and seed give the same numbers.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import igl
import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial.distance import cdist

from physgen_ros.eval.occupancy import _cell_range, _Mesh, _occupancy, _prepare
from physgen_ros.eval.pose_metrics import (
    ADDS_THRESHOLD,
    aabb_iou_3d,
    add_s_normalised,
    icp_rotation_error,
    object_diameter,
)
from physgen_ros.geometry.sdf import check_points

FSCORE_THRESHOLD = 0.02
N_SURFACE_POINTS = 20_000
N_EMD_POINTS = 2048
N_ICP_POINTS = 5000
VOXEL_RESOLUTION = 64
# A prediction whose box holds more lattice cells than this (≈ 2.5× the ground truth's
# longest side) is counted by its enclosed volume instead of cell by cell.
MAX_VOXEL_CELLS = 16 * VOXEL_RESOLUTION**3
_STREAM_PRED, _STREAM_GT, _STREAM_EMD_PRED, _STREAM_EMD_GT, _STREAM_ICP = range(5)


# --------------------------------------------------------------------------- meshes
def is_valid_mesh(vertices: Any, faces: Any) -> bool:
    """Whether a prediction can be evaluated (paper: "Only valid output meshes are considered").

    Valid: ``(V, 3)`` finite vertices, ``(F, 3)`` integer faces indexing them, at least one
    triangle of positive area. Callers skip invalid predictions and report how many there were.
    """
    try:
        _prepare(vertices, faces, "mesh")
    except (ValueError, TypeError):
        return False
    return True


def _rng(seed: int, stream: int) -> np.random.Generator:
    if int(seed) != seed or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed}")
    return np.random.default_rng([int(seed), stream])


def _sample(mesh: _Mesh, count: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    if int(count) != count or count < 1:
        raise ValueError(f"sample count must be a positive integer, got {count}")
    cdf = np.cumsum(mesh.areas)
    face = np.minimum(np.searchsorted(cdf, rng.random(count) * cdf[-1], side="right"), len(cdf) - 1)
    r1, r2 = rng.random((2, count))
    s = np.sqrt(r1)  # √r₁ makes the barycentric samples uniform over each triangle
    tri = mesh.vertices[mesh.faces[face]]
    pts = (
        (1 - s)[:, None] * tri[:, 0]
        + (s * (1 - r2))[:, None] * tri[:, 1]
        + (s * r2)[:, None] * tri[:, 2]
    )
    return pts, face


def sample_surface(
    vertices: Any, faces: Any, count: int, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """Area-uniform random points on a mesh surface.

    Returns
    -------
    points : (count, 3) ndarray, the mesh's unit and frame
    normals : (count, 3) ndarray, unit normals of the sampled faces
    """
    mesh = _prepare(vertices, faces, "mesh")
    pts, face = _sample(mesh, count, _rng(seed, 0))
    return pts, mesh.normals[face]


# -------------------------------------------------------------------- normalisation
@dataclass(frozen=True)
class ShapeNormalization:
    """The similarity ``u = (p − center) / scale`` that puts the ground truth in [-0.5, 0.5]³.

    Attributes
    ----------
    center : (3,) ndarray
        Centre of the ground truth's axis-aligned box, camera frame [m].
    scale : float
        Longest side of that box [m]; one normalised unit is ``scale`` metres.
    """

    center: np.ndarray
    scale: float

    def apply(self, points: Any) -> np.ndarray:
        """Camera-frame points [m] ``(..., 3)`` → normalised shape coordinates."""
        return (np.asarray(points, dtype=np.float64) - self.center) / self.scale


def shape_normalization(gt_vertices: Any) -> ShapeNormalization:
    """The fixed normalisation of every shape metric, from the ground-truth vertices [m]."""
    g = check_points(gt_vertices, "gt_vertices")
    lo, hi = g.min(axis=0), g.max(axis=0)
    scale = float((hi - lo).max())
    if scale <= 0.0:
        raise ValueError("the ground-truth mesh has no extent")
    return ShapeNormalization(center=0.5 * (lo + hi), scale=scale)


class _Pair:
    """A prediction and its ground truth, validated and normalised once for all metrics."""

    def __init__(self, pred_vertices: Any, pred_faces: Any, gt_vertices: Any, gt_faces: Any):
        self.pred_m = _prepare(pred_vertices, pred_faces, "prediction")
        self.gt_m = _prepare(gt_vertices, gt_faces, "ground truth")
        self.norm = shape_normalization(self.gt_m.vertices)
        self.pred, self.gt = (
            _Mesh(
                self.norm.apply(m.vertices),
                m.faces,
                m.normals,
                m.areas / self.norm.scale**2,
                m.input_faces,
            )
            for m in (self.pred_m, self.gt_m)
        )

    def surface_terms(self, n_points: int, seed: int) -> tuple[np.ndarray, ...]:
        """Point-to-surface distances [normalised units] and |n · n'| in both directions."""
        out = []
        for src, dst, stream in (
            (self.pred, self.gt, _STREAM_PRED),
            (self.gt, self.pred, _STREAM_GT),
        ):
            pts, face = _sample(src, n_points, _rng(seed, stream))
            sq, closest_face, _ = igl.point_mesh_squared_distance(pts, dst.vertices, dst.faces)
            closest_face = np.asarray(closest_face).reshape(-1)
            dots = np.abs(np.sum(src.normals[face] * dst.normals[closest_face], axis=1))
            out += [np.sqrt(np.maximum(sq, 0.0)), dots]
        return tuple(out)  # dist_pred, dot_pred, dist_gt, dot_gt


# ------------------------------------------------------------------- shape metrics
def chamfer_distance(
    pred_vertices: Any,
    pred_faces: Any,
    gt_vertices: Any,
    gt_faces: Any,
    *,
    squared: bool = True,
    n_points: int = N_SURFACE_POINTS,
    seed: int = 0,
) -> float:
    """Chamfer distance in normalised units (module docstring): squared by default, the
    table's CD; ``squared=False`` gives the L1 variant. Meshes in the camera frame [m]."""
    d_p, _, d_g, _ = _Pair(pred_vertices, pred_faces, gt_vertices, gt_faces).surface_terms(
        n_points, seed
    )
    power = 2 if squared else 1
    return float(0.5 * (np.mean(d_p**power) + np.mean(d_g**power)))


def normal_consistency(
    pred_vertices: Any,
    pred_faces: Any,
    gt_vertices: Any,
    gt_faces: Any,
    *,
    n_points: int = N_SURFACE_POINTS,
    seed: int = 0,
) -> float:
    """Normal consistency in [0, 1] (1: parallel normals everywhere); meshes in metres."""
    _, n_p, _, n_g = _Pair(pred_vertices, pred_faces, gt_vertices, gt_faces).surface_terms(
        n_points, seed
    )
    return float(0.5 * (n_p.mean() + n_g.mean()))


def _fscore(d_p: np.ndarray, d_g: np.ndarray, threshold: float) -> tuple[float, float, float]:
    precision, recall = float(np.mean(d_p < threshold)), float(np.mean(d_g < threshold))
    total = precision + recall
    return (2 * precision * recall / total if total > 0 else 0.0), precision, recall


def fscore(
    pred_vertices: Any,
    pred_faces: Any,
    gt_vertices: Any,
    gt_faces: Any,
    *,
    threshold: float = FSCORE_THRESHOLD,
    n_points: int = N_SURFACE_POINTS,
    seed: int = 0,
) -> float:
    """F-score at ``threshold`` normalised units (0.02 = 2 % of the GT's longest side)."""
    if not np.isfinite(threshold) or threshold <= 0:
        raise ValueError(f"threshold must be positive, got {threshold}")
    d_p, _, d_g, _ = _Pair(pred_vertices, pred_faces, gt_vertices, gt_faces).surface_terms(
        n_points, seed
    )
    return _fscore(d_p, d_g, threshold)[0]


def _voxel_iou(pair: _Pair, resolution: int) -> float:
    pitch = 1.0 / resolution
    g_lo, g_hi = _cell_range(pair.gt, pitch)
    gt_occ = _occupancy(pair.gt, pitch, g_lo, g_hi)
    n_gt = int(np.count_nonzero(gt_occ))
    if n_gt == 0:
        raise ValueError("the ground-truth mesh encloses no voxel centre: is it closed?")
    lo, hi = _cell_range(pair.pred, pitch)
    if np.prod(hi - lo) <= MAX_VOXEL_CELLS:
        pred_occ = _occupancy(pair.pred, pitch, lo, hi)
        n_pred = int(np.count_nonzero(pred_occ))
        # the prediction's cells on the ground truth's box
        a, b = np.maximum(lo, g_lo), np.minimum(hi, g_hi)
        if np.any(b <= a):
            return 0.0
        p_part = pred_occ[tuple(slice(s, e) for s, e in zip(a - lo, b - lo, strict=True))]
        g_part = gt_occ[tuple(slice(s, e) for s, e in zip(a - g_lo, b - g_lo, strict=True))]
        inter = int(np.count_nonzero(p_part & g_part))
    else:
        inter = int(
            np.count_nonzero(_occupancy(pair.pred, pitch, g_lo, g_hi, where=gt_occ) & gt_occ)
        )
        # Enclosed volume by the divergence theorem, in cells (exact for closed meshes).
        tri = pair.pred.vertices[pair.pred.faces]
        volume = abs(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum()) / 6
        n_pred = max(volume / pitch**3, inter)
    return inter / (n_pred + n_gt - inter)


def voxel_iou(
    pred_vertices: Any,
    pred_faces: Any,
    gt_vertices: Any,
    gt_faces: Any,
    *,
    resolution: int = VOXEL_RESOLUTION,
) -> float:
    """Volumetric IoU of the two solids on the normalised lattice (module docstring)."""
    if int(resolution) != resolution or resolution < 2:
        raise ValueError(f"resolution must be an integer ≥ 2, got {resolution}")
    return _voxel_iou(_Pair(pred_vertices, pred_faces, gt_vertices, gt_faces), int(resolution))


def earth_movers_distance(points_a: Any, points_b: Any) -> float:
    """Exact EMD between two equal-size point sets: ``min_π (1/N) Σ ‖a_i − b_π(i)‖``.

    ``O(N³)`` time and ``O(N²)`` memory (2048 points: ≈ 0.4 s); unit of the input.
    """
    a = check_points(points_a, "points_a")
    b = check_points(points_b, "points_b")
    if len(a) != len(b):
        raise ValueError(f"EMD needs equal-size sets, got {len(a)} and {len(b)} points")
    cost = cdist(a, b)
    rows, cols = linear_sum_assignment(cost)
    return float(cost[rows, cols].mean())


def _emd(pair: _Pair, n_points: int, seed: int) -> float:
    pts_p, _ = _sample(pair.pred, n_points, _rng(seed, _STREAM_EMD_PRED))
    pts_g, _ = _sample(pair.gt, n_points, _rng(seed, _STREAM_EMD_GT))
    return earth_movers_distance(pts_p, pts_g)


def shape_emd(
    pred_vertices: Any,
    pred_faces: Any,
    gt_vertices: Any,
    gt_faces: Any,
    *,
    n_points: int = N_EMD_POINTS,
    seed: int = 0,
) -> float:
    """EMD between surface samples of the two meshes, normalised units."""
    return _emd(_Pair(pred_vertices, pred_faces, gt_vertices, gt_faces), n_points, seed)


# ------------------------------------------------------------------ one evaluation
def evaluate_reconstruction(
    pred_vertices: Any,
    pred_faces: Any,
    gt_vertices: Any,
    gt_faces: Any,
    *,
    seed: int = 0,
    n_surface_points: int = N_SURFACE_POINTS,
    n_emd_points: int = N_EMD_POINTS,
    n_icp_points: int = N_ICP_POINTS,
) -> dict[str, float]:
    """All reconstruction and pose metrics of one prediction against its ground truth.

    Parameters
    ----------
    pred_vertices, pred_faces
        Predicted mesh in the camera frame [m] (its pose is the predicted pose).
    gt_vertices, gt_faces
        Ground-truth mesh at its true pose, camera frame [m]; should be closed (voxel IoU).
    seed : int
        Seed of every sampling step; the protocol fixes the counts to the defaults.

    Returns
    -------
    dict with ``cd`` (squared), ``cd_l1``, ``nc``, ``fscore`` (F@0.02), ``precision``,
    ``recall``, ``voxel_iou``, ``emd`` — normalised units, module docstring — and ``iou_3d``,
    ``icp_rot_deg``, ``add_s`` (÷ GT diameter), ``add_s_m`` [m], ``add_s_01`` (1.0 when
    ``add_s < 0.1``), ``diameter_m``, ``scale_m`` (the normalisation's unit, metres).

    Raises ``ValueError`` for any invalid input; check predictions with :func:`is_valid_mesh`
    first and count the invalid ones.
    """
    pair = _Pair(pred_vertices, pred_faces, gt_vertices, gt_faces)
    d_p, n_p, d_g, n_g = pair.surface_terms(n_surface_points, seed)
    f, precision, recall = _fscore(d_p, d_g, FSCORE_THRESHOLD)
    scale = pair.norm.scale
    diameter = object_diameter(pair.gt_m.vertices)
    add_s_m = 0.5 * (d_p.mean() + d_g.mean()) * scale  # SAM 3D's symmetric ADD-S, metres
    add_s = add_s_normalised(add_s_m, diameter)
    # ICP runs in the normalised frame: a uniform scale leaves its rotation unchanged.
    icp_points, _ = _sample(pair.pred, n_icp_points, _rng(seed, _STREAM_ICP))
    return {
        "cd": float(0.5 * (np.mean(d_p**2) + np.mean(d_g**2))),
        "cd_l1": float(0.5 * (d_p.mean() + d_g.mean())),
        "nc": float(0.5 * (n_p.mean() + n_g.mean())),
        "fscore": f,
        "precision": precision,
        "recall": recall,
        "voxel_iou": _voxel_iou(pair, VOXEL_RESOLUTION),
        "emd": _emd(pair, n_emd_points, seed),
        "iou_3d": aabb_iou_3d(pair.pred_m.vertices, pair.gt_m.vertices),
        "icp_rot_deg": icp_rotation_error(icp_points, pair.gt.vertices, pair.gt.faces),
        "add_s": add_s,
        "add_s_m": float(add_s_m),
        "add_s_01": float(add_s < ADDS_THRESHOLD),
        "diameter_m": diameter,
        "scale_m": scale,
    }
