"""Cut and damaged bags replay what they hold; bags from another writer replay the same.

A recorder killed by a power loss leaves the first bytes of a valid file: here the bundled
sample bag cut at a fraction of its bytes. What should survive is computed independently of
the recovery reader, from the intact original through ``mcap``'s indexed reader: the summary's
chunk indexes and message indexes give every Message record's offset, so its end, and a
message survives a cut when its record ends before it.

Replays use a tiny untrained Stage A checkpoint with 2 sampler steps, and the bag folders are
copied without ``object.ply`` (the ground-truth mesh: its metrics cost more than the rest of
a frame); ``ground_truth.json`` stays for ``--camera-T-root ground-truth``.
"""

import json
import shutil
import sqlite3
from contextlib import closing
from pathlib import Path

import pytest
import torch
from mcap.reader import make_reader
from mcap.records import Chunk, MessageIndex
from mcap.stream_reader import StreamReader
from mcap_ros2.decoder import DecoderFactory
from mcap_ros2.writer import Writer as McapRos2Writer
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

import physgen_ros
from msg_adapters.bag_layout import GROUND_TRUTH_FILE
from physgen_ros.cli import main
from physgen_ros.inference.pipeline import Reconstructor
from physgen_ros.models.checkpoint import save_checkpoint
from physgen_ros.models.flow import FlowTransformer
from physgen_ros.models.flow_config import flow_tiny
from physgen_ros.models.vae import StructureVAE, vae_tiny
from physgen_ros.replay.bag_recovery import BagDamagedError
from physgen_ros.replay.bag_replay import replay_bag
from physgen_ros.replay.bag_source import BagSource, recover

SAMPLE = Path(physgen_ros.__file__).parent / "sample_bags" / "heldout_mug_97"
MCAP_FILE = "heldout_mug_97.mcap"


def _copy_bag(dst: Path, keep: int | None = None) -> Path:
    """The sample bag folder (without object.ply) at ``dst``, its MCAP cut to ``keep`` bytes."""
    dst.mkdir(parents=True)
    for name in ("metadata.yaml", GROUND_TRUTH_FILE):
        shutil.copy(SAMPLE / name, dst / name)
    data = (SAMPLE / MCAP_FILE).read_bytes()
    (dst / MCAP_FILE).write_bytes(data if keep is None else data[:keep])
    return dst


def _record_ends(path: Path) -> list[tuple[str, int, int]]:
    """``(topic, log time, end offset of its Message record)`` of every message of an intact
    MCAP file with uncompressed chunks, from its summary and message indexes alone."""
    out = []
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
        for ci in summary.chunk_indexes:
            assert ci.compression == "", "the offsets below need uncompressed chunks"
            f.seek(ci.chunk_start_offset)
            chunk = next(StreamReader(f, skip_magic=True, emit_chunks=True).records)
            assert isinstance(chunk, Chunk)
            data_at = ci.chunk_start_offset + 9 + 40 + len(chunk.compression)
            for channel_id, offset in ci.message_index_offsets.items():
                f.seek(offset)
                index = next(StreamReader(f, skip_magic=True).records)
                assert isinstance(index, MessageIndex) and index.channel_id == channel_id
                topic = summary.channels[channel_id].topic
                for log_time, at in index.records:
                    length = int.from_bytes(chunk.data[at + 1 : at + 9], "little")
                    out.append((topic, log_time, data_at + at + 9 + length))
    return out


def _original() -> dict[tuple[str, int], bytes]:
    with (SAMPLE / MCAP_FILE).open("rb") as f:
        return {(ch.topic, m.log_time): m.data for _, ch, m in make_reader(f).iter_messages()}


def _expected_counts(cut: int) -> dict[str, int]:
    ends = _record_ends(SAMPLE / MCAP_FILE)
    counts = dict.fromkeys(sorted({t for t, _, _ in ends}), 0)
    for topic, _, end in ends:
        counts[topic] += end <= cut
    return counts


