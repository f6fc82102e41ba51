"""Evaluation metrics against closed forms: spheres, boxes, planes, translated point sets.

Closed forms used below (point-to-surface distances, derivations in the comments):

- concentric spheres of radii r₁, r₂: every distance is |r₁ − r₂|;
- equal spheres of radius r shifted by d ≤ r: the distance from a point at polar angle θ to
  the other sphere is |ρ − r| with ρ² = r² + d² − 2rd cos θ; cos θ is uniform, so ρ has
  density ρ / (2rd) on [r − d, r + d], giving mean |ρ − r| = d / 2, mean (ρ − r)² = d² / 3
  and P(|ρ − r| < τ) = τ / d (τ ≤ d) — precision = recall = F-score.
"""

import igl
import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from physgen_ros.eval.metrics import (
    FSCORE_THRESHOLD,
    MAX_VOXEL_CELLS,
    chamfer_distance,
    earth_movers_distance,
    evaluate_reconstruction,
    fscore,
    is_valid_mesh,
    normal_consistency,
    sample_surface,
    shape_emd,
    shape_normalization,
    voxel_iou,
)
from physgen_ros.eval.occupancy import _cell_range, _column_parity, _prepare
from physgen_ros.eval.pose_metrics import (
    aabb_iou_3d,
    add_s_accuracy,
    add_s_points,
    add_s_pose,
    icp_rotation_error,
    kabsch,
    object_diameter,
    rotation_angle_deg,
)

CENTER = np.array([0.02, -0.01, 0.40])  # a hand-held object ~40 cm in front of the camera
# The rotation tests use a generic axis: no symmetry plane of the box contains it.
AXIS = np.array([1.0, 2.0, 3.0]) / np.sqrt(14.0)
EMD_FLOOR = 0.07  # measured sampling floor of 2048-point EMD on identical meshes, + margin


def sphere(radius, center=CENTER):
    m = trimesh.creation.icosphere(subdivisions=4, radius=radius)
    return m.vertices + center, m.faces


def box(extents, center=CENTER):
    m = trimesh.creation.box(extents)
    return m.vertices + center, m.faces


def rotated(vertices, rotvec, about):
    rot = Rotation.from_rotvec(rotvec).as_matrix()
    return (vertices - about) @ rot.T + about


BOX = box((0.10, 0.06, 0.03))


@pytest.fixture(scope="module")
def shifted_spheres():
    """GT sphere r = 5 cm and the same sphere shifted by d = 1 cm along x (d / L = 0.1)."""
    gt = sphere(0.05)
    pred = (gt[0] + [0.01, 0.0, 0.0], gt[1])
    return pred, gt, evaluate_reconstruction(*pred, *gt, seed=0)


# ------------------------------------------------------------------- shape metrics
def test_identical_meshes_score_perfectly():
    r = evaluate_reconstruction(*BOX, *BOX)
    # Point-to-surface distances: zero up to rounding, no sampling floor.
    assert max(r["cd"], r["cd_l1"], r["add_s"]) < 1e-12
    assert r["nc"] == pytest.approx(1.0) and r["fscore"] == 1.0
    assert r["voxel_iou"] == 1.0 and r["iou_3d"] == 1.0 and r["add_s_01"] == 1.0
    assert r["icp_rot_deg"] < 1e-3
    assert 0.0 < r["emd"] < EMD_FLOOR  # sampling floor of independent samples, not zero
    assert r["scale_m"] == pytest.approx(0.10)
    assert r["diameter_m"] == pytest.approx(np.sqrt(0.10**2 + 0.06**2 + 0.03**2))


def test_normalisation_puts_the_ground_truth_in_the_unit_cube():
    norm = shape_normalization(BOX[0])
    u = norm.apply(BOX[0])
    assert np.abs(u).max(axis=0) == pytest.approx([0.5, 0.3, 0.15])
    assert norm.scale == pytest.approx(0.10)


def test_concentric_spheres_cd_is_the_radius_gap():
    gt, pred = sphere(0.05), sphere(0.055)
    gap = 0.005 / 0.10  # |r₁ − r₂| / L, L = the GT's longest side = 2 r
    assert chamfer_distance(*pred, *gt, squared=False) == pytest.approx(gap, rel=0.02)
    assert chamfer_distance(*pred, *gt) == pytest.approx(gap**2, rel=0.04)
    assert normal_consistency(*pred, *gt) > 0.995


