"""``geometry_msgs/TransformStamped`` ↔ a (4, 4) rigid transform.

The node's optional ``camera_T_root`` input: ``header.frame_id`` is the camera optical frame,
``child_frame_id`` the hand root, so the transform maps hand-root coordinates into the camera
frame (tf2's convention for parent → child). Quaternions are (x, y, z, w); one whose norm is
off by more than 1 % is refused rather than silently normalised (a wrong field order or a
zero quaternion would otherwise pass as some rotation).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from trimesh.transformations import quaternion_from_matrix, quaternion_matrix

from msg_adapters.factory import header

QUATERNION_NORM_TOLERANCE = 0.01


def transform_to_matrix(msg: Any) -> np.ndarray:
    """TransformStamped → (4, 4) float64 (raises ``ValueError`` on NaN or a bad quaternion)."""
    t, q = msg.transform.translation, msg.transform.rotation
    xyz = np.array([t.x, t.y, t.z], dtype=np.float64)
    quat = np.array([q.x, q.y, q.z, q.w], dtype=np.float64)
    if not (np.isfinite(xyz).all() and np.isfinite(quat).all()):
        raise ValueError("camera_T_root transform contains NaN or infinite values")
    norm = float(np.linalg.norm(quat))
    if abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
        raise ValueError(f"camera_T_root rotation is not a unit quaternion (norm {norm:.4f})")
    x, y, z, w = quat / norm
    out = quaternion_matrix([w, x, y, z])  # trimesh's order: (w, x, y, z)
    out[:3, 3] = xyz
    return out


def matrix_to_transform(
    factory: Any, matrix: Any, stamp_ns: int, frame_id: str, child_frame_id: str
) -> Any:
    """(4, 4) rigid transform → TransformStamped (``frame_id`` the parent)."""
    m = np.asarray(matrix, dtype=np.float64)
    w, x, y, z = quaternion_from_matrix(m)
    vec = lambda **k: factory.make("geometry_msgs/msg/Vector3", **k)  # noqa: E731
    transform = factory.make(
        "geometry_msgs/msg/Transform",
        translation=vec(x=float(m[0, 3]), y=float(m[1, 3]), z=float(m[2, 3])),
        rotation=factory.make("geometry_msgs/msg/Quaternion", x=float(x), y=float(y),
                              z=float(z), w=float(w)),
    )
    return factory.make(
        "geometry_msgs/msg/TransformStamped",
        header=header(factory, stamp_ns, frame_id),
        child_frame_id=child_frame_id,
        transform=transform,
    )