def _assert_same_as_original(messages) -> None:
    original = _original()
    for topic, _, t, raw in messages:
        assert bytes(raw) == original[(topic, t)], (topic, t)


@pytest.fixture(scope="module")
def stage_a(tmp_path_factory):
    """A tiny untrained Stage A folder, 2 sampler steps."""
    torch.manual_seed(0)
    folder = tmp_path_factory.mktemp("stage_a")
    save_checkpoint(folder / "vae", StructureVAE(vae_tiny()))
    save_checkpoint(folder / "flow", FlowTransformer(flow_tiny()))
    meta = {"hand": "icub_left_hand_mk3", "sampler": {"steps": 2}}
    (folder / "stage_a.json").write_text(json.dumps(meta))
    return folder


@pytest.fixture(scope="module")
def original_frame(stage_a, tmp_path_factory):
    """The original bag's first reconstructed frame folder."""
    tmp = tmp_path_factory.mktemp("original")
    rec = Reconstructor.from_checkpoint(stage_a)
    summary = replay_bag(_copy_bag(tmp / "bag"), rec, tmp / "out", max_frames=1)
    assert summary["reconstructed"] == 1 and "recovered" not in summary
    return tmp / "out" / "frame_0000"


def _same_mesh(a: Path, b: Path) -> None:
    assert (a / "object.ply").read_bytes() == (b / "object.ply").read_bytes()


@pytest.mark.parametrize("fraction", [0.2, 0.6, 0.9, 0.95, 0.999])
def test_recovery_reads_every_complete_message_before_the_cut(tmp_path, fraction):
    size = (SAMPLE / MCAP_FILE).stat().st_size
    cut = int(size * fraction)
    bag = _copy_bag(tmp_path / "bag", cut)
    with pytest.raises(AnyReaderError, match="magic"):  # the premise: rosbags refuses it
        AnyReader([bag]).open()
    rec = recover(bag / MCAP_FILE)
    assert rec.counts() == _expected_counts(cut)
    assert rec.problems and "truncated" in rec.problems[0] and str(cut) in rec.problems[0]
    with BagSource(bag) as source:
        got = list(source.messages())
        assert source.recoveries is not None
    assert len(got) == sum(rec.counts().values()) > 0
    _assert_same_as_original(got)
    # per topic in recorded order: the original's first messages
    for topic, n in rec.counts().items():
        stamps = [t for tp, _, t, _ in got if tp == topic]
        want = sorted(t for tp, t in _original() if tp == topic)[:n]
        assert stamps == want


