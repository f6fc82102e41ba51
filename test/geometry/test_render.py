"""The embree CPU renderer against closed forms: depth, silhouettes, pixel centres, occlusion."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial import ConvexHull

from physgen_ros.data.appearance import Appearance
from physgen_ros.data.samples import sample_view
from physgen_ros.data.shapes import make_object
from physgen_ros.geometry.camera import Intrinsics
from physgen_ros.geometry.render import RenderConfig, SceneItem, look_at, render

CAM = Intrinsics(width=160, height=120, fx=150.0, fy=140.0, cx=79.5, cy=59.5)


def _pose(t=(0.0, 0.0, 0.0), rot=None):
    pose = np.eye(4)
    pose[:3, 3] = t
    if rot is not None:
        pose[:3, :3] = rot
    return pose


def _square(half_x, half_y):
    """A z = 0 rectangle ±half_x × ±half_y [m], two triangles facing −z (the camera)."""
    v = [[-half_x, -half_y, 0], [half_x, -half_y, 0], [half_x, half_y, 0], [-half_x, half_y, 0]]
    return trimesh.Trimesh(v, [[0, 2, 1], [0, 3, 2]], process=False)


def _unit_rays(cam):
    d = cam.pixel_rays()
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def test_plane_depth_is_exact():
    plane = _square(1.0, 1.0)
    r = render(CAM, [SceneItem(plane, _pose((0.0, 0.0, 0.45)))])
    assert r.object_mask.all() and not r.hand_mask.any()
    np.testing.assert_allclose(r.depth, 0.45, atol=1e-7)
    assert (r.instance == 1).all()


def test_sphere_depth_matches_ray_sphere_intersection():
    centre, radius = np.array([0.01, -0.02, 0.4]), 0.05
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=radius)
    r = render(CAM, [SceneItem(sphere, _pose(centre))])
    d = _unit_rays(CAM)
    b = d @ centre  # closed form: |t d − c|² = r²
    miss_dist = np.sqrt(np.maximum(centre @ centre - b**2, 0.0))  # ray–centre distance
    t = b - np.sqrt(np.maximum(radius**2 - miss_dist**2, 0.0))
    inner = miss_dist < 0.95 * radius  # away from grazing rays at the silhouette
    assert r.object_mask[inner].all() and not r.object_mask[miss_dist > 1.01 * radius].any()
    z = t * d[..., 2]
    np.testing.assert_allclose(r.depth[inner], z[inner], atol=1e-4)  # facets: ≤ 0.04 mm
    assert (r.depth[~r.object_mask] == 0).all()  # background depth is 0


def _hull_signed_distance(pts2d, q):
    """Signed distance [px] of points ``q`` to the convex hull of ``pts2d`` (< 0 inside)."""
    hull = ConvexHull(pts2d)
    return (q @ hull.equations[:, :2].T + hull.equations[:, 2]).max(axis=1)


@pytest.mark.parametrize("angles", [(0.0, 0.0, 0.0), (0.4, -0.7, 0.3)])
def test_box_silhouette_is_its_projected_hull(angles):
    rot = trimesh.transformations.euler_matrix(*angles)[:3, :3]
    pose = _pose((0.03, -0.01, 0.5), rot)
    box = trimesh.creation.box((0.12, 0.08, 0.1))
    r = render(CAM, [SceneItem(box, pose)])
    corners = box.vertices @ rot.T + pose[:3, 3]
    uv = CAM.project(corners)
    vv, uu = np.mgrid[0 : CAM.height, 0 : CAM.width]  # pixel centres at integers
    q = np.stack([uu.ravel(), vv.ravel()], 1).astype(float)
    signed = _hull_signed_distance(uv, q).reshape(CAM.height, CAM.width)
    sure = np.abs(signed) > 1e-3  # ignore centres lying exactly on an edge
    np.testing.assert_array_equal(r.object_mask[sure], (signed < 0)[sure])
    assert r.object_mask.sum() > 500


def test_pixel_centres_are_at_integer_coordinates():
    # A fronto-parallel square projects exactly onto a ±3.6 px square around (u, v). With
    # pixel centres at integers the covered columns are symmetric about u (mean = u); with
    # centres at integer + 0.5 the mean would be u − 0.5.
    z = 0.3
    square = _square(3.6 * z / CAM.fx, 3.6 * z / CAM.fy)
    for u, v in [(40.0, 30.0), (100.5, 70.0)]:
        centre = np.array([(u - CAM.cx) / CAM.fx * z, (v - CAM.cy) / CAM.fy * z, z])
        r = render(CAM, [SceneItem(square, _pose(centre))])
        vv, uu = np.nonzero(r.object_mask)
        assert uu.mean() == pytest.approx(u, abs=1e-9) and vv.mean() == pytest.approx(v, abs=1e-9)
        assert np.ptp(vv) == 6 and len(uu) == 7 * (np.ptp(uu) + 1)


def _two_boxes(obj_z=0.6, hand_z=0.3, obj_side=0.2, hand_side=0.04, hand_xy=(0.0, 0.0)):
    obj = SceneItem(trimesh.creation.box((obj_side,) * 3), _pose((0, 0, obj_z)), "object")
    hand = SceneItem(trimesh.creation.box((hand_side,) * 3), _pose((*hand_xy, hand_z)), "hand")
    return obj, hand


def test_occlusion_ratio_closed_form_and_masks_agree_with_instances():
    obj, hand = _two_boxes()
    cam = Intrinsics.from_fov(256, 256, 60.0)
    r = render(cam, [obj, hand])
    # Both boxes are centred on the optical axis: each silhouette is its front face.
    area = lambda side, z_front: (cam.fx * side / z_front) ** 2  # noqa: E731
    expected = area(0.04, 0.3 - 0.02) / area(0.2, 0.6 - 0.1)
    assert r.occlusion_ratio == pytest.approx(expected, abs=0.01)
    assert 0.0 <= r.occlusion_ratio <= 1.0
    np.testing.assert_array_equal(r.object_mask, r.instance == 1)
    np.testing.assert_array_equal(r.hand_mask, r.instance == 2)
    np.testing.assert_array_equal(r.depth > 0, r.instance > 0)
    assert not (r.object_mask & r.hand_mask).any()
    assert (r.rgb[r.instance == 0] == 0).all()  # black background
    # The full object silhouette is the object rendered alone.
    alone = render(cam, [obj])
    np.testing.assert_array_equal(r.object_full_mask, alone.object_mask)
    assert alone.occlusion_ratio == 0.0
    np.testing.assert_array_equal(
        r.object_mask | (r.object_full_mask & r.hand_mask), r.object_full_mask
    )


def test_occlusion_ratio_extremes():
    cam = Intrinsics.from_fov(128, 128, 60.0)
    obj, hand = _two_boxes(obj_z=0.6, hand_z=0.3, obj_side=0.02, hand_side=0.2)
    assert render(cam, [obj, hand]).occlusion_ratio == 1.0  # hand covers the object
    obj, hand = _two_boxes(hand_xy=(0.3, 0.0))
    assert render(cam, [obj, hand]).occlusion_ratio == 0.0  # hand beside the object
    obj, hand = _two_boxes(obj_z=0.3, hand_z=0.6)
    r = render(cam, [obj, hand])
    assert r.occlusion_ratio == 0.0 and not r.hand_mask.any()  # hand behind the object


def test_procedural_scene_is_deterministic_and_shaded():
    mug, fruit = make_object("mug", 0), make_object("fruit", 1)
    rng = np.random.default_rng(0)
    cam_pose = sample_view(rng, np.zeros(3), (0.25, 0.35))
    world_to_cam = np.linalg.inv(cam_pose)
    items = [
        SceneItem(mug.mesh, world_to_cam, "object", mug.appearance),
        SceneItem(fruit.mesh, world_to_cam @ _pose((0.0, 0.05, 0.0)), "hand"),
    ]
    a, b = render(CAM, items), render(CAM, items)
    for name in ("rgb", "depth", "instance", "object_mask", "hand_mask", "object_full_mask"):
        assert getattr(a, name).tobytes() == getattr(b, name).tobytes(), name
    assert a.occlusion_ratio == b.occlusion_ratio and 0.0 <= a.occlusion_ratio <= 1.0
    assert a.object_mask.sum() > 100
    obj_rgb = a.rgb[a.object_mask].astype(float)
    assert obj_rgb.std(axis=0).max() > 3.0  # shading and texture vary over the object


def test_headlight_lambert_on_a_facing_plane():
    plane = _square(1.0, 1.0)
    app = Appearance.plain((0.5, 0.25, 1.0))
    cfg = RenderConfig(ambient=0.2, diffuse=0.8, light_direction=None)
    r = render(CAM, [SceneItem(plane, _pose((0, 0, 0.5)), "object", app)], cfg)
    d = _unit_rays(CAM)
    expected = np.asarray([0.5, 0.25, 1.0]) * (0.2 + 0.8 * d[..., 2:3])  # cos = n · (−d)
    assert np.abs(r.rgb.astype(float) - np.round(255 * expected)).max() <= 1.0


def test_look_at_and_sample_view():
    pose = look_at(eye=[0.4, 0.0, 0.2], target=[0.0, 0.0, 0.1])
    to_cam = np.linalg.inv(pose)
    target_cam = to_cam @ [0.0, 0.0, 0.1, 1.0]
    np.testing.assert_allclose(target_cam[:2], 0.0, atol=1e-12)
    above = to_cam @ [0.0, 0.0, 0.2, 1.0]
    assert above[1] < 0  # world up appears upwards in the image (optical y is down)
    np.testing.assert_allclose(pose[:3, :3] @ pose[:3, :3].T, np.eye(3), atol=1e-12)
    assert np.linalg.det(pose[:3, :3]) == pytest.approx(1.0)
    rng = np.random.default_rng(1)
    for _ in range(20):
        p = sample_view(rng, np.array([0.1, 0.2, 0.3]), (0.25, 0.6))
        dist = np.linalg.norm(p[:3, 3] - [0.1, 0.2, 0.3])
        assert 0.25 <= dist <= 0.6
        fwd = (np.linalg.inv(p) @ [0.1, 0.2, 0.3, 1.0])[:3]
        np.testing.assert_allclose(fwd[:2], 0.0, atol=1e-9)


def test_render_validation():
    box = trimesh.creation.box((0.1, 0.1, 0.1))
    with pytest.raises(ValueError, match="role"):
        SceneItem(box, _pose((0, 0, 0.5)), "table")
    with pytest.raises(ValueError, match=r"rigid|rotation"):
        SceneItem(box, np.diag([2.0, 1.0, 1.0, 1.0]))
    with pytest.raises(ValueError, match="scene items"):
        render(CAM, [])
    with pytest.raises(ValueError, match="Intrinsics"):
        render("camera", [SceneItem(box, _pose((0, 0, 0.5)))])
    with pytest.raises(ValueError, match="light_direction"):
        RenderConfig(light_direction=(0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="eye and target"):
        look_at([0, 0, 0], [0, 0, 0])
