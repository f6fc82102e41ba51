"""The xela_can_bridge node over real DDS: virtual CAN bus in, ``tactile`` out."""

import threading
from pathlib import Path

import can
import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from sensor_msgs.msg import PointCloud2
from std_srvs.srv import Trigger

from msg_adapters.tactile import pointcloud2_to_readings
from physgen_ros.nodes.xela_can_bridge import XelaCanBridge
from physgen_ros.touch.bus import wait_for
from physgen_ros.touch.sensor_file import load_sensor_file
from physgen_ros.touch.xela import encode_taxel_frame, scan_frames

FIXTURE = Path(__file__).parent.parent / "fixtures" / "xela_sample.log"
TIMEOUT = 10.0


@pytest.fixture(scope="module")
def hand():
    return load_sensor_file()


class Ros:
    """One rclpy context with an executor spinning in a thread, plus a probe node that records
    what the bridge publishes."""

    def __init__(self):
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.probe = rclpy.create_node("probe", context=self.context)
        self.tactile, self.diagnostics = [], []
        self.probe.create_subscription(PointCloud2, "tactile", self.tactile.append, 100)
        self.probe.create_subscription(DiagnosticArray, "/diagnostics", self.diagnostics.append, 10)
        self.rezero = self.probe.create_client(Trigger, "/xela_can_bridge/rezero")
        self.executor.add_node(self.probe)
        self.bridge = None
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)

    def start_bridge(self, **params):
        overrides = [Parameter(k, value=v) for k, v in params.items()]
        self.bridge = XelaCanBridge(context=self.context, parameter_overrides=overrides)
        self.executor.add_node(self.bridge)
        self.thread.start()
        assert wait_for(lambda: self.bridge.pub.get_subscription_count() > 0, TIMEOUT)
        return self.bridge

    def start_live(self, bus, **params):
        """Start a bridge on ``bus``'s virtual channel and wait until its own bus is open: a
        virtual bus drops frames sent before a receiver exists, and on a loaded machine the
        bridge's thread can open it well after the node is up. The bridge's start-streaming
        command is the sign that it is listening."""
        bridge = self.start_bridge(**params)
        start = bus.recv(timeout=TIMEOUT)
        assert start is not None, "the bridge never opened its bus"
        return bridge, start

    def latest(self, predicate=lambda r: True):
        """Wait for a tactile message whose readings satisfy ``predicate``."""

        def found():
            return any(predicate(pointcloud2_to_readings(m)[0]) for m in list(self.tactile))

        assert wait_for(found, TIMEOUT), f"{len(self.tactile)} tactile messages, none matched"
        return next(
            pointcloud2_to_readings(m)[0]
            for m in reversed(list(self.tactile))
            if predicate(pointcloud2_to_readings(m)[0])
        )

    def close(self):
        self.executor.shutdown(timeout_sec=2.0)
        if self.bridge is not None:
            self.bridge.destroy_node()
        self.probe.destroy_node()
        rclpy.shutdown(context=self.context)
        self.thread.join(timeout=2.0)


@pytest.fixture
def ros():
    r = Ros()
    yield r
    r.close()


def _live(channel):
    return {
        "interface": "virtual",
        "channel": channel,
        "baseline_samples": 2,
        "drift_alpha": 0.0,
        "publish_rate": 50.0,
        "z_on": 60.0,
        "z_off": 40.0,
    }


def _scan(hand, z_extra=0, pressed=()):
    raw = np.tile(np.array([32512, 32512, 36000]), (hand.num_taxels, 1))
    raw[:, 2] += np.arange(hand.num_taxels) + z_extra
    raw[list(pressed), 2] += 500
    return raw.astype(np.uint16)


def test_frames_on_a_virtual_bus_come_out_as_tactile(ros, hand):
    with can.Bus(interface="virtual", channel="bridge_live") as bus:
        _, start = ros.start_live(bus, **_live("bridge_live"))  # the bridge asks boards to stream
        assert start.arbitration_id == 0x201 and bytes(start.data) == b"\x07\x00"
        for raw in (_scan(hand), _scan(hand), _scan(hand, pressed=[20, 40])):
            for msg in scan_frames(hand, raw):
                bus.send(msg)
        pressed = _scan(hand, pressed=[20, 40])
        r = ros.latest(lambda r: np.array_equal(r.raw, pressed))
    assert r.calibrated.all() and np.flatnonzero(r.contact).tolist() == [20, 40]
    np.testing.assert_allclose(r.delta[[20, 40], 2], 500)
    msg = ros.tactile[-1]
    assert msg.header.frame_id == "l_hand_palm_link" and msg.width == hand.num_taxels
    now = ros.bridge.get_clock().now().nanoseconds
    assert abs(msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec - now) < 5 * 10**9


