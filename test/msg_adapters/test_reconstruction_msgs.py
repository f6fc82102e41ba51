"""Reconstruction outputs as Marker / Mesh / PoseStamped, for rclpy and rosbags alike."""

import numpy as np
import pytest
import trimesh
from geometry_msgs.msg import PoseStamped
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.typesys import Stores, get_typestore
from shape_msgs.msg import Mesh
from visualization_msgs.msg import Marker

from msg_adapters.factory import RclpyFactory, RosbagsFactory, stamp_ns
from msg_adapters.reconstruction import (
    marker_to_mesh,
    mesh_to_marker,
    mesh_to_marker_cdr,
    mesh_to_shape_msg,
    mesh_to_shape_msg_cdr,
    pose_to_msg,
    shape_msg_to_mesh,
)

TS = get_typestore(Stores.ROS2_JAZZY)
FACTORIES = {"rclpy": RclpyFactory(), "rosbags": RosbagsFactory(TS)}
BOX = trimesh.creation.box((0.05, 0.08, 0.1))
BOX.apply_translation([0.01, -0.02, 0.4])


@pytest.mark.parametrize("backend", FACTORIES)
def test_marker_is_a_triangle_list_in_the_camera_frame(backend):
    msg = mesh_to_marker(BOX.vertices, BOX.faces, 77, "camera_optical", FACTORIES[backend])
    assert msg.type == Marker.TRIANGLE_LIST and len(msg.points) == 3 * len(BOX.faces)
    assert (msg.scale.x, msg.scale.y, msg.scale.z) == (1.0, 1.0, 1.0)
    assert msg.header.frame_id == "camera_optical" and stamp_ns(msg.header) == 77
    v, f = marker_to_mesh(msg)
    np.testing.assert_allclose(v[f].reshape(-1, 3), BOX.vertices[BOX.faces].reshape(-1, 3))
    # a triangle soup with the same area: RViz draws the same surface
    assert trimesh.Trimesh(v, f).area == pytest.approx(BOX.area)


def test_messages_serialise_in_both_backends():
    a = mesh_to_marker(BOX.vertices, BOX.faces, 5, "cam", FACTORIES["rclpy"])
    b = mesh_to_marker(BOX.vertices, BOX.faces, 5, "cam", FACTORIES["rosbags"])
    back = deserialize_message(bytes(TS.serialize_cdr(b, "visualization_msgs/msg/Marker")), Marker)
    assert len(back.points) == len(a.points)
    m = deserialize_message(serialize_message(mesh_to_shape_msg(BOX.vertices, BOX.faces)), Mesh)
    v, f = shape_msg_to_mesh(m)
    np.testing.assert_allclose(v, BOX.vertices)
    np.testing.assert_array_equal(f, BOX.faces)
    rb = mesh_to_shape_msg(BOX.vertices, BOX.faces, FACTORIES["rosbags"])
    TS.serialize_cdr(rb, "shape_msgs/msg/Mesh")


@pytest.mark.parametrize("backend", FACTORIES)
def test_pose_stamped(backend):
    q = np.array([0.0, 0.0, np.sin(0.3), np.cos(0.3)])
    msg = pose_to_msg([0.1, -0.2, 0.5], q, 9, "cam", FACTORIES[backend])
    assert msg.pose.position.z == 0.5 and msg.pose.orientation.w == pytest.approx(q[3])
    if backend == "rclpy":
        assert deserialize_message(serialize_message(msg), PoseStamped).header.frame_id == "cam"


def test_bad_outputs_raise():
    with pytest.raises(ValueError, match="no faces"):
        mesh_to_marker(np.zeros((3, 3)), np.zeros((0, 3), int), 0, "c")
    with pytest.raises(ValueError, match="NaN"):
        mesh_to_shape_msg(np.full((3, 3), np.nan), [[0, 1, 2]])
    with pytest.raises(ValueError, match="unit length"):
        pose_to_msg([0, 0, 0], [0, 0, 0, 2], 0, "c")
    m = Marker(type=Marker.LINE_LIST)
    with pytest.raises(ValueError, match="not TRIANGLE_LIST"):
        marker_to_mesh(m)


@pytest.mark.parametrize("channels", [None, 3, 4])
@pytest.mark.parametrize("frame_id", ["", "cam", "camera_color_optical_frame"])
def test_cdr_bytes_are_the_message_serialised(channels, frame_id):
    sphere = trimesh.creation.icosphere(subdivisions=2)
    v, f = sphere.vertices, sphere.faces
    rng = np.random.default_rng(0)
    colors = None if channels is None else rng.random((len(v), channels))
    cdr = mesh_to_marker_cdr(v, f, 123_456_789_012, frame_id, vertex_colors=colors)
    # rosbags zeroes padding: byte-identical; rclpy's padding is uninitialised: compare messages
    rb = mesh_to_marker(v, f, 123_456_789_012, frame_id, FACTORIES["rosbags"], vertex_colors=colors)
    assert bytes(TS.serialize_cdr(rb, "visualization_msgs/msg/Marker")) == cdr
    msg = mesh_to_marker(v, f, 123_456_789_012, frame_id, vertex_colors=colors)
    assert deserialize_message(cdr, Marker) == deserialize_message(serialize_message(msg), Marker)
    back = deserialize_message(cdr, Marker)
    assert len(back.points) == 3 * len(f) and len(back.colors) == (
        0 if colors is None else len(back.points)
    )
    pts, tris = marker_to_mesh(back)
    np.testing.assert_array_equal(pts[tris], v[f])
    mesh = deserialize_message(mesh_to_shape_msg_cdr(v, f), Mesh)
    assert mesh == mesh_to_shape_msg(v, f)
    v2, f2 = shape_msg_to_mesh(mesh)
    np.testing.assert_array_equal(v2, v)
    np.testing.assert_array_equal(f2, f)


@pytest.mark.parametrize("backend", FACTORIES)
def test_per_vertex_colours(backend):
    rgb = np.tile([[1.0, 0.5, 0.0]], (len(BOX.vertices), 1))
    msg = mesh_to_marker(BOX.vertices, BOX.faces, 0, "c", FACTORIES[backend], vertex_colors=rgb)
    assert len(msg.colors) == len(msg.points)
    assert (msg.colors[0].r, msg.colors[0].g, msg.colors[0].a) == (1.0, 0.5, 1.0)
    with pytest.raises(ValueError, match="vertex_colors"):
        mesh_to_marker(BOX.vertices, BOX.faces, 0, "c", vertex_colors=rgb[:3])
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        mesh_to_marker(BOX.vertices, BOX.faces, 0, "c", vertex_colors=rgb * 2)
