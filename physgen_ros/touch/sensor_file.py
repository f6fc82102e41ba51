"""The hand's sensor file: which fingertip link carries which tactile sensor, where its taxels sit.

A sensor file (``urdf/<hand>_sensors.yaml``) is the one place that ties tactile data to the
robot description. It holds, per fingertip sensor, the link it is mounted on, its taxel ids and
the taxel positions and outward unit normals **in that link's frame** [m]; and, per sensor, how
its board talks on the CAN bus (the XELA ID map, which differs between uSkin models).

Layout of the YAML (unknown keys are rejected at every level)::

    hand: icub_left_hand_mk3
    root_link: l_hand_palm_link          # frame_id of published tactile messages
    layout: {...}                        # free-form record of how the file was generated
    sensors:
      - sensor_id: 1                     # the board number (CAN start ID = 0x200 | board)
        link: l_hand_thumb_fingertip_link
        taxel_ids: [0, 1, ...]
        positions: [[x, y, z], ...]      # link frame [m]
        normals: [[nx, ny, nz], ...]     # link frame, unit, pointing out of the finger
    can:
      bitrate: 1000000
      boards:
        - sensor_id: 1
          start_id: 513                  # 0x201
          start_data: [7, 0]
          reply_base_id: 1808            # 0x710: taxel i answers on 0x710 + i ...
          # reply_ids: [...]             # ... or an explicit CAN id per taxel, in taxel order

The generator lives in :mod:`physgen_ros.touch.sensor_layout`; this module only loads, validates
and writes.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from physgen_ros.resources import urdf_dir

DEFAULT_SENSOR_FILE = "icub_left_hand_mk3_sensors.yaml"
CAN_MAX_STD_ID = 0x7FF  # classic CAN, 11-bit identifiers
_TOP_KEYS = {"hand", "root_link", "layout", "sensors", "can"}
_SENSOR_KEYS = {"sensor_id", "link", "taxel_ids", "positions", "normals"}
_CAN_KEYS = {"bitrate", "boards"}
_BOARD_KEYS = {"sensor_id", "start_id", "start_data", "reply_base_id", "reply_ids"}


def _check_keys(data: Any, allowed: set[str], required: set[str], where: str) -> dict:
    """``data`` as a dict whose keys are within ``allowed`` and include ``required``."""
    if not isinstance(data, dict):
        raise ValueError(f"{where} must be a mapping, got {type(data).__name__}")
    unknown = set(data) - allowed
    if unknown:
        raise ValueError(f"{where}: unknown keys {sorted(unknown)}")
    missing = required - set(data)
    if missing:
        raise ValueError(f"{where}: missing keys {sorted(missing)}")
    return data


def _frozen(arr: np.ndarray) -> np.ndarray:
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class FingertipSensor:
    """One tactile sensor on one link.

    Parameters
    ----------
    sensor_id : int
        Board number, unique in the hand (1…15: the CAN start ID is ``0x200 | board``).
    link : str
        URDF link the sensor is mounted on.
    taxel_ids : (T,) int array
        Taxel numbers as the board reports them, unique, ≥ 0.
    positions : (T, 3) float64 array
        Taxel centres on the link surface, in the link frame [m].
    normals : (T, 3) float64 array
        Outward unit normals of the surface at the taxels, in the link frame.
    """

    sensor_id: int
    link: str
    taxel_ids: np.ndarray
    positions: np.ndarray
    normals: np.ndarray

    def __post_init__(self) -> None:
        if int(self.sensor_id) != self.sensor_id or not 0 <= self.sensor_id <= 0xF:
            raise ValueError(f"sensor_id must be an integer in 0…15, got {self.sensor_id!r}")
        if not isinstance(self.link, str) or not self.link:
            raise ValueError(f"sensor {self.sensor_id}: link must be a non-empty string")
        ids = np.asarray(self.taxel_ids)
        if ids.ndim != 1 or len(ids) == 0 or not np.issubdtype(ids.dtype, np.integer):
            raise ValueError(f"sensor {self.sensor_id}: taxel_ids must be a non-empty int list")
        if (ids < 0).any() or len(np.unique(ids)) != len(ids):
            raise ValueError(f"sensor {self.sensor_id}: taxel_ids must be unique and ≥ 0")
        pos = np.asarray(self.positions, dtype=np.float64)
        nrm = np.asarray(self.normals, dtype=np.float64)
        for name, arr in (("positions", pos), ("normals", nrm)):
            if arr.shape != (len(ids), 3):
                raise ValueError(
                    f"sensor {self.sensor_id}: {name} must have shape ({len(ids)}, 3), "
                    f"got {arr.shape}"
                )
            if not np.isfinite(arr).all():
                raise ValueError(f"sensor {self.sensor_id}: {name} has NaN or infinite values")
        if np.abs(pos).max() > 1.0:
            raise ValueError(f"sensor {self.sensor_id}: positions must be in metres (|p| ≤ 1 m)")
        if not np.allclose(np.linalg.norm(nrm, axis=1), 1.0, atol=1e-3):
            raise ValueError(f"sensor {self.sensor_id}: normals must be unit vectors")
        object.__setattr__(self, "sensor_id", int(self.sensor_id))
        object.__setattr__(self, "taxel_ids", _frozen(ids.astype(np.int64)))
        object.__setattr__(self, "positions", _frozen(pos))
        object.__setattr__(self, "normals", _frozen(nrm))

    @property
    def num_taxels(self) -> int:
        return len(self.taxel_ids)


@dataclass(frozen=True)
class CanBoard:
    """How one XELA board appears on the bus.

    Parameters
    ----------
    sensor_id : int
        The sensor this board reads.
    start_id : int
        CAN id of the start-streaming command (public drivers: ``0x200 | board``).
    start_data : tuple of int
        Payload of the start command (public drivers: ``(7, 0)``).
    reply_ids : tuple of int
        CAN id of each taxel's reply, in the order of the sensor's ``taxel_ids``.
    """

    sensor_id: int
    start_id: int
    start_data: tuple[int, ...]
    reply_ids: tuple[int, ...]

    def __post_init__(self) -> None:
        named = [("start_id", self.start_id), *(("reply id", r) for r in self.reply_ids)]
        for name, value in named:
            if int(value) != value or not 0 <= value <= CAN_MAX_STD_ID:
                raise ValueError(f"board {self.sensor_id}: {name} {value!r} is not an 11-bit id")
        if len(self.start_data) > 8 or any(not 0 <= int(b) <= 255 for b in self.start_data):
            raise ValueError(f"board {self.sensor_id}: start_data must be ≤ 8 bytes (0…255)")
        if len(set(self.reply_ids)) != len(self.reply_ids):
            raise ValueError(f"board {self.sensor_id}: reply_ids are not unique")
        if self.start_id in self.reply_ids:
            raise ValueError(f"board {self.sensor_id}: start_id collides with a reply id")


@dataclass(frozen=True)
class HandSensors:
    """Everything in a sensor file: the sensors and their CAN map, cross-validated.

    Parameters
    ----------
    hand : str
        Name of the hand description.
    root_link : str
        Root link of the hand; the ``frame_id`` of tactile messages (see ``msg_adapters.tactile``).
    sensors : tuple of FingertipSensor
        Sorted by ``sensor_id``; ids unique.
    bitrate : int
        CAN bit rate [bit/s].
    boards : tuple of CanBoard
        One per sensor, same order as ``sensors``; no CAN id used twice on the bus.
    layout : dict
        Free-form record of how the layout was generated (for humans; not used).
    """

    hand: str
    root_link: str
    sensors: tuple[FingertipSensor, ...]
    bitrate: int
    boards: tuple[CanBoard, ...]
    layout: dict | None = None

    def __post_init__(self) -> None:
        if not self.sensors:
            raise ValueError("a sensor file needs at least one sensor")
        ids = [s.sensor_id for s in self.sensors]
        if len(set(ids)) != len(ids):
            raise ValueError(f"duplicate sensor ids: {ids}")
        if len({s.link for s in self.sensors}) != len(ids):
            raise ValueError("two sensors on the same link: give each link one sensor")
        if int(self.bitrate) != self.bitrate or self.bitrate <= 0:
            raise ValueError(f"bitrate must be a positive integer, got {self.bitrate!r}")
        by_id = {b.sensor_id: b for b in self.boards}
        if sorted(by_id) != sorted(ids) or len(by_id) != len(self.boards):
            raise ValueError(
                f"the CAN map must have exactly one board per sensor: sensors {sorted(ids)}, "
                f"boards {[b.sensor_id for b in self.boards]}"
            )
        used: dict[int, str] = {}
        for sensor in self.sensors:
            board = by_id[sensor.sensor_id]
            if len(board.reply_ids) != sensor.num_taxels:
                raise ValueError(
                    f"board {sensor.sensor_id}: {len(board.reply_ids)} reply ids for "
                    f"{sensor.num_taxels} taxels"
                )
            claims = [(board.start_id, "start"), *((r, "reply") for r in board.reply_ids)]
            for can_id, what in claims:
                if can_id in used:
                    raise ValueError(
                        f"CAN id 0x{can_id:03X} used twice ({used[can_id]} and board "
                        f"{sensor.sensor_id} {what})"
                    )
                used[can_id] = f"board {sensor.sensor_id} {what}"
        order = sorted(range(len(ids)), key=lambda i: ids[i])
        object.__setattr__(self, "sensors", tuple(self.sensors[i] for i in order))
        object.__setattr__(self, "boards", tuple(by_id[ids[i]] for i in order))

    def sensor(self, sensor_id: int) -> FingertipSensor:
        """The sensor with this id; ``KeyError`` if none."""
        for s in self.sensors:
            if s.sensor_id == sensor_id:
                return s
        raise KeyError(f"no sensor with id {sensor_id}")

    @property
    def num_taxels(self) -> int:
        return sum(s.num_taxels for s in self.sensors)

    def taxel_table(self) -> tuple[np.ndarray, np.ndarray]:
        """All taxels in file order: ``(sensor_ids (N,), taxel_ids (N,))`` int64."""
        sid = np.concatenate([np.full(s.num_taxels, s.sensor_id) for s in self.sensors])
        tid = np.concatenate([s.taxel_ids for s in self.sensors])
        return sid.astype(np.int64), tid.astype(np.int64)

    def geometry(self, sensor_ids: Any, taxel_ids: Any) -> tuple[np.ndarray, np.ndarray]:
        """Link-frame positions [m] and normals ``(N, 3)`` of the given taxels.

        Raises ``ValueError`` for a (sensor, taxel) pair the file does not list.
        """
        sid = np.asarray(sensor_ids, dtype=np.int64).reshape(-1)
        tid = np.asarray(taxel_ids, dtype=np.int64).reshape(-1)
        if sid.shape != tid.shape:
            raise ValueError("sensor_ids and taxel_ids must have the same length")
        pos, nrm = np.empty((len(sid), 3)), np.empty((len(sid), 3))
        index = {
            (s.sensor_id, int(t)): (s, k) for s in self.sensors for k, t in enumerate(s.taxel_ids)
        }
        for i, key in enumerate(zip(sid.tolist(), tid.tolist(), strict=True)):
            if key not in index:
                raise ValueError(f"unknown taxel {key[1]} of sensor {key[0]}")
            s, k = index[key]
            pos[i], nrm[i] = s.positions[k], s.normals[k]
        return pos, nrm


def _board_from_dict(data: Any, sensors: dict[int, FingertipSensor], where: str) -> CanBoard:
    d = _check_keys(data, _BOARD_KEYS, {"sensor_id", "start_id"}, where)
    sid = d["sensor_id"]
    if sid not in sensors:
        raise ValueError(f"{where}: sensor_id {sid!r} is not a sensor of this file")
    if ("reply_base_id" in d) == ("reply_ids" in d):
        raise ValueError(f"{where}: give exactly one of reply_base_id and reply_ids")
    if "reply_ids" in d:
        replies = tuple(int(r) for r in d["reply_ids"])
    else:
        base = int(d["reply_base_id"])
        replies = tuple(base + int(t) for t in sensors[sid].taxel_ids)
    return CanBoard(
        sensor_id=sid,
        start_id=d["start_id"],
        start_data=tuple(int(b) for b in d.get("start_data", (7, 0))),
        reply_ids=replies,
    )


def hand_sensors_from_dict(data: Any) -> HandSensors:
    """Build and validate :class:`HandSensors` from the parsed YAML (unknown keys rejected)."""
    d = _check_keys(data, _TOP_KEYS, {"hand", "root_link", "sensors", "can"}, "sensor file")
    if not isinstance(d["sensors"], list):
        raise ValueError("sensor file: sensors must be a list")
    sensors = []
    for i, item in enumerate(d["sensors"]):
        s = _check_keys(item, _SENSOR_KEYS, _SENSOR_KEYS, f"sensors[{i}]")
        sensors.append(
            FingertipSensor(
                sensor_id=s["sensor_id"],
                link=s["link"],
                taxel_ids=np.asarray(s["taxel_ids"]),
                positions=np.asarray(s["positions"], dtype=np.float64),
                normals=np.asarray(s["normals"], dtype=np.float64),
            )
        )
    by_id = {s.sensor_id: s for s in sensors}
    if len(by_id) != len(sensors):
        raise ValueError(f"duplicate sensor ids: {[s.sensor_id for s in sensors]}")
    can = _check_keys(d["can"], _CAN_KEYS, _CAN_KEYS, "can")
    if not isinstance(can["boards"], list):
        raise ValueError("can.boards must be a list")
    boards = [_board_from_dict(b, by_id, f"can.boards[{i}]") for i, b in enumerate(can["boards"])]
    layout = d.get("layout")
    if layout is not None and not isinstance(layout, dict):
        raise ValueError("sensor file: layout must be a mapping")
    return HandSensors(
        hand=str(d["hand"]),
        root_link=str(d["root_link"]),
        sensors=tuple(sensors),
        bitrate=can["bitrate"],
        boards=tuple(boards),
        layout=layout,
    )


def load_sensor_file(path: str | Path | None = None) -> HandSensors:
    """Load a sensor file; ``None`` loads the default iCub mk3 left-hand file from ``urdf/``."""
    path = urdf_dir() / DEFAULT_SENSOR_FILE if path is None else Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"sensor file not found: {path}")
    with path.open() as f:
        return hand_sensors_from_dict(yaml.safe_load(f))


def hand_sensors_to_dict(hand: HandSensors, decimals: int = 6) -> dict:
    """Plain-Python form of ``hand`` for YAML (positions rounded to ``decimals`` metres)."""

    def rows(arr: np.ndarray) -> list[list[float]]:
        return [[round(float(v), decimals) for v in row] for row in arr]

    out: dict[str, Any] = {"hand": hand.hand, "root_link": hand.root_link}
    if hand.layout is not None:
        out["layout"] = hand.layout
    out["sensors"] = [
        {
            "sensor_id": s.sensor_id,
            "link": s.link,
            "taxel_ids": s.taxel_ids.tolist(),
            "positions": rows(s.positions),
            # normals are re-normalised on write so rounding cannot break the unit check
            "normals": rows(s.normals / np.linalg.norm(s.normals, axis=1, keepdims=True)),
        }
        for s in hand.sensors
    ]
    out["can"] = {
        "bitrate": hand.bitrate,
        "boards": [
            {
                "sensor_id": b.sensor_id,
                "start_id": b.start_id,
                "start_data": list(b.start_data),
                "reply_ids": list(b.reply_ids),
            }
            for b in hand.boards
        ],
    }
    return out


def write_sensor_file(hand: HandSensors, path: str | Path, header: str = "") -> Path:
    """Write ``hand`` as YAML to ``path`` (with ``header`` as leading ``#`` comment lines)."""
    path = Path(path)
    text = yaml.safe_dump(hand_sensors_to_dict(hand), sort_keys=False, default_flow_style=None,
                          width=100)
    comment = "".join(f"# {line}\n".replace("# \n", "#\n") for line in header.splitlines())
    path.write_text(comment + text)
    return path
