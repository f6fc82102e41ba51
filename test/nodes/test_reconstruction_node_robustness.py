"""reconstruction_node under bad and random input, over real DDS (tiny untrained models).

Each bad input is refused by ``~/reconstruct`` with a message naming the reason, counted on
``/diagnostics``, and the next valid observation succeeds; a fuzz run of random but well-typed
messages on every input leaves the node running and answering.
"""

import time

import numpy as np
import pytest
from ros_harness import (
    TIMEOUT,
    Ros,
    random_camera_info,
    random_image,
    random_joint_state,
    random_pointcloud2,
    tiny_reconstructor,
    wait,
)
from sensor_msgs.msg import Image
from std_srvs.srv import Trigger

from msg_adapters.camera_info import camera_info_to_intrinsics
from msg_adapters.factory import RclpyFactory, header, stamp_ns
from msg_adapters.image import image_to_mask, image_to_rgb, mask_to_image
from msg_adapters.joint_state import joint_state_to_positions, positions_to_joint_state
from msg_adapters.tactile import pointcloud2_to_readings

FUZZ_SECONDS = 30.0  # the figure
FUZZ_SEED = 7
S = 1_000_000_000  # ns per s


@pytest.fixture(scope="module")
def sample(grasp_sample):
    hand, sensors, arrays, meta = grasp_sample
    return tiny_reconstructor(hand, sensors), hand, sensors, arrays, meta


@pytest.fixture(scope="class")
def ros(sample):
    """One node for the bad-input cases, closed before the other tests start their own (two
    nodes of one name would share the service)."""
    rec, _, _, _, meta = sample
    ros = Ros(rec, meta)
    ros.stamp = 10 * S  # each use takes the next second
    yield ros
    ros.close()


def _next_stamp(ros: Ros) -> int:
    ros.stamp += S
    return ros.stamp


def _assert_valid_request_succeeds(ros: Ros, sample) -> None:
    _, _, sensors, arrays, meta = sample
    t = _next_stamp(ros)
    ros.publish_until_synced(ros.sample(arrays, meta, sensors, t), t)
    ok = ros.trigger()
    assert ok.success, ok.message
    assert ros.thread.is_alive()
    diag = ros.diagnostic(lambda d: d["level"] == "0" and d["message"] == "last reconstruction ok")
    assert diag is not None, "diagnostics did not return to OK after a success"


def _wrong_encoding(msgs, t, fac, hand):
    # a depth-like 32FC1 image of the same size on camera/image
    grey = image_to_rgb(msgs["image"]).mean(axis=2).astype("<f4") / 255.0
    h, w = grey.shape
    image = Image(header=msgs["image"].header, height=h, width=w, encoding="32FC1", step=4 * w)
    image.data = grey.tobytes()
    msgs["image"] = image


def _mask_size_mismatch(msgs, t, fac, hand):
    mask = image_to_mask(msgs["object_mask"])[::2, ::2]
    msgs["object_mask"] = mask_to_image(fac, mask, t, msgs["object_mask"].header.frame_id)


def _nan_joints(msgs, t, fac, hand):
    positions = joint_state_to_positions(msgs["joint_states"])
    positions[hand.joint_names[0]] = float("nan")
    msgs["joint_states"] = positions_to_joint_state(fac, positions, t - 1_000_000)


def _unknown_joint_names(msgs, t, fac, hand):
    positions = joint_state_to_positions(msgs["joint_states"])
    renamed = {f"r_{name}": v for name, v in positions.items()}  # the other hand's names
    msgs["joint_states"] = positions_to_joint_state(fac, renamed, t - 1_000_000)


