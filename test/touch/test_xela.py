"""XELA CAN decoding, baselines, contact hysteresis, re-zero, log replay and server bags.

Run this file as a script to regenerate the committed fixture ``fixtures/xela_sample.log``.
"""

from pathlib import Path

import can
import numpy as np
import pytest

from physgen_ros.touch.sensor_file import load_sensor_file
from physgen_ros.touch.xela import (
    ContactConfig,
    XelaDecoder,
    encode_taxel_frame,
    replay_log,
    scan_frames,
    start_messages,
)
from physgen_ros.touch.xela_server import (
    SENSSTREAM,
    read_sensstream_bag,
    update_from_sensstream,
    xela_typestore,
)

FIXTURE = Path(__file__).parent.parent / "fixtures" / "xela_sample.log"
SAMPLE_SCANS, SAMPLE_PRESS_FROM, SAMPLE_BASELINE = 20, 15, 10
PRESSED = (16 + 5, 16 + 6)  # rows of sensor 2, taxels 5 and 6 (sensor-file order)


@pytest.fixture(scope="module")
def hand():
    return load_sensor_file()


def sample_scan(n_taxels: int, s: int) -> np.ndarray:
    """Raw (N, 3) of scan ``s`` of the fixture: a per-taxel rest value, ±1 count of wobble,
    and +300 counts of Z on two taxels of sensor 2 from scan ``SAMPLE_PRESS_FROM`` on."""
    i = np.arange(n_taxels)
    raw = np.stack([32512 + i, 32512 - i, 35000 + 25 * i], axis=1) + (s % 2)
    if s >= SAMPLE_PRESS_FROM:
        raw[list(PRESSED), 2] += 300
    return raw.astype(np.uint16)


def sample_frames(hand) -> list[can.Message]:
    """The fixture's frames: start commands, scans, and two malformed frames in the middle."""
    frames, t = [], 1000.0
    for msg in start_messages(hand):
        msg.timestamp = t
        frames.append(msg)
    for s in range(SAMPLE_SCANS):
        t += 0.01
        frames += scan_frames(hand, sample_scan(hand.num_taxels, s), timestamp=t)
        if s == 5:
            frames.append(can.Message(arbitration_id=0x123, data=[1, 2], timestamp=t,
                                      is_extended_id=False))
            frames.append(can.Message(arbitration_id=0x710, data=[0, 1, 2], timestamp=t,
                                      is_extended_id=False))
    return frames


def expected_sample_readings(hand):
    cfg = ContactConfig(baseline_samples=SAMPLE_BASELINE, drift_alpha=0.0)
    scans = [sample_scan(hand.num_taxels, s).astype(float) for s in range(SAMPLE_SCANS)]
    return cfg, np.mean(scans[:SAMPLE_BASELINE], axis=0), scans[-1]


# ----------------------------------------------------------------------------- decoding
def test_virtual_bus_frames_decode_to_sent_values(hand):
    rng = np.random.default_rng(0)
    raw = rng.integers(1, 0xFFFF, size=(hand.num_taxels, 3)).astype(np.uint16)
    decoder = XelaDecoder(hand, ContactConfig(baseline_samples=1))
    with can.Bus(interface="virtual", channel="test_xela_decode") as tx, \
            can.Bus(interface="virtual", channel="test_xela_decode") as rx:
        for msg in scan_frames(hand, raw):
            tx.send(msg)
        for _ in range(hand.num_taxels):
            assert decoder.feed(rx.recv(timeout=1.0))
    readings = decoder.readings()
    np.testing.assert_array_equal(readings.raw, raw)
    assert decoder.accepted == hand.num_taxels and not decoder.rejected
    sid, tid = hand.taxel_table()
    np.testing.assert_array_equal(readings.sensor_ids, sid)
    np.testing.assert_array_equal(readings.taxel_ids, tid)


def test_frame_layout_matches_public_drivers(hand):
    # taxel 3 of board 1 answers on 0x710 + 3; byte 0 unused, then X, Y, Z big-endian
    msg = encode_taxel_frame(0x713, 0x0102, 0x0304, 0x0506)
    assert bytes(msg.data)[:7] == bytes([0, 1, 2, 3, 4, 5, 6])
    assert hand.boards[0].reply_ids[3] == 0x713
    starts = start_messages(hand)
    assert [m.arbitration_id for m in starts] == [0x201, 0x202, 0x203, 0x204]
    assert all(bytes(m.data) == bytes([7, 0]) for m in starts)
    decoder = XelaDecoder(hand, ContactConfig(baseline_samples=1))
    assert decoder.feed(msg)
    np.testing.assert_array_equal(decoder.raw[3], [0x0102, 0x0304, 0x0506])


