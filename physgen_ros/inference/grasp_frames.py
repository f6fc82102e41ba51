"""Which earlier frames belong to the current grasp and are worth fusing (:class:`FusionConfig`).

Frames come newest first; the newest is the reference. Going back in time, a frame is

- **another grasp** when its finger joints differ from the reference's by more than
  ``joint_tolerance`` [rad] (any joint), or its contacts, in the hand root's frame, differ by
  more than ``contact_tolerance`` [m] (a contact of either frame with no partner that close in
  the other, or touch in one and none in the other): the grasp changed there, so that frame
  and every older one are left out (the buffer starts anew at the change);
- **too old** when it is more than ``max_frame_age`` [s] older than the reference (stamps);
- **no new viewpoint** when its line of sight is within ``min_view_angle_deg`` of the
  reference's or of a frame already chosen (a still camera and a still hand add nothing);
- **beyond the budget** once ``max_frames`` frames (the reference included) are chosen.

Defaults, chosen for a humanoid turning its wrist while it holds an object: three frames (the
cost stays ≤ 1.5× one view's; ``physgen bench stage-a --views 3``), from the last 5 s, at
least 15° apart (the data engine's fused views are a median 93° apart; a wrist turn gives
tens of degrees a second), 0.05 rad (~3°) of finger motion and 5 mm of contact motion as a
new grasp (encoder noise is ~0.01 rad; a taxel pitch is ~4.7 mm).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from physgen_ros.geometry.fused import relative_pose, viewpoint_angle_deg
from physgen_ros.inference.frames import PosedFrame, frame_report

MODEL_EVIDENCE = ("fused", "reference")


@dataclass(frozen=True)
class FusionConfig:
    """Frames of one grasp (module docstring) and the carve of the fused shape."""

    max_frames: int = 3
    max_frame_age: float = 5.0  # [s] before the reference's stamp
    min_view_angle_deg: float = 15.0
    joint_tolerance: float = 0.05  # [rad]
    contact_tolerance: float = 0.005  # [m], in the hand root's frame
    # the sampled shape intersected with the visual hull of the fused free space, grown by
    # this many voxels (geometry.fused.carve_free_space); None: no carve. The flow model was
    # trained on one view's evidence and does not obey another view's free space by itself.
    # One frame is never carved (the single-view path).
    carve_margin_voxels: float | None = 1.0
    # the carve only removes; where the carved shape leaves object pixels of this many frames
    # uncovered on crossing rays, the hull's voxels there are added (geometry.coverage:
    # fill_uncovered). 2 frames triangulate a missing piece; 1 adds every uncovered ray's
    # whole hull segment. On 48 grasp_val views with 3 frames (scripts/coverage_study.py),
    # Voxel-IoU over the carved sample: +0.080 ± 0.023 with 1 (43 better, 5 worse), +0.080 ±
    # 0.023 with 2 (46 better, none worse), +0.034 with 3. None: no fill. Needs the carve.
    fill_min_views: int | None = 2
    # each fused frame's camera_T_root (the reference's too) corrected across the line of
    # sight against its hand mask before the frames are related (inference.frame_alignment):
    # a centimetre of hand-eye error carves the object wrongly; 0: no correction
    align_max_shift_m: float = 0.015
    # what the flow model's lifted stream reads: "fused", every fused frame's mask evidence;
    # "reference", the reference frame's alone, the other frames then acting through their
    # contacts and the carve. "reference" for a model trained on single views (every model up
    # to 1.0.0): fed another view's evidence it was never trained on, 1.0.0 drifts (thin
    # objects shrink). On 82 grasp_val views (scripts/fusion_evidence_study.py), 3 views
    # against one: Voxel-IoU 0.2326 → 0.2691 fused (59/82 better), → 0.2972 reference
    # (+0.065 ± 0.013, 79/82 better); reference − fused +0.028 ± 0.017. A model finetuned on
    # fused evidence (data.max_views > 1) ships "fused" in its stage_a.json.
    model_evidence: str = "reference"

    def __post_init__(self) -> None:
        if self.max_frames < 1:
            raise ValueError(f"max_frames must be ≥ 1, got {self.max_frames}")
        if min(self.max_frame_age, self.min_view_angle_deg, self.joint_tolerance,
               self.contact_tolerance, self.align_max_shift_m) < 0:
            raise ValueError("fusion ages, angles and tolerances must be ≥ 0")
        if self.model_evidence not in MODEL_EVIDENCE:
            raise ValueError(f"model_evidence must be one of {MODEL_EVIDENCE}, "
                             f"got {self.model_evidence!r}")
        m = self.carve_margin_voxels
        if m is not None and m < 0:
            raise ValueError(f"carve_margin_voxels must be ≥ 0 or None, got {m}")
        v = self.fill_min_views
        if v is not None and v < 1:
            raise ValueError(f"fill_min_views must be ≥ 1 or None, got {v}")


def _root_contacts(frame: PosedFrame) -> np.ndarray:
    root_T_camera = np.linalg.inv(frame.camera_T_root)
    return frame.contacts @ root_T_camera[:3, :3].T + root_T_camera[:3, 3]


def grasp_change(ref: PosedFrame, other: PosedFrame, cfg: FusionConfig) -> str | None:
    """Why ``other`` is another grasp than ``ref`` (None: the same grasp)."""
    dq = float(np.abs(np.asarray(other.joints) - np.asarray(ref.joints)).max(initial=0.0))
    if dq > cfg.joint_tolerance:
        return f"another grasp: the fingers moved {dq:.3f} rad (tolerance {cfg.joint_tolerance})"
    a, b = _root_contacts(ref), _root_contacts(other)
    if len(a) != 0 or len(b) != 0:
        if len(a) == 0 or len(b) == 0:
            return "another grasp: touch " + ("appeared" if len(a) else "ended")
        d = np.linalg.norm(a[:, None] - b[None], axis=-1)
        moved = max(d.min(axis=1).max(), d.min(axis=0).max())
        if moved > cfg.contact_tolerance:
            return (f"another grasp: a contact moved {moved * 1e3:.1f} mm in the hand "
                    f"(tolerance {cfg.contact_tolerance * 1e3:.1f} mm)")
    return None


def select_grasp_frames(
    ref: PosedFrame, candidates: list[PosedFrame], cfg: FusionConfig
) -> tuple[list[tuple[PosedFrame, np.ndarray]], list[dict]]:
    """The frames to fuse with ``ref`` (each with its ``ref_T_frame``) and a report entry for
    every candidate, newest first (module docstring)."""
    target = ref.fingertips.mean(axis=0)  # where the viewpoints are compared
    chosen: list[tuple[PosedFrame, np.ndarray]] = []
    report: list[dict] = []
    changed: str | None = None
    for c in candidates:
        if changed is not None:
            report.append(frame_report(c.obs, False, changed))
            continue
        ref_T_c = relative_pose(ref.camera_T_root, c.camera_T_root)
        angle = viewpoint_angle_deg(ref_T_c, target)
        age = (ref.obs.stamp_ns - c.obs.stamp_ns) / 1e9
        changed = grasp_change(ref, c, cfg)
        if changed is not None:
            report.append(frame_report(c.obs, False, changed, angle))
        elif age > cfg.max_frame_age:
            report.append(frame_report(c.obs, False, f"too old: {age:.1f} s before the "
                                       f"reference (max_frame_age {cfg.max_frame_age} s)", angle))
        elif len(chosen) + 1 >= cfg.max_frames:
            report.append(frame_report(c.obs, False, f"max_frames {cfg.max_frames} reached",
                                       angle))
        else:
            near = min([angle] + [viewpoint_angle_deg(
                relative_pose(f.camera_T_root, c.camera_T_root), target_in(f, ref, target))
                for f, _ in chosen])
            if near < cfg.min_view_angle_deg:
                report.append(frame_report(c.obs, False, f"no new viewpoint: {near:.1f}° from a "
                                           f"fused one (min_view_angle_deg "
                                           f"{cfg.min_view_angle_deg})", angle))
            else:
                chosen.append((c, ref_T_c))
                report.append(frame_report(c.obs, True, angle_deg=angle))
    return chosen, report


def target_in(frame: PosedFrame, ref: PosedFrame, target_ref: np.ndarray) -> np.ndarray:
    """``target_ref`` (the reference camera's frame) in ``frame``'s camera frame."""
    f_T_ref = relative_pose(frame.camera_T_root, ref.camera_T_root)
    return f_T_ref[:3, :3] @ target_ref + f_T_ref[:3, 3]
