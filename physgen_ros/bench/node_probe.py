"""The DDS side of ``physgen bench node``: a probe in the bench's own process that streams a
sample's input messages to the node at the robot's rates, receives its Markers raw (arrival
times, no deserialisation), calls ``~/reconstruct`` and reads the node's ``/diagnostics``.
"""

from __future__ import annotations

import threading
import time
from typing import Any

CAMERA_HZ, JOINTS_HZ, TACTILE_HZ = 15.0, 100.0, 100.0


class Probe:
    """Publishers on the node's inputs, a raw Marker subscription, the service client and a
    streaming thread, in a private rclpy context."""

    def __init__(self, namespace: str, msgs: dict) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import qos_profile_sensor_data
        from sensor_msgs.msg import CameraInfo, Image, JointState, PointCloud2
        from std_srvs.srv import Trigger
        from visualization_msgs.msg import Marker

        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node("bench_probe", namespace=namespace, context=self.context)
        types = {
            "image": (Image, "camera/image"),
            "camera_info": (CameraInfo, "camera/camera_info"),
            "object_mask": (Image, "masks/object"),
            "hand_mask": (Image, "masks/hand"),
            "joint_states": (JointState, "joint_states"),
            "tactile": (PointCloud2, "tactile"),
        }
        self.pubs = {
            k: self.node.create_publisher(cls, topic, qos_profile_sensor_data)
            for k, (cls, topic) in types.items()
        }
        self.msgs = msgs
        self.markers: list[tuple[float, bytes]] = []
        self.diagnostics: list[Any] = []
        node_ns = f"{namespace}/reconstruction_node/"
        # the bench waits on events, not in sleep loops: its own polling took CPU from the
        # node it measures (a 1-2 ms loop, ~4 % of a core)
        self.marker_arrived = threading.Event()
        self.node.create_subscription(
            Marker, node_ns + "object_marker", self._on_marker, 1, raw=True
        )
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self.diagnostics.append, 10)
        self.client = self.node.create_client(Trigger, node_ns + "reconstruct")
        self.trigger_type = Trigger
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._spin = threading.Thread(target=self.executor.spin, daemon=True)
        self._spin.start()
        self._stop = threading.Event()
        self._stream = threading.Thread(target=self._publish_loop, daemon=True)

    def _on_marker(self, raw: bytes) -> None:
        self.markers.append((time.perf_counter(), raw))
        self.marker_arrived.set()

    def start_streaming(self) -> None:
        self._stream.start()

    def _publish_loop(self) -> None:
        """Camera group, joints and tactile at their rates, stamped with the current time
        (sensors a millisecond before the image, as in the bags)."""
        periods = {
            "camera": 1 / CAMERA_HZ,
            "joint_states": 1 / JOINTS_HZ,
            "tactile": 1 / TACTILE_HZ,
        }
        due = dict.fromkeys(periods, time.monotonic())
        while not self._stop.is_set():
            now = time.monotonic()
            stamp = time.time_ns()
            for stream, period in periods.items():
                if now < due[stream]:
                    continue
                due[stream] += period
                if stream == "camera":
                    for key in ("image", "camera_info", "object_mask", "hand_mask"):
                        self._publish(key, stamp)
                else:
                    self._publish(stream, stamp - 1_000_000)
            time.sleep(max(0.0, min(due.values()) - time.monotonic()))

    def _publish(self, key: str, stamp_ns: int) -> None:
        msg = self.msgs[key]
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
        self.pubs[key].publish(msg)

    def trigger(self, timeout: float, alive: Any = lambda: True) -> Any:
        """Call ``~/reconstruct``; raise if it does not answer in ``timeout`` or ``alive()``
        turns false (the node process died)."""
        answered = threading.Event()
        future = self.client.call_async(self.trigger_type.Request())
        future.add_done_callback(lambda _f: answered.set())
        deadline = time.monotonic() + timeout
        while not answered.wait(0.25):
            if time.monotonic() > deadline:
                raise TimeoutError(f"~/reconstruct did not answer within {timeout:.0f} s")
            if not alive():
                raise RuntimeError("the node process died during the request")
        return future.result()

    def node_rates(self) -> dict[str, float]:
        """Input rates the node reported on its last diagnostics [Hz]."""
        for msg in reversed(self.diagnostics):
            for status in msg.status:
                if status.name.startswith("reconstruction_node"):
                    return {
                        kv.key[len("rate_") : -len("_hz")]: float(kv.value)
                        for kv in status.values
                        if kv.key.startswith("rate_")
                    }
        return {}

    def close(self) -> None:
        import rclpy

        self._stop.set()
        if self._stream.is_alive():
            self._stream.join(timeout=5.0)
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)