def test_committed_log_replays_to_the_same_readings(hand, tmp_path):
    cfg, baseline, last = expected_sample_readings(hand)
    from_log = XelaDecoder(hand, cfg)
    replay_log(FIXTURE, from_log)
    direct = XelaDecoder(hand, cfg)
    direct.feed_many(sample_frames(hand))
    for dec in (from_log, direct):
        r = dec.readings()
        np.testing.assert_array_equal(r.raw, last)
        np.testing.assert_allclose(r.delta, last - baseline, atol=1e-3)
        assert r.calibrated.all()
        assert np.flatnonzero(r.contact).tolist() == list(PRESSED)
        assert dict(dec.rejected) == {"unknown_id": 1, "wrong_dlc": 1}
        assert dec.commands == len(hand.boards)
    assert from_log.readings().stamp == pytest.approx(1000.0 + 0.01 * SAMPLE_SCANS)
    # the same frames through the other log formats python-can reads
    for suffix in (".asc", ".blf"):
        path = tmp_path / f"sample{suffix}"
        with can.Logger(str(path)) as log:
            for msg in sample_frames(hand):
                log(msg)
        dec = XelaDecoder(hand, cfg)
        replay_log(path, dec)
        np.testing.assert_array_equal(dec.readings().raw, last)


def test_malformed_frames_are_counted_not_raised(hand):
    decoder = XelaDecoder(hand, ContactConfig(baseline_samples=1))
    good = encode_taxel_frame(0x710, 32512, 32512, 36000)
    bad = [
        can.Message(arbitration_id=0x710, data=[0, 1, 2], is_extended_id=False),  # short
        can.Message(arbitration_id=0x7F0, data=bytes(8), is_extended_id=False),  # unmapped
        can.Message(arbitration_id=0x710, data=bytes(8), is_extended_id=False),  # zeros
        encode_taxel_frame(0x711, 0xFFFF, 32512, 36000),  # saturated
        can.Message(arbitration_id=0x710, is_remote_frame=True, is_extended_id=False),
        can.Message(arbitration_id=0x20000080, is_error_frame=True),
        can.Message(arbitration_id=0x710, data=bytes(8), is_extended_id=True),
        can.Message(arbitration_id=0x710, data=bytes(12), is_fd=True, is_extended_id=False),
        b"\x07\x10garbage",
        None,
    ]
    for msg in bad:
        assert decoder.feed(msg) is False
    assert dict(decoder.rejected) == {
        "wrong_dlc": 1, "unknown_id": 1, "out_of_range": 2, "remote_frame": 1,
        "error_frame": 1, "extended_id": 1, "fd_frame": 1, "not_a_frame": 2,
    }
    assert decoder.accepted == 0 and not decoder.readings().calibrated.any()
    assert decoder.feed(good)
    assert decoder.readings().raw[0].tolist() == [32512, 32512, 36000]


# -------------------------------------------------------------------- baselines, contact
def _feed_z(decoder, row, zs, xy=(32512, 32512)):
    """Feed a sequence of Z values to one taxel; returns the contact flag after each."""
    can_id = decoder.hand.boards[0].reply_ids[row]
    flags = []
    for z in zs:
        decoder.feed(encode_taxel_frame(can_id, xy[0], xy[1], int(z)))
        flags.append(bool(decoder.readings().contact[row]))
    return flags


def test_baseline_is_the_mean_of_the_first_samples(hand):
    decoder = XelaDecoder(hand, ContactConfig(baseline_samples=4, drift_alpha=0.0))
    _feed_z(decoder, 0, [36000, 36002, 36004, 36006])
    assert decoder.readings().calibrated[0] and not decoder.readings().calibrated[1]
    np.testing.assert_allclose(decoder.baseline[0], [32512, 32512, 36003])
    _feed_z(decoder, 0, [36010])
    assert decoder.readings().delta[0].tolist() == [0.0, 0.0, 7.0]


def test_contact_hysteresis(hand):
    decoder = XelaDecoder(hand, ContactConfig(baseline_samples=1, z_on=60, z_off=40,
                                              drift_alpha=0.0))
    base = 36000
    flags = _feed_z(decoder, 2, [base, base + 50, base + 70, base + 50, base + 41, base + 30,
                                 base + 50, base + 61])
    # calibrating, below on, on, held above off, held, off, below on stays off, on again
    assert flags == [False, False, True, True, True, False, False, True]


