"""A recorded bag's messages for replay: read by rosbags, or recovered where rosbags fails.

:class:`BagSource` is what ``replay`` and ``replay_live`` read. It opens the bag with
``rosbags.highlevel.AnyReader`` (a rosbag2 folder, a bare ``.mcap``/``.db3`` file, a ROS 1
``.bag``); a folder whose ``metadata.yaml`` is missing or unreadable is opened through its
storage files. Where that fails, on opening (a cut MCAP has no footer) or part-way through
(a damaged sqlite page, a broken chunk), the bag's storage files are read by
:mod:`physgen_ros.replay.bag_recovery` instead, and ``log`` gets one line: what was recovered per
topic and where each file ends. A switch part-way continues after the messages already given,
so a consumer sees each message once, in time order.

Nothing here imports ROS.
"""

from __future__ import annotations

import re
import sqlite3
import struct
from collections import Counter
from collections.abc import Callable, Collection, Iterator
from pathlib import Path
from typing import Any

import apsw  # rosbags' sqlite3 driver: its errors are how a damaged page shows
from mcap.exceptions import McapError
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.rosbag2 import ReaderError
from rosbags.serde import SerdeError
from rosbags.typesys import (
    Stores,
    TypesysError,
    get_types_from_idl,
    get_types_from_msg,
    get_typestore,
)

try:  # rosbags' zstd: the standard library's from Python 3.14, its backport before
    from compression import zstd
except ImportError:
    from backports import zstd

from physgen_ros.replay.bag_recovery import (
    MCAP_MAGIC,
    BagDamagedError,
    RawMessage,
    Recovery,
    recover_mcap,
)
from physgen_ros.replay.bag_recovery_sqlite import SQLITE_MAGIC, recover_sqlite

# what reading a damaged file raises, depending on the layer that meets the damage (found by
# cutting and garbling bags at random offsets): rosbags, its sqlite driver, the decompressors
# (lz4's errors are RuntimeErrors), struct unpacking and int conversion of garbage lengths, a
# garbage length rosbags tries to allocate, the parser of a damaged message definition
READ_ERRORS = (
    AnyReaderError,
    ReaderError,
    OSError,
    ValueError,
    OverflowError,
    MemoryError,
    EOFError,
    RuntimeError,
    struct.error,
    apsw.Error,
    sqlite3.Error,
    McapError,
    TypesysError,
    zstd.ZstdError,
)
STORAGE_SUFFIXES = (".mcap", ".db3")
_IDL_SEPARATOR = "=" * 80 + "\n"


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def _natural(path: Path) -> list:
    # rosbag2 numbers split files name_0, name_1, …, name_10: sort the numbers as numbers
    return [int(p) if p.isdigit() else p for p in re.split(r"(\d+)", path.name)]


def storage_files(bag: str | Path) -> list[Path]:
    """The storage files of ``bag``: the path itself, or a folder's ``.mcap``/``.db3`` files.

    A folder's files are found by listing it, not from ``metadata.yaml``: a recorder that
    died may have left it missing, or listing fewer files than it wrote.
    """
    bag = Path(bag)
    if not bag.is_dir():
        return [bag]
    return sorted((p for p in bag.iterdir() if p.suffix in STORAGE_SUFFIXES), key=_natural)


def _typestore(msgdefs: dict[str, tuple[str, str]]) -> Any:
    """The Jazzy types, with the definitions a bag stores taking precedence (as AnyReader)."""
    typs = dict(get_typestore(Stores.ROS2_JAZZY).fielddefs)
    for msgtype, (fmt, text) in msgdefs.items():
        try:
            if fmt == "ros2msg":
                typs.update(get_types_from_msg(text, msgtype))
            elif text.startswith(f"{_IDL_SEPARATOR}IDL: "):
                for part in text.split(_IDL_SEPARATOR)[1:]:
                    typs.update(get_types_from_idl(part.split("\n", 1)[1]))
            else:
                typs.update(get_types_from_idl(text))
        except TypesysError:
            pass  # a damaged definition: the distro's one (if any) still decodes the message
    store = get_typestore(Stores.EMPTY)
    store.register(typs)
    return store


