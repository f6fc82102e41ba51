"""Reconstruction → Marker (TRIANGLE_LIST), shape_msgs/Mesh and geometry_msgs/PoseStamped.

All outputs carry the observation's stamp and the camera frame id (metres, camera optical
frame), so RViz shows the mesh where the object is in the image. The Marker is a
TRIANGLE_LIST (every 3 points one triangle, scale (1, 1, 1) as RViz requires for it) with one
colour for the whole mesh or one per vertex; ``shape_msgs/Mesh`` carries the indexed mesh for
planners.

Big meshes: one Python object per point dominates, so the message builders resolve each class
once (about 1.8 µs a point with rclpy, half of per-point ``factory.make``), and the ``*_cdr``
variants write the serialised message from numpy for the live node's publishers (20k
triangles: Marker 1 ms instead of 110 ms plus 30 ms serialising, Mesh 0.3 ms instead of 100).
"""

from __future__ import annotations

from dataclasses import replace
from functools import cache
from typing import Any

import numpy as np

from msg_adapters.factory import RclpyFactory, RosbagsFactory, header

TRIANGLE_LIST = 11  # visualization_msgs/Marker.TRIANGLE_LIST
ADD = 0
DEFAULT_COLOR = (0.2, 0.8, 0.3, 1.0)
MARKER = "visualization_msgs/msg/Marker"


@cache
def _typestore() -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def prepare_cdr() -> None:
    """Build what the first :func:`mesh_to_marker_cdr` / :func:`mesh_to_shape_msg_cdr` call
    would (rosbags' Jazzy typestore and its serialisers): 0.1-0.2 s, measured, that a node
    pays at configure instead of in its first answer."""
    tri = np.eye(3)
    mesh_to_marker_cdr(tri, np.array([[0, 1, 2]]), 0, "")
    mesh_to_shape_msg_cdr(tri, np.array([[0, 1, 2]]))


def _check_mesh(vertices: Any, faces: Any) -> tuple[np.ndarray, np.ndarray]:
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"mesh must be (V, 3) vertices and (F, 3) faces, got {v.shape}, {f.shape}")
    if len(f) == 0:
        raise ValueError("mesh has no faces")
    if not np.isfinite(v).all():
        raise ValueError("mesh vertices contain NaN or infinite values")
    if f.min() < 0 or f.max() >= len(v):
        raise ValueError("face indices out of range")
    return v, f


def _point(factory: Any, p: np.ndarray) -> Any:
    return factory.make("geometry_msgs/msg/Point", x=float(p[0]), y=float(p[1]), z=float(p[2]))


def _message_class(factory: Any, typename: str, **example: Any) -> type:
    """The backend's class of ``typename`` (built once; per-item ``factory.make`` is slower)."""
    return type(factory.make(typename, **example))


def _points(factory: Any, xyz: np.ndarray) -> list:
    """``geometry_msgs/Point`` objects of ``(N, 3)`` rows: one class lookup, one list
    comprehension over ``tolist()`` (Python floats, as both backends want)."""
    point = _message_class(factory, "geometry_msgs/msg/Point", x=0.0, y=0.0, z=0.0)
    return [point(x=x, y=y, z=z) for x, y, z in xyz.tolist()]


def _corner_colors(vertex_colors: Any, faces: np.ndarray, n_vertices: int) -> np.ndarray | None:
    """Per-corner RGBA ``(3F, 4)`` float32 from per-vertex RGB(A) in [0, 1], or None."""
    if vertex_colors is None:
        return None
    c = np.asarray(vertex_colors, dtype=np.float64)
    if c.ndim != 2 or c.shape[0] != n_vertices or c.shape[1] not in (3, 4):
        raise ValueError(f"vertex_colors must be ({n_vertices}, 3 or 4), got {c.shape}")
    if not np.isfinite(c).all() or c.min() < 0 or c.max() > 1:
        raise ValueError("vertex_colors must be finite and in [0, 1]")
    if c.shape[1] == 3:
        c = np.concatenate([c, np.ones((n_vertices, 1))], axis=1)
    return c[faces.reshape(-1)].astype(np.float32)


