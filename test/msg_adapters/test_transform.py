"""camera_T_root as TransformStamped: round trip through rclpy and rosbags messages, and the
refusals (NaN, a quaternion that is not unit)."""

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from msg_adapters.factory import RclpyFactory, RosbagsFactory, stamp_ns
from msg_adapters.transform import matrix_to_transform, transform_to_matrix
from physgen_ros.geometry.transforms import pose_matrix


@pytest.mark.parametrize("rpy", [(0.1, -0.4, 2.0), (np.pi, 0.0, 0.0), (0.0, 0.0, 0.0)])
def test_round_trip_through_both_backends(rpy):
    m = pose_matrix([0.01, -0.2, 0.35], rpy)
    for factory in (RclpyFactory(), RosbagsFactory()):
        msg = matrix_to_transform(factory, m, 1_500_000_001, "camera", "l_hand_palm_link")
        assert stamp_ns(msg.header) == 1_500_000_001 and msg.child_frame_id == "l_hand_palm_link"
        np.testing.assert_allclose(transform_to_matrix(msg), m, atol=1e-12)
    ts = get_typestore(Stores.ROS2_JAZZY)
    raw = ts.serialize_cdr(matrix_to_transform(RosbagsFactory(ts), m, 5, "c", "r"),
                           "geometry_msgs/msg/TransformStamped")
    back = ts.deserialize_cdr(raw, "geometry_msgs/msg/TransformStamped")
    np.testing.assert_allclose(transform_to_matrix(back), m, atol=1e-12)


def test_nan_and_non_unit_quaternions_are_refused():
    msg = matrix_to_transform(RclpyFactory(), np.eye(4), 0, "c", "r")
    msg.transform.rotation.w = 0.5
    with pytest.raises(ValueError, match="unit quaternion"):
        transform_to_matrix(msg)
    msg.transform.rotation.w = 1.0
    msg.transform.translation.x = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        transform_to_matrix(msg)
