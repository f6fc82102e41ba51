"""What a cut or damaged rosbag2 sqlite3 file still holds: every row sqlite can read.

A cut database is shorter than its header's page count, which sqlite calls malformed even
though the pages before the cut are intact: it is read from a zero-padded temporary copy,
where only the zero pages fail. A damaged page stops a scan of the messages table; the ids
after it are probed one at a time and the scan resumes at the first that reads. The result
is a :class:`~physgen_ros.replay.bag_recovery.Recovery`, as for MCAP. Nothing here imports ROS.
"""

from __future__ import annotations

import os
import shutil
import sqlite3
import tempfile
from pathlib import Path

from physgen_ros.replay.bag_recovery import BagDamagedError, RawMessage, Recovery

SQLITE_MAGIC = b"SQLite format 3\x00"
_MAX_FAILED_PROBES = 4096  # consecutive unreadable row ids before giving up


def _rows(con: sqlite3.Connection, rec: Recovery) -> list[tuple[int, int, int, bytes]]:
    """Every messages row sqlite can read, in id order; where a scan stops at a damaged
    page, the ids after it are probed one at a time until one reads (rosbag2 numbers its
    rows 1, 2, …) and the scan resumes there."""
    scan = "SELECT id, topic_id, timestamp, data FROM messages WHERE id > ? ORDER BY id"
    one = "SELECT id, topic_id, timestamp, data FROM messages WHERE id = ?"
    rows: list[tuple[int, int, int, bytes]] = []
    last = 0
    while True:
        try:
            for row in con.execute(scan, (last,)):
                rows.append(row)
                last = row[0]
            return rows
        except sqlite3.DatabaseError as exc:
            error = exc
        for probe in range(last + 1, last + 1 + _MAX_FAILED_PROBES):
            try:
                row = con.execute(one, (probe,)).fetchone()
            except sqlite3.DatabaseError:
                continue
            if row is not None:
                break
        else:
            rec.problems.append(f"no row readable after id {last} ({error})")
            return rows
        if probe > last + 1:
            lost = f"row {last + 1}" if probe == last + 2 else f"rows {last + 1}-{probe - 1}"
            rec.problems.append(f"{lost} unreadable ({error})")
        rows.append(row)
        last = probe


def recover_sqlite(path: str | Path) -> Recovery:
    """Every readable message of a rosbag2 sqlite3 file that may be cut or damaged.

    Parameters
    ----------
    path : the ``.db3`` file (never written to: a cut one is padded in a temporary copy).

    Returns
    -------
    Recovery
        with ``intact_bytes`` the number of rows read and ``problems`` naming the cut and
        the row ids that could not be read.

    Raises
    ------
    BagDamagedError
        when the file has no sqlite header, or its topics table cannot be read.
    """
    path = Path(path)
    size = path.stat().st_size
    rec = Recovery(path, "sqlite3", size)
    with path.open("rb") as f:
        head = f.read(100)
    if len(head) < 100 or not head.startswith(SQLITE_MAGIC):
        raise BagDamagedError(
            f"{path}: {size} bytes without a complete sqlite3 header: nothing to recover"
        )
    page_size = int.from_bytes(head[16:18], "big")
    page_size = 65536 if page_size == 1 else page_size  # the format's encoding of 64 KiB
    expected = page_size * int.from_bytes(head[28:32], "big")
    with tempfile.TemporaryDirectory(prefix="physgen_bag_") as tmp:
        db = path
        if size < expected:
            # sqlite calls a file shorter than its header's page count malformed; zero pages
            # after the cut fail alone, so a padded copy reads every page before it
            rec.problems.append(f"truncated: {size} of {expected} bytes")
            db = Path(tmp) / path.name
            try:
                shutil.copyfile(path, db)
                os.truncate(db, expected)
            except OSError as exc:  # no room, or a damaged header's absurd page count
                raise BagDamagedError(
                    f"{path}: cannot pad a copy to the {expected} bytes its header names ({exc})"
                ) from exc
        # immutable: no locks and no journal replay, the bag file is never written to
        con = sqlite3.connect(f"{db.resolve().as_uri()}?mode=ro&immutable=1", uri=True)
        try:
            try:
                topics = {
                    i: (name, typ)
                    for i, name, typ in con.execute("SELECT id, name, type FROM topics")
                }
            except sqlite3.DatabaseError as exc:
                raise BagDamagedError(
                    f"{path}: its topics table cannot be read ({exc}): nothing to recover"
                ) from exc
            rec.topics = dict(topics.values())
            try:
                for typ, enc, text in con.execute(
                    "SELECT topic_type, encoding, encoded_message_definition "
                    "FROM message_definitions"
                ):
                    if text:
                        rec.msgdefs[typ] = (enc, text)
            except sqlite3.DatabaseError:
                pass  # older bags have no such table; types then come from the distro's
            rows = _rows(con, rec)
        finally:
            con.close()
    rec.intact_bytes = len(rows)
    for _, topic_id, t, data in rows:
        if topic_id not in topics or not isinstance(t, int) or not isinstance(data, bytes):
            rec.unattributed += 1
            continue
        name, typ = topics[topic_id]
        rec.messages.append(RawMessage(name, typ, int(t), bytes(data)))
    rec.messages.sort(key=lambda m: m.log_time_ns)
    return rec