def test_garbage_frames_are_counted_and_do_not_kill_it(ros, hand):
    with can.Bus(interface="virtual", channel="bridge_garbage") as bus:
        ros.start_live(bus, **_live("bridge_garbage"), warn_period=0.1)
        garbage = [
            can.Message(arbitration_id=0x710, data=[1, 2, 3], is_extended_id=False),
            can.Message(arbitration_id=0x7F0, data=bytes(8), is_extended_id=False),
            can.Message(arbitration_id=0x710, data=bytes(8), is_extended_id=False),
            can.Message(arbitration_id=0x710, is_remote_frame=True, is_extended_id=False),
            can.Message(arbitration_id=0x20000004, is_error_frame=True),
        ]
        for _ in range(20):
            for msg in garbage:
                bus.send(msg)
        good = _scan(hand, z_extra=7)
        for msg in scan_frames(hand, good):
            bus.send(msg)
        bus.send(encode_taxel_frame(0x710, 1, 2, 3))
        r = ros.latest(lambda r: r.raw[0].tolist() == [1, 2, 3])
    np.testing.assert_array_equal(r.raw[1:], good[1:])
    assert ros.thread.is_alive()

    def decoder_status():
        for array_msg in list(ros.diagnostics):
            for st in array_msg.status:
                values = {kv.key: kv.value for kv in st.values}
                if st.name == "xela_can_bridge: decoder" and values["rejected_wrong_dlc"] == "20":
                    return st, values
        return None

    assert wait_for(lambda: decoder_status() is not None, TIMEOUT)
    status, values = decoder_status()
    assert status.level == DiagnosticStatus.WARN == b"\x01"
    assert values["rejected_unknown_id"] == "20" and values["rejected_out_of_range"] == "20"
    assert values["rejected_remote_frame"] == "20" and values["rejected_error_frame"] == "20"
    names = {st.name for a in ros.diagnostics for st in a.status}
    assert "xela_can_bridge: CAN bus" in names


def test_rezero_service(ros, hand):
    with can.Bus(interface="virtual", channel="bridge_rezero") as bus:
        ros.start_live(bus, **_live("bridge_rezero"))
        for _ in range(3):
            for msg in scan_frames(hand, _scan(hand)):
                bus.send(msg)
        ros.latest(lambda r: r.calibrated.all())
        assert ros.rezero.wait_for_service(timeout_sec=TIMEOUT)
        future = ros.rezero.call_async(Trigger.Request())
        assert wait_for(future.done, TIMEOUT)
        assert future.result().success and "re-zeroing 64 taxels" in future.result().message
        # a raised level becomes the new zero instead of a contact
        for msg in scan_frames(hand, _scan(hand, z_extra=300)):
            bus.send(msg)
        ros.latest(lambda r: not r.calibrated.any() and r.raw[0, 2] == 36300)
        for msg in scan_frames(hand, _scan(hand, z_extra=300)) * 2:
            bus.send(msg)
        r = ros.latest(lambda r: r.calibrated.all())
    assert not r.contact.any() and not r.delta.any()


def test_replays_a_candump_log(ros, hand):
    ros.start_bridge(
        log_file=str(FIXTURE),
        replay_realtime=False,
        baseline_samples=10,
        drift_alpha=0.0,
        replay_start_delay=0.5,
    )
    # the fixture ends with two taxels of sensor 2 pressed by 300 counts (see test_xela.py)
    r = ros.latest(lambda r: r.calibrated.all() and r.contact.any())
    assert np.flatnonzero(r.contact).tolist() == [21, 22]
    np.testing.assert_allclose(r.delta[[21, 22], 2], 300, atol=1)
    assert wait_for(lambda: ros.bridge.source.state == "replay_done", TIMEOUT)


def test_a_bus_that_fails_to_open_is_retried_and_reported(ros, hand):
    opens = []

    def factory(config):
        opens.append(config.channel)
        if len(opens) == 1:
            raise can.CanInitializationError("no such device")
        return can.Bus(interface="virtual", channel=config.channel)

    with can.Bus(interface="virtual", channel="bridge_retry") as bus:
        overrides = [
            Parameter(k, value=v)
            for k, v in {**_live("bridge_retry"), "backoff_initial": 0.05}.items()
        ]
        ros.bridge = XelaCanBridge(
            context=ros.context, parameter_overrides=overrides, bus_factory=factory
        )
        ros.executor.add_node(ros.bridge)
        ros.thread.start()
        assert wait_for(lambda: ros.bridge.source.state == "connected", TIMEOUT)
        assert wait_for(lambda: ros.bridge.pub.get_subscription_count() > 0, TIMEOUT)
        for msg in scan_frames(hand, _scan(hand)):
            bus.send(msg)
        ros.latest(lambda r: r.raw[0, 2] == 36000)

    def bus_values():
        for array_msg in list(ros.diagnostics):
            for st in array_msg.status:
                if st.name == "xela_can_bridge: CAN bus":
                    return {kv.key: kv.value for kv in st.values}
        return None

    assert wait_for(lambda: bus_values() is not None, TIMEOUT)
    values = bus_values()
    assert values["errors"] == "1" and values["reconnects"] == "1"
    assert "no such device" in values["last_error"]
