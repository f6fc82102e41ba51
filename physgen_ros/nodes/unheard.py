"""Publishers a subscription cannot hear: an incompatible QoS or another message type.

DDS matches a publisher and a subscription only when their QoS are compatible and their types
agree; otherwise nothing arrives and nothing fails. rclpy reports incompatible QoS through the
subscription's event handlers, but the reconstruction node keeps those out of its wait set
(they would wake it without end while data waits in the polled readers; see
``input_polling.PolledInputs``). So the node asks the ROS graph instead, once per
diagnostics period: a publisher on an input's topic that cannot match is named in
``/diagnostics`` and the log, where an operator who sees ``rate_<input>_hz: 0.0`` looks.
"""

from __future__ import annotations

from typing import Any

from rclpy.exceptions import InvalidHandle
from rclpy.qos import QoSCompatibility, QoSProfile, qos_check_compatible


def type_name(msg_type: Any) -> str:
    """``sensor_msgs/msg/Image`` for the Python class ``sensor_msgs.msg.Image``."""
    return f"{msg_type.__module__.split('.')[0]}/msg/{msg_type.__name__}"


def unheard_publishers(
    publishers: list[Any], subscription_qos: QoSProfile, msg_type: Any
) -> list[str]:
    """One line per publisher (``TopicEndpointInfo``) on the topic that cannot reach a
    subscription with ``subscription_qos`` and ``msg_type``; [] when all can."""
    expected = type_name(msg_type)
    problems = []
    for info in publishers:
        who = f"{info.node_namespace.rstrip('/')}/{info.node_name}"
        if info.topic_type != expected:
            problems.append(f"{who} publishes {info.topic_type}, expected {expected}")
            continue
        compat, reason = qos_check_compatible(info.qos_profile, subscription_qos)
        if compat == QoSCompatibility.ERROR:
            # rclpy's reason reads "ERROR: Best effort publisher and reliable subscription;"
            reason = reason.strip().removeprefix("ERROR:").strip().rstrip(";")
            problems.append(f"{who}: incompatible QoS: {reason[:1].lower()}{reason[1:]}")
    return problems


def unheard_inputs(
    node: Any, inputs: list[tuple[str, Any, Any]], logged: set
) -> dict[str, list[str]]:
    """Input key → :func:`unheard_publishers` of its subscription, for each ``(key,
    subscription, callback)`` of ``node``'s inputs that has some; each new line is logged once
    (``logged`` holds the ``(topic, line)`` pairs already logged)."""
    found = {}
    for key, sub, _ in list(inputs):
        try:
            pubs = node.get_publishers_info_by_topic(sub.topic_name)
        except (RuntimeError, InvalidHandle):  # shutting down
            continue
        problems = unheard_publishers(pubs, sub.qos_profile, sub.msg_type)
        if problems:
            found[key] = problems
        for line in problems:
            if (sub.topic_name, line) not in logged:
                logged.add((sub.topic_name, line))
                node.get_logger().warning(f"{sub.topic_name}: cannot hear {line}")
    return found
