"""``xela_can_bridge``: XELA uSkin boards on a CAN bus → ``tactile`` (sensor_msgs/PointCloud2).

A thin shell: frames come from :class:`physgen_ros.touch.bus.CanSource` (live bus with
reconnect/backoff, or a log replay) and go into :class:`physgen_ros.touch.xela.XelaDecoder`;
this node only publishes, serves and reports.

Interfaces (relative names, remappable):

- publishes ``tactile`` (sensor_msgs/PointCloud2, reliable, depth 10) at ``publish_rate`` Hz
  whenever new readings arrived; layout and frames as in :mod:`msg_adapters.tactile`:
  ``header.frame_id`` = the hand's root link (``frame_id`` parameter, default the sensor file's
  ``root_link``), taxel positions in each fingertip link frame. ``header.stamp`` is the bus
  timestamp of the newest frame (host clock on socketcan/virtual) when it lies within 1 s of
  the node clock, else the publish time (log replays, buses with their own clock).
- service ``~/rezero`` (std_srvs/Trigger): new baselines from the next ``baseline_samples``
  readings of every taxel.
- ``/diagnostics`` (diagnostic_msgs/DiagnosticArray) at 1 Hz: ``"<node>: CAN bus"`` (source
  state, controller state, frame rate, errors, reconnects) and ``"<node>: decoder"`` (accepted
  rate, rejected frames by reason, calibrated and contacted taxels).

Parameters: ``interface``, ``channel``, ``bitrate``, ``sensor_file`` (empty: the iCub mk3 left
hand's), ``log_file`` (replay instead of a bus), ``replay_realtime``, ``replay_start_delay``
(seconds before a replay starts, for subscribers to connect), ``send_start``,
``baseline_samples``, ``z_on``, ``z_off``, ``xy_on``, ``xy_off`` (≤ 0 disables XY),
``drift_alpha``, ``publish_rate``, ``frame_id``, ``backoff_initial``, ``backoff_max``,
``warn_period`` (seconds between repeated warnings about malformed frames).
"""

from __future__ import annotations

import threading

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2
from std_srvs.srv import Trigger

from msg_adapters.tactile import readings_to_pointcloud2
from physgen_ros.touch import bus as xela_bus
from physgen_ros.touch.bus import BusConfig, BusFactory, CanSource
from physgen_ros.touch.sensor_file import load_sensor_file
from physgen_ros.touch.xela import REJECT_REASONS, ContactConfig, XelaDecoder, start_messages

OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR
_STAMP_TOLERANCE_NS = 1_000_000_000


