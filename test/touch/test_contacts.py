"""Touch: contacts → camera frame → T = [C, D], against closed forms."""

import time

import numpy as np
import pytest

from physgen_ros.geometry.grid import GridPlacement
from physgen_ros.touch.contacts import (
    NO_CONTACT_DISTANCE,
    contact_points_link,
    contact_voxels,
    contacts_in_camera,
    link_points_to_camera,
    project_onto_surface,
    touch_tensor,
)
from physgen_ros.touch.sensor_file import load_sensor_file
from physgen_ros.touch.xela import TactileReadings


@pytest.fixture(scope="module")
def hand():
    return load_sensor_file()


@pytest.fixture
def grid():
    return GridPlacement(center=np.array([0.01, -0.02, 0.45]), half_extent=0.12, resolution=32)


def _rot_z(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _readings(hand, contact_rows, dz=100.0):
    sid, tid = hand.taxel_table()
    n = len(sid)
    contact = np.zeros(n, dtype=bool)
    contact[list(contact_rows)] = True
    delta = np.zeros((n, 3), dtype=np.float32)
    delta[list(contact_rows), 2] = dz
    return TactileReadings(sid, tid, np.full((n, 3), 32512), delta, contact, np.ones(n, bool))


def test_single_contact_distance_is_euclidean(grid):
    point = grid.index_to_metric(np.array([5.3, 20.1, 11.7]))  # inside voxel (5, 20, 12)
    t = touch_tensor(point[None], grid)
    assert t.shape == (2, 32, 32, 32) and t.dtype == np.float32
    assert t[0].sum() == 1 and t[0, 12, 20, 5] == 1
    centre = grid.index_to_normalized(np.array([5.0, 20.0, 12.0]))
    expected = np.linalg.norm(grid.normalized_points() - centre, axis=-1)  # [z, y, x]
    np.testing.assert_allclose(t[1], expected, atol=1e-5)
    assert t[1, 12, 20, 5] == 0


def test_many_contacts_take_the_nearest_and_both_paths_agree(grid, monkeypatch):
    rng = np.random.default_rng(3)
    pts = grid.center + rng.uniform(-0.1, 0.1, size=(30, 3))
    t = touch_tensor(pts, grid)
    vox = contact_voxels(pts, grid)
    assert t[0].sum() == len(vox)
    centres = grid.index_to_normalized(vox.astype(float))
    d = np.linalg.norm(grid.normalized_points()[..., None, :] - centres, axis=-1).min(-1)
    np.testing.assert_allclose(t[1], d, atol=1e-5)
    import physgen_ros.touch.contacts as touch

    monkeypatch.setattr(touch, "_BRUTE_FORCE_MAX", 0)  # force the distance-transform path
    np.testing.assert_allclose(touch_tensor(pts, grid), t, atol=1e-5)


def test_no_contact_convention(grid):
    outside = grid.center + np.array([[0.5, 0.0, 0.0]])  # beyond the half-extent
    for pts in (np.zeros((0, 3)), outside):
        t = touch_tensor(pts, grid)
        assert not t[0].any()
        assert np.all(t[1] == np.float32(NO_CONTACT_DISTANCE))
    assert NO_CONTACT_DISTANCE == pytest.approx(2 * np.sqrt(3))
    # every in-grid distance is below the no-contact value
    corner = grid.index_to_metric(np.zeros(3))
    assert touch_tensor(corner[None], grid)[1].max() < NO_CONTACT_DISTANCE


def test_touch_tensor_is_fast():
    grid = GridPlacement(center=np.zeros(3), half_extent=0.15)  # R = 64
    pts = np.random.default_rng(0).uniform(-0.14, 0.14, size=(36, 3))
    touch_tensor(pts, grid)
    times = []
    for _ in range(5):
        start = time.perf_counter()
        touch_tensor(pts, grid)
        times.append(time.perf_counter() - start)
    # target ~20 ms on 2 cores (measured ~13 ms); generous here so a busy machine does not fail
    assert np.median(times) < 0.1


def test_link_points_go_through_the_link_transform():
    t = np.eye(4)
    t[:3, :3], t[:3, 3] = _rot_z(np.pi / 2), [0.1, 0.2, 0.3]
    out = link_points_to_camera({"a": [[1.0, 0.0, 0.0]], "b": [[0.0, 0.0, 0.0]]},
                                {"a": t, "b": np.eye(4)})
    np.testing.assert_allclose(out, [[0.1, 1.2, 0.3], [0.0, 0.0, 0.0]], atol=1e-12)
    with pytest.raises(ValueError, match="no transform"):
        link_points_to_camera({"c": [[0, 0, 0]]}, {"a": t})
    with pytest.raises(ValueError, match="homogeneous"):
        link_points_to_camera({"a": [[0, 0, 0]]}, {"a": np.ones((4, 4))})


def test_taxel_contacts_in_camera_frame(hand):
    rows = [16 + 5, 16 + 6, 48 + 0]  # two taxels of sensor 2 (index), one of sensor 4 (pinky)
    readings = _readings(hand, rows)
    per_link = contact_points_link(hand, readings)
    assert sorted(per_link) == ["l_hand_index_fingertip_link", "l_hand_pinky_fingertip_link"]
    np.testing.assert_allclose(per_link["l_hand_index_fingertip_link"],
                               hand.sensor(2).positions[[5, 6]])
    transforms = {}
    for k, s in enumerate(hand.sensors):
        t = np.eye(4)
        t[:3, :3], t[:3, 3] = _rot_z(0.3 * k), [0.0, 0.05 * k, 0.4]
        transforms[s.link] = t
    cam = contacts_in_camera(hand, readings, transforms)
    t2 = transforms["l_hand_index_fingertip_link"]
    np.testing.assert_allclose(cam[:2], hand.sensor(2).positions[[5, 6]] @ t2[:3, :3].T
                               + t2[:3, 3])
    assert cam.shape == (3, 3)
    assert contacts_in_camera(hand, _readings(hand, []), transforms).shape == (0, 3)


def test_centroid_contact_lies_on_the_pad(hand):
    sensor = hand.sensor(2)
    # A taxel is already on the surface: it projects to itself.
    np.testing.assert_allclose(
        project_onto_surface(sensor.positions[[3]], sensor.normals[[3]], sensor),
        sensor.positions[[3]], atol=1e-12)
    # A point pushed 1 mm into the finger along a taxel normal comes back out.
    inside = sensor.positions[[9]] - 0.001 * sensor.normals[[9]]
    np.testing.assert_allclose(project_onto_surface(inside, sensor.normals[[9]], sensor),
                               sensor.positions[[9]], atol=1e-9)
    # Equal load on two neighbours: one point, between them, on the tangent plane.
    readings = _readings(hand, [16 + 5, 16 + 6])
    point = contact_points_link(hand, readings, mode="centroid")["l_hand_index_fingertip_link"]
    assert point.shape == (1, 3)
    mid = sensor.positions[[5, 6]].mean(0)
    assert np.linalg.norm(point[0] - mid) < 0.001
    with pytest.raises(ValueError, match="mode"):
        contact_points_link(hand, readings, mode="nearest")


def test_projection_onto_the_link_mesh(hand):
    from physgen_ros.geometry.urdf_mesh import load_urdf
    from physgen_ros.resources import icub_model_file
    from physgen_ros.touch.sensor_layout import link_mesh

    sensor = hand.sensor(3)
    mesh = link_mesh(load_urdf(icub_model_file("left_hand_mk3")), sensor.link)
    centroid = sensor.positions[[0, 3, 12, 15]].mean(0, keepdims=True) - [[0, 0, 0.002]]
    on_mesh = project_onto_surface(centroid, [[0.0, 0.0, 1.0]], sensor, mesh=mesh)
    import trimesh

    assert trimesh.proximity.closest_point(mesh, on_mesh)[1][0] < 1e-6


def test_plugs_into_the_hand_model_fk(hand):
    """Contacts through HandModel.link_transforms land where yourdfpy's FK puts the taxels,
    on the posed hand surface, and inside the touch grid."""
    import torch
    import trimesh

    from physgen_ros.geometry.urdf_mesh import posed_mesh
    from physgen_ros.hand.model import HandModel

    model = HandModel.from_description("icub_left_hand_mk3")
    rng = np.random.default_rng(4)
    q = rng.uniform(model.lower, model.upper)
    camera_T_root = np.eye(4)
    camera_T_root[:3, :3], camera_T_root[:3, 3] = _rot_z(0.4), [0.02, -0.01, 0.35]
    transforms = model.link_transforms(torch.as_tensor(q), torch.as_tensor(camera_T_root))
    rows = [5, 16 + 6, 32 + 9, 48 + 12]  # one taxel on each fingertip
    cam = contacts_in_camera(hand, _readings(hand, rows), transforms)

    urdf = model.urdf
    mesh = posed_mesh(urdf, dict(zip(model.joint_names, q, strict=True)))
    sid, tid = hand.taxel_table()
    expected = []
    for r in rows:
        sensor = hand.sensor(int(sid[r]))
        t = camera_T_root @ urdf.get_transform(sensor.link, urdf.base_link)
        expected.append(t[:3, :3] @ sensor.positions[tid[r]] + t[:3, 3])
    np.testing.assert_allclose(cam, expected, atol=1e-6)
    root = (cam - camera_T_root[:3, 3]) @ camera_T_root[:3, :3]  # back to the root frame
    assert trimesh.proximity.closest_point(mesh, root)[1].max() < 1e-4
    grid = GridPlacement(center=cam.mean(0), half_extent=0.15)
    assert touch_tensor(cam, grid)[0].sum() == len(contact_voxels(cam, grid)) >= 1