def _marker(
    factory: Any,
    points: list,
    colors: list,
    stamp_ns: int,
    frame_id: str,
    ns: str,
    marker_id: int,
    color: tuple[float, float, float, float],
) -> Any:
    pose = factory.make(
        "geometry_msgs/msg/Pose",
        position=factory.make("geometry_msgs/msg/Point", x=0.0, y=0.0, z=0.0),
        orientation=factory.make("geometry_msgs/msg/Quaternion", x=0.0, y=0.0, z=0.0, w=1.0),
    )
    rgba = factory.make("std_msgs/msg/ColorRGBA", r=color[0], g=color[1], b=color[2], a=color[3])
    duration = factory.make("builtin_interfaces/msg/Duration", sec=0, nanosec=0)
    return factory.make(
        "visualization_msgs/msg/Marker",
        header=header(factory, stamp_ns, frame_id),
        ns=ns,
        id=marker_id,
        type=TRIANGLE_LIST,
        action=ADD,
        pose=pose,
        scale=factory.make("geometry_msgs/msg/Vector3", x=1.0, y=1.0, z=1.0),
        color=rgba,
        lifetime=duration,  # 0: until replaced
        frame_locked=False,
        points=points,
        colors=colors,
        texture_resource="",
        texture=factory.make(
            "sensor_msgs/msg/CompressedImage",
            header=header(factory, 0, ""),
            format="",
            data=np.zeros(0, np.uint8),
        ),
        uv_coordinates=[],
        text="",
        mesh_resource="",
        mesh_file=factory.make(
            "visualization_msgs/msg/MeshFile", filename="", data=np.zeros(0, np.uint8)
        ),
        mesh_use_embedded_materials=False,
    )


def mesh_to_marker(
    vertices: Any,
    faces: Any,
    stamp_ns: int,
    frame_id: str,
    factory: Any = None,
    ns: str = "physgen",
    marker_id: int = 0,
    color: tuple[float, float, float, float] = DEFAULT_COLOR,
    vertex_colors: Any = None,
) -> Any:
    """A TRIANGLE_LIST Marker of the mesh: 3 points per face, one colour, or per-vertex
    ``vertex_colors`` ``(V, 3 or 4)`` in [0, 1] (then ``colors`` has one entry per point).

    For publishing from rclpy, :func:`mesh_to_marker_cdr` gives the same message serialised,
    without building a Python object per point.
    """
    factory = factory or RclpyFactory()
    v, f = _check_mesh(vertices, faces)
    corner_rgba = _corner_colors(vertex_colors, f, len(v))
    colors = []
    if corner_rgba is not None:
        rgba = _message_class(factory, "std_msgs/msg/ColorRGBA", r=0.0, g=0.0, b=0.0, a=0.0)
        colors = [rgba(r=r, g=g, b=b, a=a) for r, g, b, a in corner_rgba.tolist()]
    points = _points(factory, v[f.reshape(-1)])
    return _marker(factory, points, colors, stamp_ns, frame_id, ns, marker_id, color)


def mesh_to_marker_cdr(
    vertices: Any,
    faces: Any,
    stamp_ns: int,
    frame_id: str,
    ns: str = "physgen",
    marker_id: int = 0,
    color: tuple[float, float, float, float] = DEFAULT_COLOR,
    vertex_colors: Any = None,
) -> bytes:
    """:func:`mesh_to_marker` as serialised little-endian CDR bytes, for ``Publisher.publish``.

    The points (and colours) are written from numpy straight into the byte stream of a
    Marker serialised without them (by rosbags, which zeroes padding: deterministic bytes), so
    the cost does not grow with a Python object per point.
    """
    v, f = _check_mesh(vertices, faces)
    corner_rgba = _corner_colors(vertex_colors, f, len(v))
    fac = RosbagsFactory(_typestore())
    template = _marker(fac, [], [], stamp_ns, frame_id, ns, marker_id, color)
    empty = bytes(fac.typestore.serialize_cdr(template, MARKER))
    # Locate the points sequence: its length is the first byte that changes with one point;
    # the extra bytes beyond the point's 24 are the alignment of doubles at that offset.
    with_one = replace(template, points=_points(fac, np.zeros((1, 3))))
    one = bytes(fac.typestore.serialize_cdr(with_one, MARKER))
    at = next(i for i, (a, b) in enumerate(zip(empty, one, strict=False)) if a != b)
    pad = len(one) - len(empty) - 24
    # After points: the colours' length, then fields aligned to ≤ 4 bytes, which any shift
    # by a multiple of 4 leaves valid.
    n_colors = 0 if corner_rgba is None else len(corner_rgba)
    parts = [
        empty[:at],
        np.uint32(3 * len(f)).astype("<u4").tobytes(),
        bytes(pad),
        v[f.reshape(-1)].astype("<f8").tobytes(),
        np.uint32(n_colors).astype("<u4").tobytes(),
        b"" if corner_rgba is None else corner_rgba.astype("<f4").tobytes(),
        empty[at + 8 :],
    ]
    return b"".join(parts)