def test_shifted_spheres_match_the_closed_forms(shifted_spheres):
    pred, gt, r = shifted_spheres
    d = 0.1  # shift / L
    assert r["cd_l1"] == pytest.approx(d / 2, rel=0.02)
    assert r["cd"] == pytest.approx(d**2 / 3, rel=0.03)
    assert r["precision"] == pytest.approx(FSCORE_THRESHOLD / d, abs=0.01)
    assert r["recall"] == pytest.approx(FSCORE_THRESHOLD / d, abs=0.01)
    # ADD-S: the symmetric mean distance d/2 [m] over the diameter 2r
    assert r["add_s_m"] == pytest.approx(0.005, rel=0.02)
    assert r["add_s"] == pytest.approx(0.005 / 0.10, rel=0.02) and r["add_s_01"] == 1.0
    # Axis-aligned boxes of side 2r shifted by d: (2r − d) / (2r + d)
    assert r["iou_3d"] == pytest.approx(0.09 / 0.11, rel=1e-3)
    # Solid IoU: lens volume π (4R + s)(2R − s)² / 12 of two unit-diameter balls
    big_r, s = 0.5, d
    lens = np.pi * (4 * big_r + s) * (2 * big_r - s) ** 2 / 12
    assert r["voxel_iou"] == pytest.approx(lens / (2 * 4 / 3 * np.pi * big_r**3 - lens), abs=0.01)
    # The standalone functions are the same computation.
    assert chamfer_distance(*pred, *gt) == r["cd"]
    assert fscore(*pred, *gt) == r["fscore"]


def test_fscore_threshold_behaviour():
    gt = sphere(0.05)
    below = (gt[0] + [0.0015, 0.0, 0.0], gt[1])  # d / L = 0.015 < 0.02: every point is in
    above = (gt[0] + [0.004, 0.0, 0.0], gt[1])  # d / L = 0.04: F = τ / d = 0.5
    assert fscore(*below, *gt) == 1.0
    assert fscore(*above, *gt) == pytest.approx(0.5, abs=0.015)
    assert fscore(*above, *gt, threshold=0.05) == 1.0


def test_voxel_iou_of_overlapping_boxes():
    extents = (0.10, 0.08, 0.06)
    gt = box(extents)
    pitch = 0.10 / 64  # one lattice cell in metres (64 cells across the GT's longest side)
    # Shift by whole cells along x: the box faces stay on cell faces, so the count is exact,
    # and the prediction leaves the unit cube (the lattice extends to it).
    s = 8 * pitch
    pred = box(extents, CENTER + [s, 0.0, 0.0])
    assert voxel_iou(*pred, *gt) == pytest.approx((0.10 - s) / (0.10 + s), rel=1e-12)
    # A generic shift: exact up to the lattice's resolution.
    t = np.array([0.0123, -0.0071, 0.0])
    pred = box(extents, CENTER + t)
    inter = (0.10 - abs(t[0])) * (0.08 - abs(t[1])) * 0.06
    assert voxel_iou(*pred, *gt) == pytest.approx(
        inter / (2 * 0.10 * 0.08 * 0.06 - inter), abs=0.02
    )
    # Disjoint boxes; a prediction thinner than a cell.
    assert voxel_iou(*box(extents, CENTER + [0.2, 0, 0]), *gt) == 0.0
    assert voxel_iou(*box((0.0005, 0.0005, 0.0005), CENTER + [0.0007, 0, 0]), *gt) == 0.0


def test_voxel_iou_of_a_huge_prediction_uses_its_volume():
    gt = box((0.10, 0.08, 0.06))
    pred = box((0.40, 0.32, 0.24))  # 4× the ground truth, concentric: IoU = 1 / 64
    cells = np.prod(np.array([0.40, 0.32, 0.24]) / (0.10 / 64))
    assert cells > MAX_VOXEL_CELLS  # the volume fallback path
    assert voxel_iou(*pred, *gt) == pytest.approx(1 / 64, rel=0.02)


def _lattice_mesh(vertices_q, faces, pitch):
    """A mesh given in lattice units (cell centres at integers) as a prepared `_Mesh`."""
    return _prepare((np.asarray(vertices_q, float) + 0.5) * pitch - 0.5, faces, "mesh")