def test_xy_shear_can_switch_contact(hand):
    decoder = XelaDecoder(hand, ContactConfig(baseline_samples=1, xy_on=100, xy_off=50,
                                              drift_alpha=0.0))
    _feed_z(decoder, 0, [36000])
    assert _feed_z(decoder, 0, [36000], xy=(32512 + 80, 32512 + 80)) == [True]  # ‖(80, 80)‖
    assert _feed_z(decoder, 0, [36000], xy=(32512 + 40, 32512 + 40)) == [True]  # 56.6 > 50
    assert _feed_z(decoder, 0, [36000], xy=(32512 + 30, 32512 + 30)) == [False]


def test_slow_drift_is_absorbed_but_a_press_is_not(hand):
    cfg = ContactConfig(baseline_samples=1, z_on=60, z_off=40, drift_alpha=0.05)
    decoder = XelaDecoder(hand, cfg)
    drift = 36000 + np.arange(0, 400, 1.0)  # +400 counts, 1 count per reading
    assert not any(_feed_z(decoder, 0, drift))
    assert decoder.baseline[0, 2] > 36000 + 350
    assert _feed_z(decoder, 0, [drift[-1] + 200]) == [True]
    frozen = XelaDecoder(hand, ContactConfig(baseline_samples=1, drift_alpha=0.0))
    assert any(_feed_z(frozen, 0, drift))


def test_rezero_takes_a_new_baseline(hand):
    decoder = XelaDecoder(hand, ContactConfig(baseline_samples=2, drift_alpha=0.0))
    _feed_z(decoder, 0, [36000, 36000, 36500])
    assert decoder.readings().contact[0]
    decoder.rezero()
    r = decoder.readings()
    assert not r.calibrated.any() and not r.contact.any() and not r.delta.any()
    _feed_z(decoder, 0, [36500, 36502])
    assert decoder.readings().calibrated[0] and not decoder.readings().contact[0]
    np.testing.assert_allclose(decoder.baseline[0, 2], 36501)
    with pytest.raises(ValueError, match="no sensor"):
        decoder.rezero(sensor_id=9)


def test_contact_config_is_validated():
    for kwargs in ({"z_on": 10, "z_off": 20}, {"baseline_samples": 0}, {"xy_on": 5.0},
                   {"drift_alpha": 1.0}, {"raw_min": 10, "raw_max": 5}):
        with pytest.raises(ValueError):
            ContactConfig(**kwargs)


# ------------------------------------------------------------------- XELA server bags
def _sensstream(store, raw_by_pos, time_s):
    ns = "xela_server_ros2/msg/"
    sensors = [
        store.types[ns + "SensorFull"](
            message=1, time=time_s, model="uSPa44", sensor_pos=pos,
            taxels=[store.types[ns + "Taxel"](x=int(x), y=int(y), z=int(z)) for x, y, z in raw],
            forces=[store.types[ns + "Forces"](x=0.0, y=0.0, z=0.0) for _ in raw],
        )
        for pos, raw in raw_by_pos.items()
    ]
    return store.types[SENSSTREAM](sensors=sensors)


def test_sensstream_bag_gives_the_same_readings(hand, tmp_path):
    from rosbags.rosbag2 import StoragePlugin, Writer

    store = xela_typestore()
    rng = np.random.default_rng(1)
    raw = rng.integers(30000, 40000, size=(hand.num_taxels, 3))
    by_pos = {s.sensor_id: raw[16 * k:16 * (k + 1)] for k, s in enumerate(hand.sensors)}
    by_pos[9] = raw[:2]  # a sensor position the sensor file does not know
    bag = tmp_path / "xela_bag"
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = writer.add_connection("/xServTopic", SENSSTREAM, typestore=store)
        msg = _sensstream(store, by_pos, 12.5)
        writer.write(conn, 1, store.serialize_cdr(msg, SENSSTREAM))
    decoder = XelaDecoder(hand, ContactConfig(baseline_samples=1))
    for _, msg in read_sensstream_bag(bag):
        assert update_from_sensstream(decoder, msg) == hand.num_taxels
    r = decoder.readings()
    np.testing.assert_array_equal(r.raw, raw)
    assert r.stamp == 12.5 and dict(decoder.rejected) == {"unknown_id": 2}
    with pytest.raises(ValueError, match="no topic"):
        next(read_sensstream_bag(bag, topic="/other"))


def _write_fixture() -> None:
    hand = load_sensor_file()
    FIXTURE.parent.mkdir(exist_ok=True)
    with can.Logger(str(FIXTURE)) as log:
        for msg in sample_frames(hand):
            log(msg)
    print(FIXTURE)


if __name__ == "__main__":
    _write_fixture()