def marker_to_mesh(msg: Any) -> tuple[np.ndarray, np.ndarray]:
    """Triangle soup of a TRIANGLE_LIST Marker → (vertices (3F, 3), faces (F, 3))."""
    if int(msg.type) != TRIANGLE_LIST:
        raise ValueError(f"marker type {msg.type} is not TRIANGLE_LIST ({TRIANGLE_LIST})")
    pts = np.array([[p.x, p.y, p.z] for p in msg.points], dtype=np.float64).reshape(-1, 3)
    if len(pts) % 3:
        raise ValueError(f"TRIANGLE_LIST needs a multiple of 3 points, got {len(pts)}")
    return pts, np.arange(len(pts)).reshape(-1, 3)


def mesh_to_shape_msg(vertices: Any, faces: Any, factory: Any = None) -> Any:
    """``shape_msgs/Mesh`` (indexed triangles; no header: it travels in the pose's frame)."""
    factory = factory or RclpyFactory()
    v, f = _check_mesh(vertices, faces)
    example = np.zeros(3, dtype=np.uint32)
    triangle = _message_class(factory, "shape_msgs/msg/MeshTriangle", vertex_indices=example)
    triangles = [triangle(vertex_indices=t) for t in f.astype(np.uint32)]
    return factory.make("shape_msgs/msg/Mesh", triangles=triangles, vertices=_points(factory, v))


def mesh_to_shape_msg_cdr(vertices: Any, faces: Any) -> bytes:
    """:func:`mesh_to_shape_msg` as serialised little-endian CDR bytes (padding zeroed)."""
    v, f = _check_mesh(vertices, faces)
    tri_end = 4 + 12 * len(f) + 4  # payload offset after the triangles and vertices' length
    return b"".join(
        [
            b"\x00\x01\x00\x00",  # encapsulation: CDR little-endian
            np.uint32(len(f)).astype("<u4").tobytes(),
            f.astype("<u4").tobytes(),  # MeshTriangle: uint32[3], no per-element header
            np.uint32(len(v)).astype("<u4").tobytes(),
            bytes(-tri_end % 8),  # Point's doubles align to 8
            v.astype("<f8").tobytes(),
        ]
    )


def shape_msg_to_mesh(msg: Any) -> tuple[np.ndarray, np.ndarray]:
    """``shape_msgs/Mesh`` → (vertices (V, 3), faces (F, 3))."""
    v = np.array([[p.x, p.y, p.z] for p in msg.vertices], dtype=np.float64).reshape(-1, 3)
    f = np.array([list(t.vertex_indices) for t in msg.triangles], dtype=np.int64).reshape(-1, 3)
    return v, f


def pose_to_msg(
    position: Any, quaternion_xyzw: Any, stamp_ns: int, frame_id: str, factory: Any = None
) -> Any:
    """``geometry_msgs/PoseStamped`` of the object pose (camera frame, metres)."""
    factory = factory or RclpyFactory()
    p = np.asarray(position, dtype=np.float64)
    q = np.asarray(quaternion_xyzw, dtype=np.float64)
    if p.shape != (3,) or q.shape != (4,) or not (np.isfinite(p).all() and np.isfinite(q).all()):
        raise ValueError("pose needs a finite (3,) position and (4,) quaternion")
    norm = np.linalg.norm(q)
    if abs(norm - 1.0) > 1e-3:
        raise ValueError(f"quaternion must be unit length, got norm {norm:.4f}")
    pose = factory.make(
        "geometry_msgs/msg/Pose",
        position=_point(factory, p),
        orientation=factory.make("geometry_msgs/msg/Quaternion", x=q[0], y=q[1], z=q[2], w=q[3]),
    )
    return factory.make(
        "geometry_msgs/msg/PoseStamped", header=header(factory, stamp_ns, frame_id), pose=pose
    )