def test_column_parity_through_edges_and_vertices():
    # Columns run exactly through the vertices and edges of these solids (corners on lattice
    # centres, z faces between centres); ties go to the face the column would enter when moved
    # by (ε, ε²), so the counts are exact and no column ends inside the solid.
    pitch = 1 / 64
    m = trimesh.creation.box((2, 2, 2))
    faces = m.faces
    lo, hi = np.array([-12, -12, -8]), np.array([13, 13, 9])
    cols = np.stack(
        np.meshgrid(np.arange(lo[0], hi[0]), np.arange(lo[1], hi[1]), indexing="ij"), axis=-1
    ).astype(float)
    x, y = cols[..., 0] + 1e-6, cols[..., 1] + 1e-9
    layers = (np.arange(lo[2], hi[2]) > -4.5) & (np.arange(lo[2], hi[2]) < 3.5)
    box_q = m.vertices * [10, 6, 4] + [0, 0, -0.5]  # x, y ∈ [-10, 10] × [-6, 6]
    diamond = box_q.copy()  # the box turned by 45°: corners (±8, 0), (0, ±8)
    diamond[:, 0], diamond[:, 1] = (
        (m.vertices[:, 0] + m.vertices[:, 1]) * 4,
        (m.vertices[:, 1] - m.vertices[:, 0]) * 4,
    )
    for verts, inside_xy in (
        (box_q, (np.abs(x) < 10) & (np.abs(y) < 6)),
        (diamond, np.abs(x) + np.abs(y) < 8),
    ):
        occ = _column_parity(_lattice_mesh(verts, faces, pitch), pitch, lo, hi)
        np.testing.assert_array_equal(occ, inside_xy[..., None] & layers)


def test_column_parity_equals_the_winding_number_on_a_noisy_mesh():
    from scipy import ndimage

    from physgen_ros.geometry.sdf import sdf_to_mesh_normalized

    rng = np.random.default_rng(3)
    u = np.linspace(-1, 1, 32)
    z, y, x = np.meshgrid(u, u, u, indexing="ij")
    noise = ndimage.gaussian_filter(rng.standard_normal((32, 32, 32)), 1.0)
    sdf = np.sqrt(x**2 + y**2 + z**2) - 0.6 + 1.5 * noise
    mesh = _prepare(*sdf_to_mesh_normalized(sdf.astype(np.float32)), "mesh")
    assert mesh.closed and len(mesh.faces) > 5000
    pitch = 1 / 24
    lo, hi = _cell_range(mesh, pitch)
    occ = _column_parity(mesh, pitch, lo, hi)
    idx = np.argwhere(np.ones(hi - lo, bool))
    winding = igl.fast_winding_number(mesh.vertices, mesh.faces, (idx + lo + 0.5) * pitch - 0.5)
    assert 0.05 < occ.mean() < 0.95
    np.testing.assert_array_equal(occ.ravel(), winding > 0.5)


def test_normal_consistency_of_tilted_planes():
    square = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float) * 0.05 + CENTER
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    tilted = rotated(square, np.radians(30) * np.array([1.0, 0.0, 0.0]), CENTER)
    # Every closest face of the other plane has the other plane's normal: |n·n'| = cos 30°.
    assert normal_consistency(tilted, faces, square, faces) == pytest.approx(np.cos(np.radians(30)))


def test_emd_of_a_translated_point_set_is_the_translation():
    pts = np.random.default_rng(0).normal(size=(400, 3))
    t = np.array([0.3, -0.2, 0.1])
    # For any bijection π, Σ‖a_i + t − a_π(i)‖ ≥ ‖Σ (a_i + t − a_π(i))‖ = N‖t‖: identity wins.
    assert earth_movers_distance(pts + t, pts) == pytest.approx(np.linalg.norm(t), rel=1e-9)
    perm = np.random.default_rng(1).permutation(len(pts))
    assert earth_movers_distance(pts[perm], pts) == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(ValueError, match="equal-size"):
        earth_movers_distance(pts, pts[:-1])


def test_shape_emd_of_a_shifted_sphere(shifted_spheres):
    pred, gt, r = shifted_spheres
    # The true EMD of two translated copies of a surface is the translation (0.1 here); a
    # finite sample reads a little lower (measured: 0.092).
    assert r["emd"] == pytest.approx(0.1, abs=0.015)
    assert shape_emd(*pred, *gt) == r["emd"]


# -------------------------------------------------------------------- pose metrics
def test_icp_rot_recovers_a_known_rotation():
    pred = (rotated(BOX[0], np.radians(15) * AXIS, CENTER), BOX[1])
    r = evaluate_reconstruction(*pred, *BOX)
    # Initialised at the predicted pose, the correction undoes exactly the 15° error.
    assert r["icp_rot_deg"] == pytest.approx(15.0, abs=0.01)
    assert r["add_s"] > 0.01 and r["iou_3d"] < 1.0 and r["cd"] > 0.0
    pts, _ = sample_surface(*pred, 3000, seed=1)
    assert icp_rotation_error(pts, *BOX) == pytest.approx(15.0, abs=0.01)


