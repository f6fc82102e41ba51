"""Approximate-time grouping and latest-before lookups, with the reasons for failure."""

import threading

import pytest

from physgen_ros.inference.sync import ApproximateTimeSync, LatestBefore, StaleInput

MS = 1_000_000


def test_groups_form_within_slop_only():
    sync = ApproximateTimeSync(["image", "mask", "info"], slop_ns=10 * MS)
    assert sync.add("image", 100 * MS, "i1") is None
    assert sync.add("mask", 105 * MS, "m1") is None
    group = sync.add("info", 95 * MS, "c1")
    assert group == {"info": "c1", "image": "i1", "mask": "m1"}
    # a mask 30 ms late does not join the image at 200 ms
    sync.add("image", 200 * MS, "i2")
    sync.add("info", 200 * MS, "c2")
    assert sync.add("mask", 230 * MS, "m2") is None
    assert sync.latest()[1]["image"] == "i1"
    # the closest buffered message is taken
    group = sync.add("mask", 201 * MS, "m3")
    assert group["mask"] == "m3" and sync.latest() == (201 * MS, group)
    assert sync.status()["mask"] == 201 * MS


def test_a_bogus_future_group_does_not_hide_the_real_ones():
    sync = ApproximateTimeSync(["image", "mask"], slop_ns=10 * MS)
    s = 1000 * MS
    for t in (10 * s, 10 * s + 66 * MS):  # 10 s, then one frame later
        sync.add("image", t, f"i{t}")
        sync.add("mask", t, f"m{t}")
    assert sync.latest()[0] == 10 * s + 66 * MS
    # slightly out of order (within the jump): the newer group stays
    sync.add("mask", 10 * s + 30 * MS, "late")
    assert sync.add("image", 10 * s + 31 * MS, "late-i") is not None
    assert sync.latest()[0] == 10 * s + 66 * MS
    # a group stamped an hour ahead is kept while it is the newest ...
    sync.add("image", 3600 * s, "future-i")
    sync.add("mask", 3600 * s, "future-m")
    assert sync.latest()[0] == 3600 * s
    # ... and replaced by the next real group instead of hiding it for an hour
    sync.add("image", 10 * s + 133 * MS, "i-real")
    sync.add("mask", 10 * s + 133 * MS, "m-real")
    assert sync.latest() == (10 * s + 133 * MS, {"mask": "m-real", "image": "i-real"})
    with pytest.raises(ValueError, match="jump"):
        ApproximateTimeSync(["a", "b"], slop_ns=2 * s, jump_ns=s)


def test_latest_before_and_staleness():
    js = LatestBefore("joint_states", max_age_ns=50 * MS)
    with pytest.raises(StaleInput, match="no joint_states received"):
        js.get(0)
    for t in (10, 30, 20):  # out of order
        js.add(t * MS, t)
    assert js.get(25 * MS) == (20 * MS, 20)
    assert js.get(30 * MS) == (30 * MS, 30)
    with pytest.raises(StaleInput, match=r"stale: 0\.070 s older"):
        js.get(100 * MS)
    with pytest.raises(StaleInput, match="at or before the image stamp"):
        js.get(5 * MS)


def test_capacity_and_threads():
    buf = LatestBefore("tactile", max_age_ns=10**12, capacity=100)
    threads = [
        threading.Thread(target=lambda k=k: [buf.add(k * 1000 + i, i) for i in range(200)])
        for k in range(4)
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert buf.get(10**9)[0] == 3199  # the newest kept


def test_bad_arguments():
    with pytest.raises(ValueError, match="distinct"):
        ApproximateTimeSync(["a", "a"], 1)
    with pytest.raises(ValueError, match="unknown stream"):
        ApproximateTimeSync(["a"], 1).add("b", 0, None)
