"""Exact closest points (eval/closest_point.py): closed forms, libigl's answers, and the ICP
of the evaluation unchanged by the faster query."""

import igl
import numpy as np
import pytest
import trimesh

from physgen_ros.eval.closest_point import MeshClosestPoints, MovingClosestPoints
from physgen_ros.eval.pose_metrics import icp_to_mesh, kabsch, rotation_angle_deg

TRIANGLE = (np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]), np.array([[0, 1, 2]]))


@pytest.mark.parametrize(
    "point, expected",
    [
        ([0.2, 0.3, 0.5], [0.2, 0.3, 0.0]),  # above the interior: the foot of the normal
        ([-1.0, -2.0, 0.3], [0.0, 0.0, 0.0]),  # beyond vertex a
        ([3.0, -0.5, 0.0], [1.0, 0.0, 0.0]),  # beyond vertex b
        ([0.5, -1.0, 2.0], [0.5, 0.0, 0.0]),  # beside edge ab
        ([1.0, 1.0, -1.0], [0.5, 0.5, 0.0]),  # beside the hypotenuse bc
        ([-0.5, 0.25, 0.0], [0.0, 0.25, 0.0]),  # beside edge ac
    ],
)
def test_closest_point_on_one_triangle_closed_forms(point, expected):
    sq, face, closest = MeshClosestPoints(*TRIANGLE).query(np.array([point]))
    np.testing.assert_allclose(closest[0], expected, atol=1e-15)
    assert face[0] == 0
    assert sq[0] == pytest.approx(np.sum((np.array(point) - expected) ** 2), abs=1e-15)


def test_a_triangle_without_area_counts_as_its_edges():
    v = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    for faces in ([[0, 1, 2]], [[0, 3, 1]]):  # collinear vertices; two that coincide
        _, _, closest = MeshClosestPoints(v, np.array(faces)).query(np.array([[0.5, 1.0, 0.0]]))
        np.testing.assert_allclose(closest[0], [0.5, 0.0, 0.0], atol=1e-15)


def _meshes():
    capsule = trimesh.creation.capsule(height=0.08, radius=0.03, count=[16, 16])
    torus = trimesh.creation.torus(major_radius=0.05, minor_radius=0.01)
    box = trimesh.creation.box([0.1, 0.05, 0.02])
    return [(m.vertices, m.faces) for m in (capsule, torus, box)]


@pytest.mark.parametrize("mesh", _meshes(), ids=["capsule", "torus", "box"])
def test_the_same_closest_points_as_libigl(mesh):
    v, f = np.asarray(mesh[0], float), np.asarray(mesh[1], np.int64)
    rng = np.random.default_rng(0)
    # near the surface, far from it, and inside (a torus' hole, a box's interior)
    pts = np.concatenate([v[rng.integers(0, len(v), 400)] + rng.normal(size=(400, 3)) * s
                          for s in (0.002, 0.05, 0.3)])
    ref_sq, _, ref_closest = igl.point_mesh_squared_distance(pts, v, f)
    query = MeshClosestPoints(v, f)
    sq, face, closest = query.query(pts)
    np.testing.assert_allclose(sq, ref_sq, rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(closest, ref_closest, atol=1e-12)
    # the named face holds the closest point
    _, _, on_face = MeshClosestPoints(v, f).query(pts, face)
    np.testing.assert_allclose(on_face, closest, atol=1e-12)
    # any hint, even a poor one, gives the same answer
    _, _, hinted = query.query(pts, rng.integers(0, len(f), len(pts)))
    np.testing.assert_allclose(hinted, closest, atol=1e-12)


def test_moving_points_get_the_answer_of_a_fresh_search_every_call():
    v, f = (np.asarray(a) for a in _meshes()[1])  # the torus: curved everywhere
    rng = np.random.default_rng(1)
    pts = v[rng.integers(0, len(v), 500)] + rng.normal(size=(500, 3)) * 0.01
    mesh = MeshClosestPoints(v, f)
    moving = MovingClosestPoints(mesh)
    step = np.array([1e-4, -2e-5, 5e-5])
    for k in range(30):  # small drifts (answered from the kept faces) and a few jumps
        pts = pts + (0.02 * rng.normal(size=pts.shape) if k % 10 == 9 else step)
        sq, _, closest = moving(pts)
        ref_sq, _, ref_closest = igl.point_mesh_squared_distance(pts, v, f)
        np.testing.assert_allclose(sq, ref_sq, rtol=1e-12, atol=1e-18)
        np.testing.assert_allclose(closest, ref_closest, atol=1e-12)
    # most calls answered most points from their kept faces
    assert moving.searched < 0.5 * 30 * len(pts)


def test_bad_hints_and_margins_are_refused():
    query = MeshClosestPoints(*TRIANGLE)
    with pytest.raises(ValueError, match="hint"):
        query.query(np.zeros((2, 3)), np.array([0, 5]))
    with pytest.raises(ValueError, match="hint"):
        query.query(np.zeros((2, 3)), np.array([0]))
    with pytest.raises(ValueError, match="margin"):
        MovingClosestPoints(query, margin=0.0)
    with pytest.raises(ValueError, match="NaN"):
        query.query(np.array([[np.nan, 0.0, 0.0]]))


def _icp_on_libigl(src, v, f, iterations):
    """The ICP of eval/pose_metrics.py as it was first written: one libigl query per iteration."""
    rot, trans, cur = np.eye(3), np.zeros(3), src.copy()
    for _ in range(iterations):
        _, _, closest = igl.point_mesh_squared_distance(cur, v, f)
        d_rot, d_trans = kabsch(cur, closest)
        cur = cur @ d_rot.T + d_trans
        rot, trans = d_rot @ rot, d_rot @ trans + d_trans
    return rot, trans


def test_icp_gives_the_result_of_the_libigl_query():
    # A fixed pair: a rotated, shifted ellipsoid-ish blob against a capsule (its ICP does not
    # converge within 40 iterations, so the result pins every iteration's correspondences).
    gt = trimesh.creation.capsule(height=0.08, radius=0.03, count=[32, 32])
    blob = trimesh.creation.icosphere(subdivisions=3, radius=0.035)
    rot = trimesh.transformations.rotation_matrix(0.2, [1.0, 0.3, 0.0])[:3, :3]
    src = (blob.vertices * [1.1, 0.9, 1.6]) @ rot.T + 0.004
    src, _ = trimesh.sample.sample_surface(trimesh.Trimesh(src, blob.faces), 1500, seed=0)
    v, f = np.asarray(gt.vertices, float), np.asarray(gt.faces, np.int64)
    ref_rot, ref_trans = _icp_on_libigl(np.asarray(src, float), v, f, 40)
    new_rot, new_trans, iterations = icp_to_mesh(src, v, f, max_iterations=40)
    assert iterations == 40
    assert rotation_angle_deg(ref_rot) > 2.0  # the pair is not trivially aligned
    np.testing.assert_allclose(new_rot, ref_rot, atol=1e-10)
    np.testing.assert_allclose(new_trans, ref_trans, atol=1e-10)
