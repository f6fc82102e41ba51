"""A CAN frame source that keeps going: a live python-can bus with reconnects, or a log replay.

The bridge node must survive a bus that errors or disappears (an unplugged USB-CAN adapter, a
``can0`` taken down): :class:`CanSource` runs the receive loop in a daemon thread, and on any
``can.CanError`` / ``OSError`` shuts the bus down, waits, and reopens it with exponential
backoff (``backoff_initial`` doubling up to ``backoff_max``; reset once frames flow again). It
sends the boards' start commands after every (re)connect, since a power-cycled board is silent
until told to stream. With ``log_file`` set it replays a recorded log (``can.LogReader``:
candump ``.log``, ``.asc``, ``.blf``, …) through ``can.MessageSync`` once and stops.

ROS-free, so tests drive it with python-can's ``virtual`` interface or a failing bus factory.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import can

# States reported on /diagnostics.
CONNECTING, CONNECTED, BACKOFF, REPLAYING, REPLAY_DONE, FAILED, STOPPED = (
    "connecting", "connected", "backoff", "replaying", "replay_done", "failed", "stopped",
)


@dataclass(frozen=True)
class BusConfig:
    """Where frames come from.

    Parameters
    ----------
    interface, channel : str
        python-can interface and channel (``socketcan``/``can0`` on the robot, ``virtual`` in
        tests).
    bitrate : int
        Bit rate [bit/s] for interfaces that set it (XELA: 1 Mbit/s).
    log_file : str
        If non-empty, replay this CAN log instead of opening a bus.
    replay_realtime : bool
        Replay with the recorded timing (``True``) or as fast as possible.
    replay_start_delay : float
        Wait [s] before a replay starts, so subscribers can match first (a fast replay of a
        short log is otherwise over before DDS discovery completes).
    send_start : bool
        Send the start-streaming commands after connecting.
    recv_timeout : float
        Receive poll period [s]: how quickly ``stop()`` takes effect.
    backoff_initial, backoff_max : float
        Reconnect delays [s].
    """

    interface: str = "virtual"
    channel: str = "xela"
    bitrate: int = 1_000_000
    log_file: str = ""
    replay_realtime: bool = True
    replay_start_delay: float = 0.0
    send_start: bool = True
    recv_timeout: float = 0.1
    backoff_initial: float = 0.5
    backoff_max: float = 10.0

    def __post_init__(self) -> None:
        if not self.log_file and (not self.interface or not self.channel):
            raise ValueError("interface and channel must be set (or log_file)")
        if int(self.bitrate) != self.bitrate or self.bitrate <= 0:
            raise ValueError(f"bitrate must be a positive integer, got {self.bitrate}")
        if self.replay_start_delay < 0:
            raise ValueError(f"replay_start_delay must be ≥ 0 s, got {self.replay_start_delay}")
        if self.recv_timeout <= 0:
            raise ValueError(f"recv_timeout must be > 0 s, got {self.recv_timeout}")
        if not 0 < self.backoff_initial <= self.backoff_max:
            raise ValueError("need 0 < backoff_initial ≤ backoff_max")


BusFactory = Callable[[BusConfig], can.BusABC]


def open_bus(config: BusConfig) -> can.BusABC:
    """The default factory: ``can.Bus(interface, channel, bitrate)``."""
    return can.Bus(interface=config.interface, channel=config.channel, bitrate=config.bitrate)


class CanSource:
    """Background receive loop handing every frame to ``on_frame``.

    Parameters
    ----------
    config : BusConfig
    on_frame : callable
        Called in the source thread with each ``can.Message``; must not raise (the decoder
        never does).
    start_frames : sequence of can.Message
        Sent after every connect when ``config.send_start``.
    bus_factory : callable, optional
        ``BusConfig → can.BusABC``; defaults to :func:`open_bus`.

    Attributes (read from other threads; plain values, updated atomically)
    ----------
    state : str
        One of the module's state constants.
    last_error : str
        The latest bus error, ``""`` if none.
    errors, reconnects, frames : int
        Bus errors seen, reconnect attempts, frames received.
    """

    def __init__(self, config: BusConfig, on_frame: Callable[[can.Message], None],
                 start_frames: Sequence[can.Message] = (),
                 bus_factory: BusFactory | None = None) -> None:
        self.config = config
        self._on_frame = on_frame
        self._start_frames = tuple(start_frames)
        self._factory = open_bus if bus_factory is None else bus_factory
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._bus: can.BusABC | None = None
        self.state = STOPPED
        self.last_error = ""
        self.errors = 0
        self.reconnects = 0
        self.frames = 0

    def start(self) -> None:
        """Start the receive thread (once)."""
        if self._thread is not None:
            raise RuntimeError("CanSource already started")
        target = self._replay if self.config.log_file else self._run
        self._thread = threading.Thread(target=target, name="xela-can", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        """Stop the thread and release the bus."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
        self.state = STOPPED

    @property
    def bus_state(self) -> str:
        """The controller's error state (``ACTIVE``/``PASSIVE``/``ERROR``) when connected."""
        bus = self._bus
        if bus is None:
            return "none"
        try:
            return bus.state.name
        except (NotImplementedError, AttributeError, can.CanError):
            return "unknown"

    # ----------------------------------------------------------------- loops
    def _fail(self, err: BaseException) -> None:
        self.errors += 1
        self.last_error = f"{type(err).__name__}: {err}"

    def _run(self) -> None:
        delay = self.config.backoff_initial
        while not self._stop.is_set():
            self.state = CONNECTING
            got_frames = self._session()
            if self._stop.is_set():
                break
            # A session that delivered frames was healthy: start backing off from scratch.
            delay = self.config.backoff_initial if got_frames else delay
            self.state = BACKOFF
            self._stop.wait(delay)
            delay = min(2.0 * delay, self.config.backoff_max)
            self.reconnects += 1

    def _session(self) -> bool:
        """One connect → receive → error cycle; returns whether any frame arrived."""
        got = False
        try:
            self._bus = self._factory(self.config)
            self.state = CONNECTED
            if self.config.send_start:
                for frame in self._start_frames:
                    self._bus.send(frame)
            while not self._stop.is_set():
                msg = self._bus.recv(timeout=self.config.recv_timeout)
                if msg is not None:
                    got = True
                    self.frames += 1
                    self._on_frame(msg)
        except (can.CanError, OSError, ValueError) as err:
            # ValueError: python-can's answer to a bad channel name for some interfaces.
            self._fail(err)
        finally:
            bus, self._bus = self._bus, None
            if bus is not None:
                try:
                    bus.shutdown()
                except (can.CanError, OSError) as err:
                    self._fail(err)
        return got

    def _replay(self) -> None:
        path = Path(self.config.log_file)
        self.state = REPLAYING
        if self._stop.wait(self.config.replay_start_delay):
            return
        try:
            with can.LogReader(str(path)) as reader:
                sync = can.MessageSync(reader, timestamps=self.config.replay_realtime, gap=0.0)
                for msg in sync:
                    if self._stop.is_set():
                        return
                    self.frames += 1
                    self._on_frame(msg)
        except (OSError, ValueError, can.CanError) as err:
            self._fail(err)
            self.state = FAILED
            return
        self.state = REPLAY_DONE


def wait_for(predicate: Callable[[], bool], timeout: float, period: float = 0.01) -> bool:
    """Poll ``predicate`` until true or ``timeout`` [s] passes (tests and startup checks)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(period)
    return predicate()