def _stale_tactile(msgs, t, fac, hand):
    msgs["tactile"].header = header(fac, t - S // 2, msgs["tactile"].header.frame_id)


# case → (how to spoil the sample's messages, failure kind, words the answer must contain)
BAD_INPUTS = {
    "wrong_encoding": (_wrong_encoding, "bad_input", ["colour image", "'32FC1'"]),
    "mask_size_mismatch": (_mask_size_mismatch, "bad_input", ["object mask is (80, 60)"]),
    "nan_joints": (_nan_joints, "bad_input", ["NaN", "joint"]),
    "unknown_joint_names": (_unknown_joint_names, "bad_input", ["lacks the hand's joints"]),
    "stale_tactile": (_stale_tactile, "stale_or_missing_input", ["tactile is stale", "0.500 s"]),
}


def test_no_camera_info_is_refused_by_name(sample):
    rec, _, sensors, arrays, meta = sample
    ros = Ros(rec, meta)
    try:
        t = 5 * S
        msgs = ros.sample(arrays, meta, sensors, t)
        del msgs["camera_info"]
        deadline = time.monotonic() + TIMEOUT
        while ros.node.builder.sync.status()["image"] != t and time.monotonic() < deadline:
            ros.publish(msgs)
            time.sleep(0.2)
        refused = ros.trigger()
        assert not refused.success
        assert "never received: camera_info" in refused.message
        diag = ros.diagnostic(lambda d: d.get("failures_stale_or_missing_input") == "1")
        assert diag is not None and diag["level"] == "1"
        assert "camera_info" in diag["last_error"] and "camera_info" in diag["message"]
        assert ros.thread.is_alive()
    finally:
        ros.close()


class TestBadInput:
    @pytest.mark.parametrize("case", list(BAD_INPUTS))
    def test_bad_input_is_refused_counted_and_the_next_valid_request_succeeds(
        self, ros, sample, case
    ):
        _, hand, sensors, arrays, meta = sample
        spoil, kind, words = BAD_INPUTS[case]
        before = ros.node.stats.failures.get(kind, 0)
        t = _next_stamp(ros)
        msgs = ros.sample(arrays, meta, sensors, t)
        spoil(msgs, t, RclpyFactory(), hand)
        ros.publish_until_synced(msgs, t)
        refused = ros.trigger()
        assert not refused.success
        for word in words:
            assert word in refused.message, refused.message
        diag = ros.diagnostic(lambda d: int(d.get(f"failures_{kind}", 0)) > before)
        assert diag is not None, f"no diagnostics counted the {kind} failure"
        assert diag["level"] == "1" and words[0] in diag["last_error"]
        assert ros.thread.is_alive()
        _assert_valid_request_succeeds(ros, sample)

    def test_extra_joint_names_beside_the_hands_are_fine(self, ros, sample):
        _, _, sensors, arrays, meta = sample
        t = _next_stamp(ros)
        msgs = ros.sample(arrays, meta, sensors, t)
        positions = {"torso_pitch": 0.1, **joint_state_to_positions(msgs["joint_states"])}
        msgs["joint_states"] = positions_to_joint_state(RclpyFactory(), positions, t - 1_000_000)
        ros.publish_until_synced(msgs, t)
        ok = ros.trigger()
        assert ok.success, ok.message


@pytest.mark.filterwarnings("error")
def test_adapters_raise_only_value_error_on_random_messages(sample):
    """The fuzz test's messages straight into the adapters: ValueError or a result, no other
    exception and no numpy warning."""
    _, hand, _, _, _ = sample
    rng = np.random.default_rng(FUZZ_SEED)
    cases = [
        (lambda: random_image(rng, S), image_to_rgb),
        (lambda: random_image(rng, S), image_to_mask),
        (lambda: random_camera_info(rng, S), camera_info_to_intrinsics),
        (lambda: random_joint_state(rng, S, hand.joint_names), joint_state_to_positions),
        (lambda: random_pointcloud2(rng, S), pointcloud2_to_readings),
    ]
    converted = 0
    for _ in range(1000):
        for make, convert in cases:
            try:
                convert(make())
                converted += 1
            except ValueError:
                pass
    assert converted > 500  # the generators do reach past the first checks


def test_fuzz_keeps_the_node_running_and_answering(sample):
    rec, hand, sensors, arrays, meta = sample
    ros = Ros(rec, meta)
    rng = np.random.default_rng(FUZZ_SEED)
    random_msg = {
        "image": lambda t: random_image(rng, t),
        "camera_info": lambda t: random_camera_info(rng, t),
        "object_mask": lambda t: random_image(rng, t),
        "hand_mask": lambda t: random_image(rng, t),
        "joint_states": lambda t: random_joint_state(rng, t, hand.joint_names),
        "tactile": lambda t: random_pointcloud2(rng, t),
    }
    try:
        t, sent, answers = 100 * S, 0, []
        end = time.monotonic() + FUZZ_SECONDS
        next_call = time.monotonic()
        while time.monotonic() < end:
            t += 20_000_000
            valid = ros.sample(arrays, meta, sensors, t)
            # each topic: the valid message (so random ones meet real ones in groups) or a
            # random one; random stamps are near t, zero or up to 2³⁰ s
            msgs = {k: m if rng.random() < 0.3 else random_msg[k](t) for k, m in valid.items()}
            ros.publish(msgs)
            sent += len(msgs)
            if time.monotonic() >= next_call:
                answers.append(ros.client.call_async(Trigger.Request()))
                next_call = time.monotonic() + 0.5
            time.sleep(0.01)
        assert ros.thread.is_alive(), "the executor thread died"
        assert wait(lambda: all(f.done() for f in answers)), "the service stopped answering"
        results = [f.result() for f in answers]
        assert all(isinstance(r, Trigger.Response) for r in results)
        failures = ros.node.stats.failures
        assert failures.get("internal_error", 0) == 0, ros.node.stats.last_error
        assert failures.get("bad_input", 0) > 0  # random messages did reach the conversions
        assert sum(ros.node.stats.counts.values()) > 0.2 * sent
        # afterwards a valid observation, stamped after every fuzz stamp (the newest group
        # wins), succeeds
        t = 2**30 * S + S
        ros.publish_until_synced(ros.sample(arrays, meta, sensors, t), t)
        ok = ros.trigger()
        assert ok.success, ok.message
        assert wait(lambda: any(stamp_ns(p.header) == t for p in ros.out["pose"]))
    finally:
        ros.close()
