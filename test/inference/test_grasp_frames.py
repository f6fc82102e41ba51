"""Which frames are one grasp: the buffer starts anew when the fingers or the contacts move,
and drops frames too old, too close in viewpoint or beyond the budget."""

import numpy as np
import pytest
import torch

from physgen_ros.geometry.camera import Intrinsics
from physgen_ros.geometry.render import look_at
from physgen_ros.inference.frames import Observation, PosedFrame
from physgen_ros.inference.grasp_frames import FusionConfig, grasp_change, select_grasp_frames

INTR = Intrinsics.from_fov(16, 12, 60.0)
TIPS_ROOT = np.array([[-0.01, 0.0, 0.0], [0.01, 0.0, 0.0]])  # centred on the turn
CONTACTS_ROOT = np.array([[0.01, 0.01, 0.0]])


def _frame(azimuth_deg: float, stamp_s: float, joints=(0.1, 0.2), contacts=CONTACTS_ROOT):
    a = np.radians(azimuth_deg)
    eye = 0.4 * np.array([np.sin(a), -np.cos(a), 0.0])
    camera_T_root = np.linalg.inv(look_at(eye, np.zeros(3), up=(0.0, 0.0, 1.0)))
    to_cam = lambda p: p @ camera_T_root[:3, :3].T + camera_T_root[:3, 3]  # noqa: E731
    obs = Observation(np.zeros((12, 16, 3), np.uint8), np.ones((12, 16), bool), INTR, {},
                      camera_T_root, stamp_ns=int(stamp_s * 1e9))
    return PosedFrame(obs, obs.rgb, obs.object_mask, np.zeros((12, 16), bool), camera_T_root,
                      torch.tensor(joints, dtype=torch.float64), to_cam(TIPS_ROOT),
                      to_cam(TIPS_ROOT), to_cam(np.asarray(contacts)))


def _fused(report):
    return [r["stamp_ns"] / 1e9 for r in report if r["fused"]]


def test_frames_of_the_grasp_are_chosen_newest_first_within_the_budget():
    ref = _frame(0, 10.0)
    cands = [_frame(40, 9.5), _frame(80, 9.0), _frame(120, 8.5)]
    chosen, report = select_grasp_frames(ref, cands, FusionConfig(max_frames=3))
    assert [c.obs.stamp_ns for c, _ in chosen] == [9_500_000_000, 9_000_000_000]
    assert _fused(report) == [9.5, 9.0]
    assert report[1]["angle_deg"] == pytest.approx(80.0, abs=0.1)
    assert "max_frames 3" in report[2]["reason"]
    ref_T = chosen[0][1]
    np.testing.assert_allclose(ref_T @ cands[0].camera_T_root, ref.camera_T_root, atol=1e-12)


@pytest.mark.parametrize("change, words", [
    ({"joints": (0.1, 0.3)}, "fingers moved 0.100 rad"),
    ({"contacts": CONTACTS_ROOT + [0.0, 0.01, 0.0]}, "contact moved 10.0 mm"),
    ({"contacts": np.zeros((0, 3))}, "touch appeared"),  # untouched before
])
def test_the_buffer_starts_anew_where_the_fingers_or_the_contacts_changed(change, words):
    ref = _frame(0, 10.0)
    cands = [_frame(40, 9.5), _frame(80, 9.0, **change), _frame(120, 8.5)]
    _, report = select_grasp_frames(ref, cands, FusionConfig(max_frames=5))
    assert _fused(report) == [9.5]
    assert words in report[1]["reason"] and report[2]["reason"] == report[1]["reason"]
    # within the tolerances it is the same grasp
    assert grasp_change(ref, _frame(80, 9.0, joints=(0.1, 0.24)), FusionConfig()) is None
    small = _frame(80, 9.0, contacts=CONTACTS_ROOT + [0.003, 0.0, 0.0])
    assert grasp_change(ref, small, FusionConfig()) is None


def test_old_frames_and_frames_without_a_new_viewpoint_are_left_out():
    ref = _frame(0, 20.0)
    cands = [_frame(5, 19.8), _frame(50, 19.5), _frame(58, 19.0), _frame(100, 5.0)]
    _, report = select_grasp_frames(ref, cands, FusionConfig(max_frames=5))
    assert _fused(report) == [19.5]
    assert "no new viewpoint: 5.0°" in report[0]["reason"]
    assert "no new viewpoint: 8.0°" in report[2]["reason"]  # close to the chosen 50°
    assert "too old: 15.0 s" in report[3]["reason"]
    with pytest.raises(ValueError, match="max_frames"):
        FusionConfig(max_frames=0)