def test_rotation_about_a_symmetry_axis_costs_nothing():
    cyl = trimesh.creation.cylinder(radius=0.03, height=0.10, sections=128)
    gt = (cyl.vertices + CENTER, cyl.faces)
    pred = (rotated(gt[0], np.radians(30) * np.array([0.0, 0.0, 1.0]), CENTER), gt[1])
    r = evaluate_reconstruction(*pred, *gt)
    assert r["add_s"] < 1e-3 and r["icp_rot_deg"] < 0.05 and r["voxel_iou"] > 0.99
    # PoseCNN's form on the model's vertices: a turn by whole sections maps the cylinder's
    # vertices onto themselves (ADD-S = 0); the same turn moves a box's by millimetres.
    turn = Rotation.from_rotvec(11 * 2 * np.pi / 128 * np.array([0.0, 0.0, 1.0])).as_matrix()
    assert add_s_pose(cyl.vertices, turn, CENTER, np.eye(3), CENTER) < 1e-12
    box_model, _ = sample_surface(*box((0.10, 0.06, 0.03), np.zeros(3)), 4000, seed=0)
    assert add_s_pose(box_model, turn, CENTER, np.eye(3), CENTER) > 0.003


def test_add_s_point_forms_and_accuracy():
    gt = np.random.default_rng(2).normal(size=(300, 3))
    assert add_s_points(gt, gt) == 0.0 and add_s_points(gt, gt, symmetric=True) == 0.0
    # One far outlier in the prediction moves only the prediction → GT direction.
    pred = np.vstack([gt, [[100.0, 0.0, 0.0]]])
    assert add_s_points(pred, gt) == 0.0 and add_s_points(pred, gt, symmetric=True) > 0.1
    assert add_s_accuracy(0.05) == 1.0 and add_s_accuracy(0.1) == 0.0
    assert add_s_accuracy([0.05, 0.2, 0.09]) == pytest.approx(2 / 3)


def test_aabb_iou_3d_of_boxes():
    cube = np.array([[0, 0, 0], [1, 1, 1]], float)
    assert aabb_iou_3d(cube + [0.5, 0, 0], cube) == pytest.approx(0.5 / 1.5)
    assert aabb_iou_3d(cube + [0.5, 0.5, 0.5], cube) == pytest.approx(0.125 / 1.875)
    assert aabb_iou_3d(cube + [2, 0, 0], cube) == 0.0
    with pytest.raises(ValueError, match="zero volume"):
        aabb_iou_3d(np.zeros((2, 3)), np.ones((2, 3)))


def test_rotation_helpers():
    rng = np.random.default_rng(3)
    for angle in (1e-6, 0.3, 2.0, np.pi - 1e-3):
        rot = Rotation.from_rotvec(angle * AXIS).as_matrix()
        assert rotation_angle_deg(rot) == pytest.approx(np.degrees(angle), rel=1e-6)
    src = rng.normal(size=(50, 3))
    rot = Rotation.from_rotvec([0.4, -0.2, 0.9]).as_matrix()
    r_est, t_est = kabsch(src, src @ rot.T + [1.0, 2.0, 3.0])
    assert np.allclose(r_est, rot) and np.allclose(t_est, [1.0, 2.0, 3.0])
    assert object_diameter(BOX[0]) == pytest.approx(np.sqrt(0.1**2 + 0.06**2 + 0.03**2))


# ------------------------------------------------------------------- determinism, input
def test_evaluation_is_deterministic():
    pred = (rotated(BOX[0], np.radians(10) * AXIS, CENTER) + [0.003, 0, 0], BOX[1])
    counts = {"n_surface_points": 2000, "n_emd_points": 256, "n_icp_points": 500}
    first = evaluate_reconstruction(*pred, *BOX, seed=7, **counts)
    assert evaluate_reconstruction(*pred, *BOX, seed=7, **counts) == first
    assert evaluate_reconstruction(*pred, *BOX, seed=8, **counts)["emd"] != first["emd"]


def test_invalid_meshes_are_flagged_and_rejected():
    v, f = BOX
    assert is_valid_mesh(v, f)
    nan_v = v.copy()
    nan_v[0, 0] = np.nan
    bad = [
        (np.zeros((0, 3)), np.zeros((0, 3), int)),  # empty
        (nan_v, f),
        (v, f + len(v)),  # indices out of range
        (v, f.astype(float)),
        (v[:, :2], f),
        (np.zeros((3, 3)), np.array([[0, 1, 2]])),  # only a zero-area triangle
        ([[0, 0], [1]], f),  # ragged
    ]
    for bv, bf in bad:
        assert not is_valid_mesh(bv, bf)
    with pytest.raises(ValueError, match="prediction"):
        evaluate_reconstruction(nan_v, f, *BOX)
    with pytest.raises(ValueError, match="ground truth"):
        evaluate_reconstruction(*BOX, v, f + len(v))
    with pytest.raises(ValueError, match="seed"):
        chamfer_distance(*BOX, *BOX, seed=-1)
    with pytest.raises(ValueError, match="threshold"):
        fscore(*BOX, *BOX, threshold=0.0)
