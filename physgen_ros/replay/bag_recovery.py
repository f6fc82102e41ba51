"""What a cut or damaged rosbag2 storage file still holds: its complete messages, in order.

A recorder killed by a power loss leaves the first part of a valid file. For MCAP that is
the magic, the header and the chunks written so far, the last one cut; the summary and the
footer, which indexed readers (rosbags, ``mcap``'s seeking reader) start from, are missing.

:func:`recover_mcap` walks the records from the start, as a streaming reader does
(``mcap.stream_reader`` does not yield from a cut chunk), with ``mcap.records`` parsing each
one. Every complete Message record whose channel and schema were seen is kept, also from a
chunk cut short (an uncompressed one, or as much of a zstd/lz4 one as decompresses). A chunk
that fails its CRC is skipped, and where the record framing itself is broken the walk resumes
at the next chunk the summary indexes, when the summary is readable.

The result, :class:`Recovery`, is shared with ``bag_recovery_sqlite`` (the same for a rosbag2
sqlite3 file). Nothing here imports ROS; ``bag_source`` decides when to use this (when
rosbags fails).
"""

from __future__ import annotations

import os
import struct
import zlib
from collections import Counter
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import Channel, Message, Schema

MCAP_MAGIC = b"\x89MCAP0\r\n"
# what a damaged record can raise while it is parsed (garbage lengths, strings, varints)
_PARSE_ERRORS = (McapError, struct.error, ValueError, OverflowError, EOFError)
_OPCODES = {int(op) for op in Opcode}


class BagDamagedError(ValueError):
    """A bag file from which nothing can be recovered (cut inside its header, not a bag)."""


@dataclass(frozen=True)
class RawMessage:
    """One complete message: topic, ROS type name, log time [ns], CDR bytes."""

    topic: str
    msgtype: str
    log_time_ns: int
    data: bytes


@dataclass
class Recovery:
    """What was read from one storage file.

    Attributes
    ----------
    path, storage, size : the file, ``"mcap"`` or ``"sqlite3"``, its size [bytes].
    intact_bytes : MCAP: where the last complete record ends [byte offset]; sqlite3: the
        number of rows read.
    messages : the complete messages, in log-time order (file order among equal times).
    topics : topic → type of every topic the readable part names, with or without messages.
    msgdefs : type → ``(encoding, text)`` of the definitions stored (``"ros2msg"`` or
        ``"ros2idl"``).
    problems : what stopped or interrupted the read, in order (empty: read to its end).
    unattributed : complete messages dropped: of a channel never seen, not CDR, a bad row.
    """

    path: Path
    storage: str
    size: int
    intact_bytes: int = 0
    messages: list[RawMessage] = field(default_factory=list)
    topics: dict[str, str] = field(default_factory=dict)
    msgdefs: dict[str, tuple[str, str]] = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)
    unattributed: int = 0

    def counts(self) -> dict[str, int]:
        """Recovered messages per topic, every known topic listed (0 where none survived)."""
        got = Counter(m.topic for m in self.messages)
        return {t: got.get(t, 0) for t in sorted(set(self.topics) | set(got))}

    def describe(self) -> str:
        """One line: the file, what stopped the read, where, and the counts per topic."""
        counts = ", ".join(f"{t} {n}" for t, n in self.counts().items()) or "no topics"
        where = (
            f"intact up to byte {self.intact_bytes} of {self.size}"
            if self.storage == "mcap"
            else f"{self.intact_bytes} rows read, file of {self.size} bytes"
        )
        extra = f"; {self.unattributed} messages of unknown topics dropped" * bool(
            self.unattributed
        )
        # a badly damaged sqlite file can list many damaged ranges: the line stays short
        shown = self.problems[:3] + [f"{len(self.problems) - 3} more"] * (len(self.problems) > 3)
        problem = "; ".join(shown) or "read to its end"
        return (
            f"{self.path.name}: {problem}; recovered {len(self.messages)} messages "
            f"({where}{extra}): {counts}"
        )


