"""CanSource: live virtual bus, reconnect with backoff after errors, log replay."""

from pathlib import Path

import can
import pytest

from physgen_ros.touch import bus as xela_bus
from physgen_ros.touch.bus import BusConfig, CanSource, wait_for

# generous: wait_for returns as soon as the condition holds, and CI machines can be loaded
TIMEOUT = 10.0

FIXTURE = Path(__file__).parent.parent / "fixtures" / "xela_sample.log"
FAST = {"backoff_initial": 0.02, "backoff_max": 0.08, "recv_timeout": 0.01}


class FlakyFactory:
    """Fails to open ``fail_opens`` times, then opens virtual buses whose first ``recv`` after
    ``frames_before_error`` frames raises, like an adapter that is unplugged."""

    def __init__(self, channel, fail_opens=2, frames_before_error=None):
        self.channel, self.fail_opens = channel, fail_opens
        self.frames_before_error = frames_before_error
        self.opens = 0

    def __call__(self, config):
        self.opens += 1
        if self.opens <= self.fail_opens:
            raise can.CanInitializationError("adapter not found")
        bus = can.Bus(interface="virtual", channel=self.channel)
        if self.frames_before_error is not None and self.opens == self.fail_opens + 1:
            recv, budget = bus.recv, [self.frames_before_error]

            def failing_recv(timeout=None):
                if budget[0] == 0:
                    raise can.CanOperationError("bus went away")
                msg = recv(timeout)
                if msg is not None:
                    budget[0] -= 1
                return msg

            bus.recv = failing_recv
        return bus


def test_frames_reach_the_callback_and_start_commands_go_out():
    got = []
    start = can.Message(arbitration_id=0x201, data=[7, 0], is_extended_id=False)
    with can.Bus(interface="virtual", channel="bus_live") as peer:
        src = CanSource(BusConfig(channel="bus_live", **FAST), got.append, [start])
        src.start()
        try:
            first = peer.recv(timeout=TIMEOUT)
            assert first.arbitration_id == 0x201 and bytes(first.data) == b"\x07\x00"
            peer.send(can.Message(arbitration_id=0x710, data=bytes(8), is_extended_id=False))
            assert wait_for(lambda: len(got) == 1, TIMEOUT)
            assert src.state == xela_bus.CONNECTED and src.bus_state == "ACTIVE"
        finally:
            src.stop()
    assert src.state == xela_bus.STOPPED


def test_reconnects_with_backoff_after_open_and_receive_errors():
    got = []
    factory = FlakyFactory("bus_flaky", fail_opens=2, frames_before_error=1)
    src = CanSource(BusConfig(channel="bus_flaky", **FAST), got.append, bus_factory=factory)
    with can.Bus(interface="virtual", channel="bus_flaky") as peer:
        src.start()
        try:
            # two failed opens, then a bus that dies after one frame, then a healthy one
            assert wait_for(lambda: factory.opens >= 3 and src.state == xela_bus.CONNECTED, TIMEOUT)
            peer.send(can.Message(arbitration_id=0x710, data=bytes(8), is_extended_id=False))
            assert wait_for(lambda: factory.opens >= 4 and src.state == xela_bus.CONNECTED, TIMEOUT)
            peer.send(can.Message(arbitration_id=0x711, data=bytes(8), is_extended_id=False))
            assert wait_for(lambda: len(got) == 2, TIMEOUT)
        finally:
            src.stop()
    assert src.errors == 3 and src.reconnects == 3
    assert "bus went away" in src.last_error
    assert [m.arbitration_id for m in got] == [0x710, 0x711]


def test_log_replay_and_missing_log():
    got = []
    src = CanSource(BusConfig(log_file=str(FIXTURE), replay_realtime=False), got.append)
    src.start()
    assert wait_for(lambda: src.state == xela_bus.REPLAY_DONE, TIMEOUT)
    assert len(got) == len(FIXTURE.read_text().splitlines())
    missing = CanSource(BusConfig(log_file="/nonexistent/x.log"), got.append)
    missing.start()
    assert wait_for(lambda: missing.state == xela_bus.FAILED, TIMEOUT)
    assert missing.errors == 1


def test_config_is_validated():
    with pytest.raises(ValueError):
        BusConfig(backoff_initial=0.0)
    with pytest.raises(ValueError):
        BusConfig(bitrate=0)
