"""XELA uSkin over classic CAN: frame decoding, baselines, contact detection.

Wire format (public XELA drivers, classic CAN at 1 Mbit/s, 11-bit ids): the host starts a
board streaming with id ``0x200 | board`` and data ``[7, 0]``; then every taxel answers with its
own frame, id ``0x710 + taxel`` for a single board, bytes 1–6 = big-endian uint16 X, Y, Z
(byte 0 unused). Which id belongs to which (sensor, taxel) differs between models, so the map
comes from the hand's sensor file (:mod:`physgen_ros.touch.sensor_file`), not from code.

Readings are raw magnetometer counts. X, Y rest near mid-scale (~32512); Z rests at a per-taxel
offset (~35–37k) and grows with normal load. So each taxel gets a baseline (mean of its first
``baseline_samples`` readings), deltas are ``raw − baseline``, and a taxel is in contact when
its Z delta rises above ``z_on`` counts; it leaves contact when it falls below ``z_off``
(hysteresis, so noise at the threshold does not chatter). Optionally the XY (shear) norm can
also switch contact on. While a calibrated taxel is out of contact its baseline follows the raw
value with a slow EMA, absorbing temperature drift and magnetic creep.

:class:`XelaDecoder` is the one stateful object. It never raises on bad input: malformed frames
are rejected and counted by reason (:data:`REJECT_REASONS`), which the bridge node reports on
``/diagnostics``. The same decoder is fed from XELA's own ROS 2 server bags (``SensStream``) by
``touch.xela_server.update_from_sensstream``.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import numpy as np

from physgen_ros.touch.sensor_file import HandSensors

# Why each kind of frame is refused; the keys of XelaDecoder.rejected.
REJECT_REASONS = (
    "not_a_frame",  # something that is not a can.Message
    "error_frame",  # CAN error frame (bus trouble, reported by the controller)
    "remote_frame",  # RTR frames carry no data
    "extended_id",  # XELA uses 11-bit ids only
    "fd_frame",  # CAN FD frame on a classic CAN sensor bus
    "wrong_dlc",  # a reply that is not 7 or 8 bytes long
    "unknown_id",  # an id the sensor file does not map to a taxel
    "out_of_range",  # a reading outside [raw_min, raw_max] (0 / 0xFFFF: saturated or absent)
)
_ACCEPTED_DLC = (7, 8)  # bytes 0–6 are needed; drivers send 8


@dataclass(frozen=True)
class ContactConfig:
    """Baseline and contact-detection parameters (all in raw counts unless stated).

    Parameters
    ----------
    baseline_samples : int
        Readings per taxel averaged into its baseline after start or re-zero (XELA: 50–100).
    z_on, z_off : float
        Contact starts when ``Z − baseline > z_on`` and ends when it drops below ``z_off``
        (``0 ≤ z_off ≤ z_on``).
    xy_on, xy_off : float or None
        If set, a shear ``‖(ΔX, ΔY)‖ > xy_on`` also starts contact, and contact ends only once
        the shear is below ``xy_off`` too. ``None`` ignores XY.
    drift_alpha : float
        EMA weight per reading for re-baselining out of contact, in [0, 1); 0 freezes the
        baseline. 0.002 at ~100 Hz per taxel is a ~5 s time constant.
    raw_min, raw_max : int
        Valid raw range; readings outside it reject the frame (``out_of_range``).
    """

    baseline_samples: int = 50
    z_on: float = 60.0
    z_off: float = 40.0
    xy_on: float | None = None
    xy_off: float | None = None
    drift_alpha: float = 0.002
    raw_min: int = 1
    raw_max: int = 0xFFFE

    def __post_init__(self) -> None:
        if int(self.baseline_samples) != self.baseline_samples or self.baseline_samples < 1:
            raise ValueError(
                f"baseline_samples must be an integer ≥ 1, got {self.baseline_samples}"
            )
        if not 0.0 <= self.z_off <= self.z_on:
            raise ValueError(f"need 0 ≤ z_off ≤ z_on, got z_off={self.z_off}, z_on={self.z_on}")
        if (self.xy_on is None) != (self.xy_off is None):
            raise ValueError("set both xy_on and xy_off, or neither")
        if self.xy_on is not None and not 0.0 <= self.xy_off <= self.xy_on:
            raise ValueError(f"need 0 ≤ xy_off ≤ xy_on, got {self.xy_off}, {self.xy_on}")
        if not 0.0 <= self.drift_alpha < 1.0:
            raise ValueError(f"drift_alpha must be in [0, 1), got {self.drift_alpha}")
        if not 0 <= self.raw_min <= self.raw_max <= 0xFFFF:
            raise ValueError(f"need 0 ≤ raw_min ≤ raw_max ≤ 65535, got {self.raw_min}, "
                             f"{self.raw_max}")


@dataclass(frozen=True, eq=False)
class TactileReadings:
    """A snapshot of every taxel of a hand, in sensor-file order.

    Parameters
    ----------
    sensor_ids, taxel_ids : (N,) int64
        Which taxel each row is.
    raw : (N, 3) uint16
        Last raw X, Y, Z counts (zeros for a taxel never heard from).
    delta : (N, 3) float32
        ``raw − baseline`` [counts]; zero while a taxel is not calibrated.
    contact : (N,) bool
        Contact state after hysteresis.
    calibrated : (N,) bool
        Whether the taxel has a baseline (its deltas and contact flag are meaningful).
    stamp : float
        Time of the newest reading in the snapshot [s] (bus or server clock); 0 if none.
    """

    sensor_ids: np.ndarray
    taxel_ids: np.ndarray
    raw: np.ndarray
    delta: np.ndarray
    contact: np.ndarray
    calibrated: np.ndarray
    stamp: float = 0.0

    def __post_init__(self) -> None:
        sid = np.asarray(self.sensor_ids, dtype=np.int64).reshape(-1)
        n = len(sid)
        fields = {
            "taxel_ids": (np.asarray(self.taxel_ids, dtype=np.int64), (n,)),
            "raw": (np.asarray(self.raw), (n, 3)),
            "delta": (np.asarray(self.delta, dtype=np.float32), (n, 3)),
            "contact": (np.asarray(self.contact, dtype=bool), (n,)),
            "calibrated": (np.asarray(self.calibrated, dtype=bool), (n,)),
        }
        for name, (arr, shape) in fields.items():
            if arr.shape != shape:
                raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
        raw = fields["raw"][0]
        if raw.size and (raw.min() < 0 or raw.max() > 0xFFFF):
            raise ValueError("raw counts must fit in uint16")
        # Own read-only copies: a snapshot must not change under the decoder or the caller.
        sid = sid.copy()
        sid.setflags(write=False)
        object.__setattr__(self, "sensor_ids", sid)
        for name, (arr, _) in fields.items():
            arr = arr.astype(np.uint16) if name == "raw" else arr.copy()
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "stamp", float(self.stamp))

    def __len__(self) -> int:
        return len(self.sensor_ids)


# ---------------------------------------------------------------------------- CAN frames
def start_messages(hand: HandSensors) -> list[can.Message]:
    """The start-streaming command of every board of ``hand``."""
    return [
        can.Message(arbitration_id=b.start_id, data=list(b.start_data), is_extended_id=False)
        for b in hand.boards
    ]


def encode_taxel_frame(can_id: int, x: int, y: int, z: int, timestamp: float = 0.0) -> can.Message:
    """One taxel reply frame (8 bytes: 0, X, Y, Z big-endian, 0) — for simulators and tests."""
    values = [int(v) for v in (x, y, z)]
    if any(not 0 <= v <= 0xFFFF for v in values):
        raise ValueError(f"taxel values must be uint16, got {values}")
    if not 0 <= can_id <= 0x7FF:
        raise ValueError(f"can_id must be an 11-bit id, got {can_id}")
    data = bytes([0]) + b"".join(v.to_bytes(2, "big") for v in values) + bytes([0])
    return can.Message(arbitration_id=can_id, data=data, is_extended_id=False,
                       timestamp=timestamp)


def scan_frames(hand: HandSensors, raw: np.ndarray, timestamp: float = 0.0) -> list[can.Message]:
    """Reply frames for a whole scan: ``raw`` (N, 3) uint16 in sensor-file taxel order."""
    raw = np.asarray(raw)
    if raw.shape != (hand.num_taxels, 3):
        raise ValueError(f"raw must have shape ({hand.num_taxels}, 3), got {raw.shape}")
    ids = [r for b in hand.boards for r in b.reply_ids]
    return [encode_taxel_frame(i, *v, timestamp=timestamp) for i, v in zip(ids, raw, strict=True)]


class XelaDecoder:
    """Stateful decoder: CAN frames (or server readings) in, per-taxel readings and contacts out.

    Parameters
    ----------
    hand : HandSensors
        Sensor file: taxel table and CAN id map.
    config : ContactConfig, optional
        Baseline and contact parameters.

    Attributes
    ----------
    rejected : collections.Counter
        Rejected inputs by reason (keys from :data:`REJECT_REASONS`).
    accepted : int
        Readings accepted so far.
    commands : int
        Start commands seen on the bus (our own or another host's): ignored, not errors.

    Not thread-safe: the bridge node guards it with a lock.
    """

    def __init__(self, hand: HandSensors, config: ContactConfig | None = None) -> None:
        self.hand = hand
        self.config = ContactConfig() if config is None else config
        self.sensor_ids, self.taxel_ids = hand.taxel_table()
        n = len(self.sensor_ids)
        self._row = {(int(s), int(t)): i for i, (s, t) in
                     enumerate(zip(self.sensor_ids, self.taxel_ids, strict=True))}
        reply_ids = [r for b in hand.boards for r in b.reply_ids]
        self._id_row = {can_id: i for i, can_id in enumerate(reply_ids)}
        self._start_ids = {b.start_id for b in hand.boards}
        self.raw = np.zeros((n, 3), dtype=np.uint16)
        self.baseline = np.zeros((n, 3))
        self.contact = np.zeros(n, dtype=bool)
        self._calib_sum = np.zeros((n, 3))
        self._calib_count = np.zeros(n, dtype=np.int64)
        self._stamp = 0.0
        self.rejected: Counter[str] = Counter()
        self.accepted = 0
        self.commands = 0

    # ------------------------------------------------------------------ input
    def feed(self, msg: Any) -> bool:
        """Decode one CAN frame; ``True`` if it updated a taxel. Never raises on bad frames."""
        reason = self._check_frame(msg)
        if reason == "command":
            self.commands += 1
            return False
        if reason is not None:
            self.rejected[reason] += 1
            return False
        data = bytes(msg.data)
        x, y, z = (int.from_bytes(data[k:k + 2], "big") for k in (1, 3, 5))
        return self._update_row(self._id_row[msg.arbitration_id], x, y, z, msg.timestamp)

    def feed_many(self, messages: Iterable[Any]) -> int:
        """Feed frames in order; returns how many updated a taxel."""
        return sum(self.feed(m) for m in messages)

    def update(self, sensor_id: int, taxel_id: int, x: int, y: int, z: int,
               stamp: float = 0.0) -> bool:
        """Feed one reading that did not come as a CAN frame (e.g. from a XELA server bag)."""
        row = self._row.get((int(sensor_id), int(taxel_id)))
        if row is None:
            self.rejected["unknown_id"] += 1
            return False
        return self._update_row(row, int(x), int(y), int(z), float(stamp))

    def _check_frame(self, msg: Any) -> str | None:
        """Reason to refuse ``msg``, ``"command"`` for a start command, ``None`` if usable."""
        if not isinstance(msg, can.Message):
            return "not_a_frame"
        if msg.is_error_frame:
            return "error_frame"
        if msg.is_remote_frame:
            return "remote_frame"
        if msg.is_extended_id:
            return "extended_id"
        if msg.is_fd:
            return "fd_frame"
        if msg.arbitration_id in self._start_ids:
            return "command"
        if msg.arbitration_id not in self._id_row:
            return "unknown_id"
        if len(msg.data) not in _ACCEPTED_DLC:
            return "wrong_dlc"
        return None

    def _update_row(self, row: int, x: int, y: int, z: int, stamp: float) -> bool:
        cfg = self.config
        if any(not cfg.raw_min <= v <= cfg.raw_max for v in (x, y, z)):
            self.rejected["out_of_range"] += 1
            return False
        value = np.array([x, y, z], dtype=np.float64)
        self.raw[row] = (x, y, z)
        self._stamp = max(self._stamp, float(stamp))
        self.accepted += 1
        if self._calib_count[row] < cfg.baseline_samples:
            self._calib_sum[row] += value
            self._calib_count[row] += 1
            if self._calib_count[row] == cfg.baseline_samples:
                self.baseline[row] = self._calib_sum[row] / cfg.baseline_samples
            return True
        d = value - self.baseline[row]
        shear = float(np.hypot(d[0], d[1]))
        if self.contact[row]:
            released = d[2] < cfg.z_off and (cfg.xy_off is None or shear < cfg.xy_off)
            self.contact[row] = not released
        else:
            self.contact[row] = d[2] > cfg.z_on or (cfg.xy_on is not None and shear > cfg.xy_on)
        if not self.contact[row]:
            self.baseline[row] += cfg.drift_alpha * d
        return True

    # ---------------------------------------------------------------- control
    def rezero(self, sensor_id: int | None = None) -> None:
        """Start a new baseline (the next ``baseline_samples`` readings) for one or all sensors.

        Until it completes the affected taxels read as uncalibrated (zero deltas, no contact):
        an unfinished baseline is worse than none for the contact test.
        """
        rows = np.ones(len(self.sensor_ids), dtype=bool)
        if sensor_id is not None:
            rows = self.sensor_ids == int(sensor_id)
            if not rows.any():
                raise ValueError(f"no sensor with id {sensor_id}")
        self._calib_sum[rows] = 0.0
        self._calib_count[rows] = 0
        self.contact[rows] = False

    # ----------------------------------------------------------------- output
    @property
    def calibrated(self) -> np.ndarray:
        """(N,) bool: taxels with a finished baseline."""
        return self._calib_count >= self.config.baseline_samples

    def readings(self) -> TactileReadings:
        """A copy of the current state of every taxel."""
        cal = self.calibrated
        delta = np.where(cal[:, None], self.raw.astype(np.float64) - self.baseline, 0.0)
        return TactileReadings(
            sensor_ids=self.sensor_ids.copy(),
            taxel_ids=self.taxel_ids.copy(),
            raw=self.raw.copy(),
            delta=delta.astype(np.float32),
            contact=self.contact & cal,
            calibrated=cal,
            stamp=self._stamp,
        )


def replay_log(path: str | Path, decoder: XelaDecoder) -> int:
    """Feed every frame of a CAN log (candump ``.log``, ``.asc``, ``.blf``, …) to ``decoder``.

    Returns the number of frames that updated a taxel. Timing is ignored (offline use); the
    bridge node replays with ``can.MessageSync`` instead.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"CAN log not found: {path}")
    with can.LogReader(str(path)) as reader:
        return decoder.feed_many(reader)