def _record(cls: type, body: bytes) -> object:
    stream = ReadDataStream(BytesIO(body))
    return cls.read(stream, len(body)) if cls is Message else cls.read(stream)


class _McapWalk:
    """Schemas, channels and messages gathered while walking an MCAP file's records."""

    def __init__(self, rec: Recovery) -> None:
        self.rec = rec
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.found: list[tuple[int, int, bytes]] = []  # (channel id, log time, data)

    def add(self, opcode: int, body: bytes) -> None:
        """One complete Schema, Channel or Message record (others are not needed)."""
        if opcode == Opcode.SCHEMA:
            schema = _record(Schema, body)
            self.schemas[schema.id] = schema
        elif opcode == Opcode.CHANNEL:
            channel = _record(Channel, body)
            self.channels[channel.id] = channel
        elif opcode == Opcode.MESSAGE:
            msg = _record(Message, body)
            self.found.append((msg.channel_id, msg.log_time, bytes(msg.data)))

    def chunk(self, start: int, body: bytes, complete: bool) -> int:
        """The records of a Chunk record starting at byte ``start`` (``body`` is cut short
        when not ``complete``); returns where its last complete inner record ends in the file
        (the chunk's start where that is not known: compressed data)."""
        # fields: start/end time, uncompressed size, CRC, compression, data length, data
        if len(body) < 32:
            return start  # cut inside the chunk's fields: nothing of it is readable
        usize, crc, clen = struct.unpack_from("<QII", body, 16)
        if len(body) < 40 + clen:
            return start
        compression = body[32 : 32 + clen].decode()
        (dlen,) = struct.unpack_from("<Q", body, 32 + clen)
        data_at = start + 9 + 40 + clen
        data = _decompress(compression, body[40 + clen : 40 + clen + dlen], complete, usize)
        if complete and crc and zlib.crc32(data) != crc:
            self.rec.problems.append(f"the chunk at byte {start} fails its CRC: skipped")
            return start + 9 + len(body)
        off = 0
        while off + 9 <= len(data):
            opcode, length = struct.unpack_from("<BQ", data, off)
            if off + 9 + length > len(data):
                break  # the cut (or, in a complete chunk, damage) is inside this record
            try:
                self.add(opcode, data[off + 9 : off + 9 + length])
            except _PARSE_ERRORS:
                break
            off += 9 + length
        if complete and off < len(data):
            self.rec.problems.append(
                f"damaged: the chunk at byte {start} breaks off {len(data) - off} bytes "
                "before its end"
            )
        if complete:
            return start + 9 + len(body)
        return data_at + off if not compression else start

    def finish(self) -> None:
        """Attribute the messages to topics (channels may come after them, in the summary)."""
        for ch in self.channels.values():
            schema = self.schemas.get(ch.schema_id)
            if schema is not None and ch.message_encoding == "cdr":
                self.rec.topics[ch.topic] = schema.name
                try:
                    text = bytes(schema.data).decode()
                except UnicodeDecodeError:
                    text = ""  # damaged: the distro's definition of the type is used
                if text:
                    self.rec.msgdefs[schema.name] = (schema.encoding, text)
        for channel_id, t, data in self.found:
            ch = self.channels.get(channel_id)
            if ch is None or ch.topic not in self.rec.topics:
                self.rec.unattributed += 1
                continue
            self.rec.messages.append(RawMessage(ch.topic, self.rec.topics[ch.topic], t, data))
        self.rec.messages.sort(key=lambda m: m.log_time_ns)


def _decompress(compression: str, data: bytes, complete: bool, size: int) -> bytes:
    """Chunk data, decompressed; of a cut chunk, as much as decompresses (both libraries
    come with ``mcap``)."""
    if not compression:
        return data
    if compression == "zstd":
        import zstandard

        try:
            if complete:
                return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
            return zstandard.ZstdDecompressor().decompressobj().decompress(data)
        except zstandard.ZstdError as exc:
            raise McapError(f"zstd chunk does not decompress: {exc}") from exc
    if compression == "lz4":
        import lz4.frame

        try:
            return lz4.frame.LZ4FrameDecompressor().decompress(data)
        except RuntimeError as exc:  # lz4's errors
            raise McapError(f"lz4 chunk does not decompress: {exc}") from exc
    raise McapError(f"unsupported chunk compression {compression!r}")


