"""``sensor_msgs/CameraInfo`` ↔ :class:`physgen_ros.geometry.camera.Intrinsics`.

The pipeline expects rectified images (``image_rect``): K is used, D is carried along for the
record. Binning and ROI other than the defaults are rejected rather than silently misused.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from msg_adapters.factory import header
from physgen_ros.geometry.camera import Intrinsics


def camera_info_to_intrinsics(msg: Any) -> Intrinsics:
    """CameraInfo → Intrinsics; raises ``ValueError`` on an unusable K."""
    k = np.asarray(msg.k, dtype=np.float64).reshape(-1)
    if k.size != 9:
        raise ValueError(f"camera_info K must have 9 entries, got {k.size}")
    if not np.isfinite(k).all() or k[0] <= 0 or k[4] <= 0:
        raise ValueError(f"camera_info K is not a valid camera matrix: {k.tolist()}")
    if int(msg.binning_x) > 1 or int(msg.binning_y) > 1:
        raise ValueError("binned camera_info is not supported; publish full-resolution K")
    roi = msg.roi
    if int(roi.width) not in (0, int(msg.width)) or int(roi.height) not in (0, int(msg.height)):
        raise ValueError("camera_info with a region of interest is not supported")
    return Intrinsics(
        width=int(msg.width),
        height=int(msg.height),
        fx=float(k[0]),
        fy=float(k[4]),
        cx=float(k[2]),
        cy=float(k[5]),
        distortion_model=str(msg.distortion_model),
        distortion=tuple(np.asarray(msg.d, dtype=np.float64).reshape(-1).tolist()),
    )


def intrinsics_to_camera_info(factory: Any, intr: Intrinsics, stamp_ns: int, frame_id: str) -> Any:
    """Intrinsics → CameraInfo of a rectified camera (R = I, P = [K | 0])."""
    p = np.zeros((3, 4))
    p[:, :3] = intr.K
    roi = factory.make(
        "sensor_msgs/msg/RegionOfInterest",
        x_offset=0,
        y_offset=0,
        height=0,
        width=0,
        do_rectify=False,
    )
    return factory.make(
        "sensor_msgs/msg/CameraInfo",
        header=header(factory, stamp_ns, frame_id),
        height=intr.height,
        width=intr.width,
        distortion_model=intr.distortion_model,
        d=np.asarray(intr.distortion, dtype=np.float64),
        k=intr.K.reshape(-1),
        r=np.eye(3).reshape(-1),
        p=p.reshape(-1),
        binning_x=0,
        binning_y=0,
        roi=roi,
    )
