"""Mesh ↔ SDF against closed forms: spheres, boxes, a sphere with a hole, eq. (sdf_aug)."""

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from physgen_ros.geometry.grid import GridPlacement, voxel_centers
from physgen_ros.geometry.sdf import (
    mesh_to_sdf,
    mesh_to_sdf_normalized,
    sdf_to_mesh,
    sdf_to_mesh_normalized,
    similarity_resample,
)

RES = 64
VOXEL = 2.0 / RES
PTS = voxel_centers(RES)


def sphere_sdf(center, radius):
    return np.linalg.norm(PTS - np.asarray(center), axis=-1) - radius


def box_sdf(half):
    q = np.abs(PTS) - np.asarray(half)
    return np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(axis=-1), 0)


def chamfer(a_vertices, a_faces, b_vertices, b_faces, n=20000):
    """Mean of the two directed mean nearest-neighbour distances between surface samples."""
    a = trimesh.sample.sample_surface(trimesh.Trimesh(a_vertices, a_faces), n, seed=0)[0]
    b = trimesh.sample.sample_surface(trimesh.Trimesh(b_vertices, b_faces), n, seed=1)[0]
    return 0.5 * (cKDTree(b).query(a)[0].mean() + cKDTree(a).query(b)[0].mean())


@pytest.fixture(scope="module")
def sphere():
    mesh = trimesh.creation.icosphere(subdivisions=5, radius=0.5)
    mesh.apply_translation([0.2, -0.1, 0.05])
    return mesh, mesh_to_sdf_normalized(mesh.vertices, mesh.faces, RES)


@pytest.fixture(scope="module")
def box():
    mesh = trimesh.creation.box(extents=[0.8, 0.6, 0.4])
    return mesh, mesh_to_sdf_normalized(mesh.vertices, mesh.faces, RES)


def test_sphere_sdf_matches_closed_form(sphere):
    _, sdf = sphere
    exact = sphere_sdf([0.2, -0.1, 0.05], 0.5)
    assert sdf.shape == (RES, RES, RES) and sdf.dtype == np.float32
    # the icosphere is inscribed: allow its chordal deviation on top of numerics
    assert np.abs(sdf - exact).mean() <= 0.5 * VOXEL
    assert np.abs(sdf - exact).max() <= 0.5 * VOXEL
    # sign at known points (index order [z, y, x]: centre voxel of the sphere is inside)
    g = GridPlacement(center=[0, 0, 0], half_extent=1.0)
    iz = np.round(g.normalized_to_index(np.array([0.2, -0.1, 0.05]))).astype(int)[::-1]
    assert sdf[tuple(iz)] < 0
    assert sdf[0, 0, 0] > 0 and sdf[-1, -1, -1] > 0


def test_box_sdf_matches_closed_form(box):
    _, sdf = box
    exact = box_sdf([0.4, 0.3, 0.2])
    assert np.abs(sdf - exact).mean() <= 0.5 * VOXEL
    assert np.array_equal(sdf < 0, exact < 0)


def test_sphere_with_hole_keeps_sign_away_from_hole():
    mesh = trimesh.creation.icosphere(subdivisions=4, radius=0.6)
    keep = mesh.triangles_center[:, 2] < 0.5  # cut a cap off the top: not watertight
    holed = trimesh.Trimesh(mesh.vertices, mesh.faces[keep])
    assert not holed.is_watertight
    sdf = mesh_to_sdf_normalized(holed.vertices, holed.faces, RES)
    exact = sphere_sdf([0, 0, 0], 0.6)
    away = (np.abs(exact) > 2 * VOXEL) & (PTS[..., 2] < 0.3)
    assert np.array_equal(np.sign(sdf[away]), np.sign(exact[away]))


@pytest.mark.parametrize("shape", ["sphere", "box"])
def test_mesh_sdf_mesh_round_trip(shape, sphere, box, request):
    mesh, sdf = {"sphere": sphere, "box": box}[shape]
    verts, faces = sdf_to_mesh_normalized(sdf)
    out = trimesh.Trimesh(verts, faces)
    assert out.is_watertight
    assert chamfer(verts, faces, mesh.vertices, mesh.faces) <= VOXEL
    analytic = 4 / 3 * np.pi * 0.5**3 if shape == "sphere" else 0.8 * 0.6 * 0.4
    assert out.volume > 0  # outward normals
    assert abs(out.volume - analytic) / analytic <= 0.03