def _summary(f: object, walk: _McapWalk) -> list[int]:
    """Chunk start offsets from the summary, when footer and summary are intact; its
    schemas and channels join the walk's."""
    f.seek(-len(MCAP_MAGIC), os.SEEK_END)
    if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
        return []  # cut: whatever the last bytes are, they are no footer
    try:
        f.seek(0)
        summary = SeekingReader(f).get_summary()
    except (*_PARSE_ERRORS, OSError):  # OSError: a file shorter than a footer
        return []
    if summary is None:
        return []
    walk.schemas.update(summary.schemas)
    walk.channels.update(summary.channels)
    return sorted(ci.chunk_start_offset for ci in summary.chunk_indexes)


def recover_mcap(path: str | Path) -> Recovery:
    """Every complete message of an MCAP file that may be cut or damaged.

    Parameters
    ----------
    path : the MCAP file.

    Returns
    -------
    Recovery
        with ``intact_bytes`` the end of the last complete record read, and ``problems``
        saying where the file ends (a cut: "truncated: no footer, the file ends at byte N
        inside a Chunk record …") or what was damaged and skipped.

    Raises
    ------
    BagDamagedError
        when the file does not start with the MCAP magic and a complete Header record
        (cut inside its header, or not MCAP): there is nothing to recover.
    """
    path = Path(path)
    size = path.stat().st_size
    rec = Recovery(path, "mcap", size)
    walk = _McapWalk(rec)
    with path.open("rb") as f:
        if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise BagDamagedError(
                f"{path}: {size} bytes without the MCAP magic at its start "
                "(cut inside its header, or not an MCAP file): nothing to recover"
            )
        chunk_starts = _summary(f, walk)
        pos = rec.intact_bytes = len(MCAP_MAGIC)
        while True:
            f.seek(pos)
            head = f.read(9)
            if len(head) < 9:
                cut = "at a record boundary" if not head else "inside a record's opcode/length"
                rec.problems.append(f"truncated: no footer, the file ends at byte {size} {cut}")
                break
            opcode, length = struct.unpack("<BQ", head)
            left = size - pos - 9
            if (
                opcode not in _OPCODES
                or (pos == 8) != (opcode == Opcode.HEADER)
                or (length > left and chunk_starts)  # a file with its footer was not cut
            ):
                # broken framing, not a cut: resume at the next indexed chunk, if any
                nxt = next((s for s in chunk_starts if s > pos), None)
                tail = f"; resumed at the chunk at byte {nxt}" if nxt else ""
                rec.problems.append(f"damaged: no valid record at byte {pos}{tail}")
                if nxt is None:
                    break
                pos = nxt
                continue
            body = f.read(min(length, left))
            complete = length <= left
            name = Opcode(opcode).name.title().replace("_", "")
            if opcode == Opcode.HEADER and not complete:
                break  # handled below: nothing readable
            try:
                if opcode == Opcode.CHUNK:
                    rec.intact_bytes = max(rec.intact_bytes, walk.chunk(pos, body, complete))
                elif complete:
                    walk.add(opcode, body)
                    rec.intact_bytes = pos + 9 + length
            except _PARSE_ERRORS as exc:
                rec.problems.append(f"a damaged {name} record at byte {pos} ({exc})")
                if complete:
                    pos += 9 + length
                    continue
            if not complete:
                rec.problems.append(
                    f"truncated: no footer, the file ends at byte {size} inside a {name} "
                    f"record that starts at byte {pos}"
                )
                break
            if opcode == Opcode.FOOTER:
                rec.intact_bytes = size  # only the closing magic follows
                break
            pos += 9 + length
    if rec.intact_bytes <= len(MCAP_MAGIC):
        raise BagDamagedError(
            f"{path}: no complete MCAP header record in its {size} bytes (cut inside its "
            "header, or damaged there): nothing to recover"
        )
    walk.finish()
    return rec