class BagSource:
    """A bag's messages as ``(topic, msgtype, log time [ns], CDR bytes)`` in time order.

    Parameters
    ----------
    bag : rosbag2 folder, or a storage file (``.mcap``, ``.db3``, ROS 1 ``.bag``).
    log : where the one-line recovery report goes, when the bag had to be recovered.

    Use as a context manager. Attributes once open: ``topics`` (topic → type of every
    connection), ``is2`` (rosbag2), ``recoveries`` (one :class:`Recovery` per storage file
    when the bag was recovered, else None).
    """

    def __init__(self, bag: str | Path, log: Callable[[str], None] | None = None) -> None:
        self.bag = Path(bag)
        self.log = log
        self.topics: dict[str, str] = {}
        self.is2 = True
        self.recoveries: list[Recovery] | None = None
        self.unrecoverable: list[str] = []  # files of a multi-file bag with nothing readable
        self.cause = ""
        self._reader: AnyReader | None = None
        self._recovered: list[RawMessage] = []
        self._store: Any = None

    def __enter__(self) -> BagSource:
        if not self.bag.exists():
            raise FileNotFoundError(f"bag not found: {self.bag}")
        attempts = [[self.bag]]
        if self.bag.is_dir() and storage_files(self.bag):
            attempts.append(storage_files(self.bag))  # no or a bad metadata.yaml
        for paths in attempts:
            try:
                reader = AnyReader(paths)
                reader.open()
            except READ_ERRORS as exc:
                cause = exc
                continue
            self._reader = reader
            self.topics = {c.topic: c.msgtype for c in reader.connections}
            self.is2 = reader.is2
            return self
        self._recover(cause)
        self.topics = {t: m for r in self.recoveries for t, m in r.topics.items()}
        return self

    def __exit__(self, *exc: object) -> None:
        if self._reader is not None:
            self._reader.close()
            self._reader = None

    def _recover(self, cause: BaseException) -> None:
        """Read every storage file with the recovery reader; ``cause``: why rosbags could not."""
        files = [f for f in storage_files(self.bag) if f.is_file() and _recoverable(f)]
        if not files:
            raise ValueError(
                f"cannot read {self.bag} ({_one_line(cause)}), and it has no MCAP or sqlite3 "
                "file to recover messages from"
            )
        recs: list[Recovery] = []
        for f in files:
            try:
                recs.append(recover(f))
            except BagDamagedError as exc:
                self.unrecoverable.append(_one_line(exc))
        if not recs:
            raise BagDamagedError("; ".join(self.unrecoverable))
        self.cause = _one_line(cause)
        self.recoveries = recs
        self._recovered = sorted((m for r in recs for m in r.messages), key=lambda m: m.log_time_ns)
        self._store = _typestore({k: v for r in recs for k, v in r.msgdefs.items()})
        if self.log is not None:
            self.log(self.report())

    def report(self) -> str:
        """One line on what the recovery read (empty when the bag read normally)."""
        if self.recoveries is None:
            return ""
        parts = [r.describe() for r in self.recoveries] + self.unrecoverable
        damaged = self.unrecoverable or any(r.problems for r in self.recoveries)
        what = "recovered a damaged bag" if damaged else "read with the recovery reader:"
        return f"{what} {self.bag} ({self.cause}): " + " | ".join(parts)

    def recovery_summary(self) -> dict | None:
        """The recovery as JSON-ready data (None when the bag read normally)."""
        if self.recoveries is None:
            return None
        return {
            "cause": self.cause,
            "files": [
                {
                    "path": str(r.path),
                    "storage": r.storage,
                    "size": r.size,
                    "intact_bytes": r.intact_bytes,
                    "problems": r.problems,
                    "counts": r.counts(),
                }
                for r in self.recoveries
            ],
            "unrecoverable": self.unrecoverable,
        }

    def messages(
        self, topics: Collection[str] | None = None
    ) -> Iterator[tuple[str, str, int, Any]]:
        """``(topic, msgtype, log time [ns], raw)`` of ``topics`` (default: all), time order."""
        want = set(self.topics if topics is None else topics)
        if self._reader is None or self.recoveries is not None:
            yield from self._from_recovery(want, Counter(), None)
            return
        conns = [c for c in self._reader.connections if c.topic in want]
        if not conns:
            return  # AnyReader reads every connection when given none
        seen: Counter = Counter()
        try:
            for conn, t, raw in self._reader.messages(connections=conns):
                seen[(conn.topic, t)] += 1
                yield conn.topic, conn.msgtype, t, raw
            return
        except READ_ERRORS as exc:
            self._recover(exc)
        yield from self._from_recovery(want, seen, max((t for _, t in seen), default=None))

    def _from_recovery(
        self, want: set[str], seen: Counter, since: int | None
    ) -> Iterator[tuple[str, str, int, bytes]]:
        """Recovered messages, less those in ``seen`` (already given) and before ``since``."""
        for m in self._recovered:
            key = (m.topic, m.log_time_ns)
            if m.topic not in want or (since is not None and m.log_time_ns < since):
                continue
            if seen[key]:
                seen[key] -= 1
                continue
            yield m.topic, m.msgtype, m.log_time_ns, m.data

    def deserialize(self, raw: Any, msgtype: str) -> Any:
        """A message as a rosbags dataclass; ``SerdeError`` (or rosbags' ``AnyReaderError``)
        when its bytes or type cannot be read."""
        try:
            if self._store is None:
                return self._reader.deserialize(raw, msgtype)
            return self._store.deserialize_cdr(raw, msgtype)
        except KeyError as exc:  # a type no definition names (a damaged channel's, say)
            raise SerdeError(f"unknown message type {msgtype!r}") from exc


def recover(path: str | Path) -> Recovery:
    """Recover one storage file with the reader its first bytes (or suffix) call for.

    Parameters
    ----------
    path : an MCAP or rosbag2 sqlite3 file, possibly cut or damaged.

    Returns
    -------
    Recovery
        its complete messages, per-topic counts and what stopped the read.

    Raises
    ------
    BagDamagedError
        when nothing can be recovered (cut inside its header, or not a bag file).
    """
    path = Path(path)
    with path.open("rb") as f:
        head = f.read(len(SQLITE_MAGIC))
    if head.startswith(SQLITE_MAGIC) or path.suffix == ".db3":
        return recover_sqlite(path)
    return recover_mcap(path)


def _recoverable(path: Path) -> bool:
    if path.suffix in STORAGE_SUFFIXES:
        return True
    with path.open("rb") as f:
        head = f.read(16)
    return head.startswith(MCAP_MAGIC) or head.startswith(SQLITE_MAGIC)