def test_metric_sdf_on_a_placement():
    center, radius = np.array([0.03, -0.01, 0.42]), 0.05
    mesh = trimesh.creation.icosphere(subdivisions=5, radius=radius)
    mesh.apply_translation(center)
    g = GridPlacement(center=[0.02, 0.0, 0.40], half_extent=0.09)
    sdf = mesh_to_sdf(mesh.vertices, mesh.faces, g)
    exact_m = np.linalg.norm(g.metric_points() - center, axis=-1) - radius
    assert np.abs(g.sdf_to_metres(sdf) - exact_m).mean() <= 0.5 * g.voxel_size
    verts, faces = sdf_to_mesh(sdf, g)
    # the surface comes back in metres in the camera frame
    np.testing.assert_allclose(trimesh.Trimesh(verts, faces).centroid, center, atol=1e-3)
    radii = np.linalg.norm(verts - center, axis=1)
    assert np.abs(radii - radius).max() <= g.voxel_size


def test_similarity_resample_moves_and_scales_a_sphere():
    r0 = 0.5
    canonical = sphere_sdf([0, 0, 0], r0).astype(np.float32)
    s, t = 0.6, np.array([0.15, -0.2, 0.05])
    rot = Rotation.from_euler("xyz", [0.5, -0.2, 1.3]).as_matrix()
    aug = similarity_resample(canonical, s, rot, t)
    expected = sphere_sdf(t, s * r0)
    # where the pre-image lies inside Ω, trilinear interpolation of a sphere SDF is exact up
    # to the field's curvature (largest at the centre's cone tip, tiny at the surface);
    # elsewhere the extension must keep the sign and, the field being 1-Lipschitz, bound the
    # true distance from above
    pre = ((PTS - t) @ rot) / s
    inside = np.all(np.abs(pre) <= 1 - 1 / RES, axis=-1)
    err = np.abs(aug - expected)
    assert err[inside].max() <= 0.5 * VOXEL
    assert err[np.abs(expected) < 2 * VOXEL].max() <= 0.05 * VOXEL
    assert (aug[~inside] > 0).all()
    assert (aug[~inside] >= expected[~inside] - 0.5 * VOXEL).all()


def test_similarity_resample_identity_is_exact(box):
    _, sdf = box
    same = similarity_resample(sdf, 1.0, np.eye(3), np.zeros(3))
    np.testing.assert_allclose(same, sdf, atol=1e-6)


@pytest.mark.parametrize(
    ("vertices", "faces", "message"),
    [
        (np.zeros((0, 3)), np.zeros((0, 3), int), "mesh is empty"),
        (np.array([[0, 0, 0], [np.nan, 0, 0], [0, 1, 0]]) * 0.1, [[0, 1, 2]], "NaN"),
        (np.zeros((3, 2)), [[0, 1, 2]], r"vertices must have shape \(V, 3\)"),
        (np.eye(3) * 0.1, [[0, 1]], r"faces must have shape \(F, 3\)"),
        (np.eye(3) * 0.1, [[0, 1, 3]], "face indices out of range"),
        (np.eye(3) * 0.1, [[0.0, 1.0, 2.0]], "integer"),
        (np.eye(3) * 3.0, [[0, 1, 2]], "outside the grid domain"),
    ],
)
def test_bad_meshes_raise(vertices, faces, message):
    with pytest.raises(ValueError, match=message):
        mesh_to_sdf_normalized(vertices, faces, RES)


def test_bad_sdf_inputs_raise(box):
    _, sdf = box
    with pytest.raises(ValueError, match="cubic"):
        sdf_to_mesh_normalized(np.zeros((4, 4, 5)))
    with pytest.raises(ValueError, match="no level-0 surface"):
        sdf_to_mesh_normalized(np.ones((8, 8, 8)))
    with pytest.raises(ValueError, match="NaN"):
        sdf_to_mesh_normalized(np.full((8, 8, 8), np.nan))
    with pytest.raises(ValueError, match="does not match"):
        sdf_to_mesh(sdf, GridPlacement(center=[0, 0, 1], half_extent=0.1, resolution=32))
    with pytest.raises(ValueError, match="scale must be positive"):
        similarity_resample(sdf, 0.0, np.eye(3), np.zeros(3))
    with pytest.raises(ValueError, match="translation"):
        similarity_resample(sdf, 1.0, np.eye(3), np.zeros(2))
