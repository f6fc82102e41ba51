"""Tactile readings ↔ ``sensor_msgs/PointCloud2`` (the ``tactile`` topic).

Message layout: one point per taxel, ``height = 1``, ``width = N`` (every taxel of the hand, in
sensor-file order), little-endian, ``is_dense = True``, ``point_step = 36``:

========== ======= ====== =====================================================
field      type    offset meaning
========== ======= ====== =====================================================
link_x/y/z FLOAT32 0/4/8  taxel position [m] in the frame of *its fingertip link*
sensor_id  UINT16  12     board number; names the link through the sensor file
taxel_id   UINT16  14     taxel number on that board
raw_x/y/z  UINT16  16–20  raw magnetometer counts
contact    UINT8   22     1 while in contact (after hysteresis)
calibrated UINT8   23     1 once the taxel has a baseline
dx/dy/dz   FLOAT32 24–32  ``raw − baseline`` [counts], 0 while uncalibrated
========== ======= ====== =====================================================

Frames: taxel positions are fixed in their fingertip link frames, and where those links are
depends on the joint angles, which the bridge does not know. So positions stay in link frames
(the consumer composes them with the same FK as its hand SDF), and ``header.frame_id`` is the
hand's **root link** (the sensor file's ``root_link``): it names the kinematic tree the links
belong to, not the frame of the coordinates. The position fields are deliberately *not* named
``x, y, z``, so tools that assume ``x, y, z`` in ``frame_id`` (RViz, point-cloud libraries)
fail loudly instead of drawing the taxels at the wrong place.

The functions accept rclpy and rosbags-deserialised messages alike (same field names; ``data``
may be ``bytes``, ``array.array`` or a numpy array).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from msg_adapters.factory import RclpyFactory, header
from msg_adapters.factory import stamp_ns as header_stamp_ns
from physgen_ros.touch.xela import TactileReadings

# PointField datatype constants (sensor_msgs/PointField), kept here so parsing needs no ROS.
_INT8, _UINT8, _INT16, _UINT16, _INT32, _UINT32, _FLOAT32, _FLOAT64 = range(1, 9)
_NUMPY_OF = {
    _INT8: "i1",
    _UINT8: "u1",
    _INT16: "i2",
    _UINT16: "u2",
    _INT32: "i4",
    _UINT32: "u4",
    _FLOAT32: "f4",
    _FLOAT64: "f8",
}
TACTILE_FIELDS = (
    ("link_x", _FLOAT32),
    ("link_y", _FLOAT32),
    ("link_z", _FLOAT32),
    ("sensor_id", _UINT16),
    ("taxel_id", _UINT16),
    ("raw_x", _UINT16),
    ("raw_y", _UINT16),
    ("raw_z", _UINT16),
    ("contact", _UINT8),
    ("calibrated", _UINT8),
    ("dx", _FLOAT32),
    ("dy", _FLOAT32),
    ("dz", _FLOAT32),
)
_DTYPE = np.dtype([(name, "<" + _NUMPY_OF[kind]) for name, kind in TACTILE_FIELDS])
POINT_STEP = _DTYPE.itemsize  # 36 bytes, packed


def readings_to_array(readings: TactileReadings, positions: Any) -> np.ndarray:
    """Pack readings and link-frame taxel positions ``(N, 3)`` [m] into the point records."""
    pos = np.asarray(positions, dtype=np.float64)
    if pos.shape != (len(readings), 3) or not np.isfinite(pos).all():
        raise ValueError(
            f"positions must be finite with shape ({len(readings)}, 3), got {pos.shape}"
        )
    if len(readings) and (
        readings.sensor_ids.max() > 0xFFFF
        or readings.taxel_ids.max() > 0xFFFF
        or readings.sensor_ids.min() < 0
        or readings.taxel_ids.min() < 0
    ):
        raise ValueError("sensor and taxel ids must fit in uint16")
    rec = np.zeros(len(readings), dtype=_DTYPE)
    for k, axis in enumerate("xyz"):
        rec[f"link_{axis}"] = pos[:, k]
        rec[f"raw_{axis}"] = readings.raw[:, k]
        rec[f"d{axis}"] = readings.delta[:, k]
    rec["sensor_id"] = readings.sensor_ids
    rec["taxel_id"] = readings.taxel_ids
    rec["contact"] = readings.contact
    rec["calibrated"] = readings.calibrated
    return rec


def readings_to_pointcloud2(
    readings: TactileReadings,
    positions: Any,
    frame_id: str,
    stamp_ns: int | None = None,
    factory: Any = None,
) -> Any:
    """Build a ``sensor_msgs/PointCloud2`` from readings.

    Parameters
    ----------
    readings : TactileReadings
    positions : (N, 3) array_like
        Taxel positions in their fingertip link frames [m] (``HandSensors.geometry``).
    frame_id : str
        The hand's root link (see the module docstring).
    stamp_ns : int, optional
        ``header.stamp`` [ns]; defaults to ``readings.stamp`` (seconds, rounded to ns).
    factory : RclpyFactory or RosbagsFactory, optional
        Which message classes to build (``msg_adapters.factory``); rclpy by default.
    """
    factory = RclpyFactory() if factory is None else factory
    rec = readings_to_array(readings, positions)
    stamp = round(readings.stamp * 1e9) if stamp_ns is None else int(stamp_ns)
    fields = [
        factory.make(
            "sensor_msgs/msg/PointField",
            name=name,
            offset=_DTYPE.fields[name][1],
            datatype=kind,
            count=1,
        )
        for name, kind in TACTILE_FIELDS
    ]
    return factory.make(
        "sensor_msgs/msg/PointCloud2",
        header=header(factory, stamp, frame_id),
        height=1,
        width=len(rec),
        fields=fields,
        is_bigendian=False,
        point_step=POINT_STEP,
        row_step=POINT_STEP * len(rec),
        data=np.frombuffer(rec.tobytes(), dtype=np.uint8),
        is_dense=True,
    )


def pointcloud2_to_array(msg: Any) -> np.ndarray:
    """The point records of a tactile ``PointCloud2`` as a numpy structured array ``(N,)``.

    Reads fields by name and offset (any extra fields, padding or byte order are fine);
    raises ``ValueError`` when a tactile field is missing or has another type.
    """
    fields = {f.name: f for f in msg.fields}
    missing = [name for name, _ in TACTILE_FIELDS if name not in fields]
    if missing:
        raise ValueError(f"not a tactile PointCloud2: missing fields {missing}")
    order = ">" if msg.is_bigendian else "<"
    names, formats, offsets = [], [], []
    for name, kind in TACTILE_FIELDS:
        f = fields[name]
        if f.datatype != kind or f.count != 1:
            raise ValueError(
                f"field {name!r} has datatype {f.datatype}×{f.count}, expected {kind}×1"
            )
        names.append(name)
        formats.append(order + _NUMPY_OF[kind])
        offsets.append(f.offset)
    end = max(o + np.dtype(fmt).itemsize for o, fmt in zip(offsets, formats, strict=True))
    if int(msg.point_step) < end:
        raise ValueError(
            f"point_step {msg.point_step} is smaller than its fields (they end at byte {end})"
        )
    dtype = np.dtype(
        {"names": names, "formats": formats, "offsets": offsets, "itemsize": msg.point_step}
    )
    n = int(msg.width) * int(msg.height)
    raw = msg.data  # bytes, array.array('B'), list of ints (rclpy) or a numpy array (rosbags)
    data = raw.tobytes() if isinstance(raw, np.ndarray) else bytes(raw)
    if msg.height > 1 and msg.row_step != msg.width * msg.point_step:
        raise ValueError("row padding in a tactile PointCloud2 is not supported")
    if len(data) < n * msg.point_step:
        raise ValueError(f"data holds {len(data)} bytes, need {n * msg.point_step} for {n} points")
    return np.frombuffer(data, dtype=dtype, count=n)


def pointcloud2_to_readings(msg: Any) -> tuple[TactileReadings, np.ndarray]:
    """Inverse of :func:`readings_to_pointcloud2`.

    Returns
    -------
    readings : TactileReadings
        ``stamp`` is ``header.stamp`` in seconds.
    positions : (N, 3) float64 ndarray
        Taxel positions in their fingertip link frames [m].
    """
    rec = pointcloud2_to_array(msg)

    def stack(prefix: str) -> np.ndarray:
        return np.stack([rec[f"{prefix}{a}"] for a in "xyz"], axis=1)

    with np.errstate(invalid="ignore"):  # signalling NaNs warn when cast; rejected below
        positions = stack("link_").astype(np.float64)
        delta = stack("d").astype(np.float32)
    if not (np.isfinite(positions).all() and np.isfinite(delta).all()):
        raise ValueError("tactile PointCloud2 has NaN or infinite taxel positions or deltas")
    readings = TactileReadings(
        sensor_ids=rec["sensor_id"].astype(np.int64),
        taxel_ids=rec["taxel_id"].astype(np.int64),
        raw=stack("raw_").astype(np.uint16),
        delta=delta,
        contact=rec["contact"] != 0,
        calibrated=rec["calibrated"] != 0,
        stamp=header_stamp_ns(msg.header) * 1e-9,
    )
    return readings, positions