def test_a_bag_cut_at_60_percent_replays_its_surviving_frame(
    stage_a, original_frame, tmp_path, capsys
):
    cut = int((SAMPLE / MCAP_FILE).stat().st_size * 0.6)
    bag = _copy_bag(tmp_path / "bag", cut)
    out = tmp_path / "out"
    argv = ["replay", str(bag), "--out", str(out), "--checkpoint", str(stage_a)]
    assert main([*argv, "--max-frames", "1"]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in err[0]
    expected = _expected_counts(cut)
    assert f"ends at byte {cut}" in err[0] and "truncated" in err[0]
    assert ", ".join(f"{t} {n}" for t, n in expected.items()) in err[0]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["reconstructed"] == 1
    assert summary["recovered"]["files"][0]["counts"] == expected
    _same_mesh(out / "frame_0000", original_frame)  # the first frame survived whole


def test_a_bag_cut_at_95_percent_reconstructs_every_whole_group(stage_a, tmp_path, monkeypatch):
    cut = int((SAMPLE / MCAP_FILE).stat().st_size * 0.95)
    expected = _expected_counts(cut)
    assert expected["masks/object"] == 2 < expected["camera/image"]  # the third group is cut
    # what is counted here is frames; writing each one's files (a rendered preview) would
    # take most of the time, and the 60 % test checks them
    monkeypatch.setattr("physgen_ros.replay.bag_replay.write_outputs", lambda *args: {})
    lines = []
    rec = Reconstructor.from_checkpoint(stage_a)
    summary = replay_bag(_copy_bag(tmp_path / "bag", cut), rec, tmp_path / "out", log=lines.append)
    assert [f["stamp_ns"] for f in summary["frames"]] == sorted(
        {t for tp, t in _original() if tp == "masks/object"}
    )[:2]
    assert len(lines) == 1 and f"recovered {sum(expected.values())} messages" in lines[0]
    assert summary["reconstructed"] == 2 and summary["failed"] == 0
    assert summary["recovered"]["files"][0]["counts"] == expected


def test_a_cut_that_loses_the_last_needed_message_reconstructs_nothing_cleanly(
    stage_a, tmp_path, capsys
):
    # cut one byte before the first group's last message ends
    first_image = min(t for tp, t, _ in _record_ends(SAMPLE / MCAP_FILE) if tp == "camera/image")
    ends = [e for _, t, e in _record_ends(SAMPLE / MCAP_FILE) if t == first_image]
    bag = _copy_bag(tmp_path / "bag", max(ends) - 1)
    out = tmp_path / "out"
    assert main(["replay", str(bag), "--out", str(out), "--checkpoint", str(stage_a)]) == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 2 and "recovered" in lines[0]
    assert "no frame could be reconstructed" in lines[1]
    assert json.loads((out / "summary.json").read_text())["reconstructed"] == 0


@pytest.mark.parametrize("keep", [0, 5, 20])
def test_a_bag_cut_inside_its_header_is_a_one_line_error(stage_a, tmp_path, capsys, keep):
    bag = _copy_bag(tmp_path / "bag", keep)
    with pytest.raises(BagDamagedError, match="nothing to recover"):
        recover(bag / MCAP_FILE)
    for argv in (
        ["replay", str(bag), "--out", str(tmp_path / "out"), "--checkpoint", str(stage_a)],
        ["replay", str(bag / MCAP_FILE), "--live"],
    ):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
        assert "nothing to recover" in err


def test_a_damaged_chunk_is_read_up_to_the_damage_and_past_it(tmp_path):
    bag = _copy_bag(tmp_path / "bag")
    ends = sorted(_record_ends(SAMPLE / MCAP_FILE), key=lambda r: r[2])
    data = bytearray((bag / MCAP_FILE).read_bytes())
    # overwrite the 7th record's opcode and length (the summary stays intact: rosbags opens
    # the file and fails once it reads the chunk)
    data[ends[5][2] : ends[5][2] + 9] = b"\xff" * 9
    (bag / MCAP_FILE).write_bytes(bytes(data))
    with BagSource(bag) as source:
        assert source.recoveries is None  # rosbags opened it
        got = list(source.messages())
        assert source.recoveries is not None and "damaged" in source.report()
    # the six messages before the damage, then the second chunk's (the last masks/object)
    assert len(got) == 7
    assert [(t, s) for t, _, s, _ in got[:6]] == [(t, s) for t, s, _ in ends[:6]]
    assert (got[6][0], got[6][2]) == ends[-1][:2]
    _assert_same_as_original(got)
    # broken framing of the first chunk: the walk resumes at the chunk the summary indexes
    data[43] = 0xFF
    (bag / MCAP_FILE).write_bytes(bytes(data))
    rec = recover(bag / MCAP_FILE)
    assert [(m.topic, m.log_time_ns) for m in rec.messages] == [ends[-1][:2]]
    assert "resumed at the chunk" in rec.describe()


def _write_sqlite(src: Path, dst: Path) -> Path:
    ts = get_typestore(Stores.ROS2_JAZZY)
    with AnyReader([src]) as r, Writer(dst, version=9, storage_plugin=StoragePlugin.SQLITE3) as w:
        conns = {c.topic: w.add_connection(c.topic, c.msgtype, typestore=ts) for c in r.connections}
        for c, t, raw in r.messages():
            w.write(conns[c.topic], t, bytes(raw))
    return next(dst.glob("*.db3"))


def test_a_damaged_sqlite3_bag_replays_what_sqlite_reads(stage_a, tmp_path, capsys):
    db = _write_sqlite(SAMPLE, tmp_path / "db")
    data = db.read_bytes()
    page = int.from_bytes(data[16:18], "big")
    cases = {
        "cut": data[: int(len(data) * 0.6)],
        # a garbage page in the middle of the messages table
        "page": data[: len(data) // 2] + b"\xff" * page + data[len(data) // 2 + page :],
    }
    for name, damaged in cases.items():
        bag = tmp_path / name
        shutil.copytree(db.parent, bag)
        (bag / db.name).write_bytes(damaged)
        lines = []
        with BagSource(bag, log=lines.append) as source:
            got = list(source.messages())
        assert len(lines) == 1 and "db.db3" in lines[0], name
        assert 0 < len(got) < 18, name
        _assert_same_as_original(got)
    # nothing readable: one line, exit code 2
    (bag / db.name).write_bytes(data[:5])
    argv = ["replay", str(bag), "--out", str(tmp_path / "out"), "--checkpoint", str(stage_a)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    with closing(sqlite3.connect(tmp_path / "cut" / db.name)) as con:
        with pytest.raises(sqlite3.DatabaseError):  # the premise: sqlite refuses the cut file
            con.execute("SELECT * FROM topics").fetchall()


def write_with_mcap_ros2(src: Path, dst: Path) -> Path:
    """Re-write every message of MCAP file ``src`` with ``mcap_ros2``'s own writer (zstd
    chunks with CRCs, decoded and re-encoded from its dynamic message classes)."""
    with src.open("rb") as f, dst.open("wb") as out:
        writer = McapRos2Writer(out)
        schemas = {}
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            if schema.id not in schemas:
                schemas[schema.id] = writer.register_msgdef(schema.name, schema.data.decode())
            writer.write_message(
                channel.topic,
                schemas[schema.id],
                decoded,
                log_time=message.log_time,
                publish_time=message.publish_time,
                sequence=message.sequence,
            )
        writer.finish()
    return dst


def test_a_bag_written_by_mcap_ros2_reconstructs_the_same(stage_a, original_frame, tmp_path):
    # a folder with the file and the ground truth, no metadata.yaml (mcap_ros2 writes none)
    bag = tmp_path / "bag"
    bag.mkdir()
    shutil.copy(SAMPLE / GROUND_TRUTH_FILE, bag / GROUND_TRUTH_FILE)
    copy = write_with_mcap_ros2(SAMPLE / MCAP_FILE, bag / "copy.mcap")
    with copy.open("rb") as f:
        assert "mcap-ros2-support" in make_reader(f).get_header().library
    rec = Reconstructor.from_checkpoint(stage_a)
    summary = replay_bag(bag, rec, tmp_path / "out", max_frames=1)
    assert summary["reconstructed"] == 1 and "recovered" not in summary
    _same_mesh(tmp_path / "out" / "frame_0000", original_frame)
    # cut, its compressed chunks still give up what decompresses; every whole chunk survives
    with copy.open("rb") as f:
        first = make_reader(f).get_summary().chunk_indexes[0]
        in_first = 0
        for offset in first.message_index_offsets.values():
            f.seek(offset)
            in_first += len(next(StreamReader(f, skip_magic=True).records).records)
    copy.write_bytes(copy.read_bytes()[: first.chunk_start_offset + first.chunk_length + 20])
    with BagSource(bag) as source:
        got = list(source.messages())
    assert 0 < in_first <= len(got) < 18
    _assert_same_as_original(got)