class XelaCanBridge(Node):
    """The bridge node; ``bus_factory`` lets tests substitute a failing bus (not rclpy)."""

    def __init__(
        self, node_name: str = "xela_can_bridge", *, bus_factory: BusFactory | None = None, **kwargs
    ) -> None:
        super().__init__(node_name, **kwargs)
        p = self.declare_parameter
        bus = BusConfig(
            interface=p("interface", "socketcan").value,
            channel=p("channel", "can0").value,
            bitrate=p("bitrate", 1_000_000).value,
            log_file=p("log_file", "").value,
            replay_realtime=p("replay_realtime", True).value,
            replay_start_delay=p("replay_start_delay", 1.0).value,
            send_start=p("send_start", True).value,
            backoff_initial=p("backoff_initial", 0.5).value,
            backoff_max=p("backoff_max", 10.0).value,
        )
        xy_on, xy_off = p("xy_on", -1.0).value, p("xy_off", -1.0).value
        contact = ContactConfig(
            baseline_samples=p("baseline_samples", 50).value,
            z_on=p("z_on", 60.0).value,
            z_off=p("z_off", 40.0).value,
            xy_on=xy_on if xy_on > 0 else None,
            xy_off=xy_off if xy_on > 0 else None,
            drift_alpha=p("drift_alpha", 0.002).value,
        )
        self.hand = load_sensor_file(p("sensor_file", "").value or None)
        self.frame_id = p("frame_id", "").value or self.hand.root_link
        rate = p("publish_rate", 100.0).value
        self._warn_period = p("warn_period", 5.0).value
        if rate <= 0:
            raise ValueError(f"publish_rate must be > 0 Hz, got {rate}")
        self._live = not bus.log_file
        self._positions, _ = self.hand.geometry(*self.hand.taxel_table())

        self._lock = threading.Lock()  # the decoder is fed from the CAN thread
        self.decoder = XelaDecoder(self.hand, contact)
        self._published_at = -1  # decoder.accepted at the last publish
        self._diag_prev = (0, 0, self.get_clock().now().nanoseconds)
        self._rejected_seen = 0
        self._errors_seen = 0

        self.pub = self.create_publisher(PointCloud2, "tactile", 10)
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.create_service(Trigger, "~/rezero", self._on_rezero)
        self.create_timer(1.0 / rate, self._publish)
        self.create_timer(1.0, self._diagnostics)
        self.source = CanSource(bus, self._on_frame, start_messages(self.hand), bus_factory)
        self.source.start()
        self.get_logger().info(
            f"{self.hand.num_taxels} taxels on {len(self.hand.sensors)} sensors; reading "
            + (f"log {bus.log_file}" if bus.log_file else f"{bus.interface}:{bus.channel}")
        )

    # ----------------------------------------------------------- CAN thread
    def _on_frame(self, msg) -> None:
        with self._lock:
            self.decoder.feed(msg)

    # ----------------------------------------------------------- ROS thread
    def _publish(self) -> None:
        with self._lock:
            if self.decoder.accepted == self._published_at:
                return
            self._published_at = self.decoder.accepted
            readings = self.decoder.readings()
            rejected = sum(self.decoder.rejected.values())
            counts = dict(self.decoder.rejected)
        now = self.get_clock().now().nanoseconds
        stamp = round(readings.stamp * 1e9)
        if not self._live or abs(stamp - now) > _STAMP_TOLERANCE_NS:
            stamp = now
        self.pub.publish(readings_to_pointcloud2(readings, self._positions, self.frame_id, stamp))
        if rejected > self._rejected_seen:
            self._rejected_seen = rejected
            self.get_logger().warning(
                f"malformed CAN frames so far: {counts}", throttle_duration_sec=self._warn_period
            )

    def _on_rezero(self, request, response):
        with self._lock:
            self.decoder.rezero()
        response.success = True
        response.message = (
            f"re-zeroing {self.hand.num_taxels} taxels over the next "
            f"{self.decoder.config.baseline_samples} readings each"
        )
        self.get_logger().info(response.message)
        return response

    def _diagnostics(self) -> None:
        now = self.get_clock().now().nanoseconds
        src = self.source
        with self._lock:
            accepted = self.decoder.accepted
            rejected = {r: self.decoder.rejected.get(r, 0) for r in REJECT_REASONS}
            calibrated = int(self.decoder.calibrated.sum())
            contacts = int((self.decoder.contact & self.decoder.calibrated).sum())
            commands = self.decoder.commands
        if src.errors > self._errors_seen:
            self._errors_seen = src.errors
            self.get_logger().warning(
                f"CAN bus error ({src.errors} so far, retrying with backoff): {src.last_error}",
                throttle_duration_sec=self._warn_period,
            )
        frames = src.frames
        prev_frames, prev_accepted, prev_t = self._diag_prev
        dt = max((now - prev_t) * 1e-9, 1e-9)
        self._diag_prev = (frames, accepted, now)
        frame_rate, accept_rate = (frames - prev_frames) / dt, (accepted - prev_accepted) / dt

        name = self.get_name()
        bus = DiagnosticStatus(name=f"{name}: CAN bus", hardware_id=self._hardware_id())
        if src.state in (xela_bus.BACKOFF, xela_bus.FAILED, xela_bus.CONNECTING):
            bus.level, bus.message = ERROR, f"{src.state}: {src.last_error or 'no bus'}"
        elif src.state == xela_bus.REPLAY_DONE:
            bus.level, bus.message = OK, "log replay finished"
        elif frame_rate == 0:
            bus.level, bus.message = WARN, "no frames"
        else:
            bus.level, bus.message = OK, f"{frame_rate:.0f} frames/s"
        bus.values = _kv(
            state=src.state,
            controller_state=src.bus_state,
            frame_rate_hz=f"{frame_rate:.1f}",
            frames=frames,
            errors=src.errors,
            reconnects=src.reconnects,
            last_error=src.last_error,
            start_commands_seen=commands,
        )
        dec = DiagnosticStatus(name=f"{name}: decoder", hardware_id=self._hardware_id())
        bad = sum(rejected.values())
        dec.level = OK if bad == 0 else WARN
        dec.message = f"{calibrated}/{self.hand.num_taxels} calibrated, {contacts} in contact" + (
            f", {bad} malformed frames" if bad else ""
        )
        dec.values = _kv(
            accepted_rate_hz=f"{accept_rate:.1f}",
            accepted=accepted,
            calibrated_taxels=calibrated,
            contact_taxels=contacts,
            **{f"rejected_{r}": n for r, n in rejected.items()},
        )
        msg = DiagnosticArray(status=[bus, dec])
        msg.header.stamp = self.get_clock().now().to_msg()
        self.diag_pub.publish(msg)

    def _hardware_id(self) -> str:
        cfg = self.source.config
        return f"log:{cfg.log_file}" if cfg.log_file else f"{cfg.interface}:{cfg.channel}"

    def destroy_node(self) -> None:
        self.source.stop()
        super().destroy_node()


def _kv(**values) -> list[KeyValue]:
    return [KeyValue(key=k, value=str(v)) for k, v in values.items()]


def main(args: list[str] | None = None) -> None:
    """Console script ``xela_can_bridge``."""
    rclpy.init(args=args)  # returns None on Jazzy: no context manager
    node = None
    try:
        node = XelaCanBridge()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
