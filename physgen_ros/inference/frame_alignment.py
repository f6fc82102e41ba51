"""Correct a frame's ``camera_T_root`` against what its image shows of the hand.

Hand–eye calibration and a long kinematic chain leave ``camera_T_root`` off by up to a
centimetre, and a fused view that is off by a centimetre carves the object wrongly. The hand
mask is an input, and the posed hand is known: the hand rendered from FK at the believed
pose should cover the hand pixels of the image. The error that matters most for fusion is
the one across the line of sight (a centimetre there moves the silhouette by ~7 px at 40 cm;
along it, the silhouette only scales by ~2 %), so the correction is a translation in the
camera's x–y plane:

1. render the hand mask at the believed pose (the data engine's renderer);
2. find the integer image shift (du, dv) within ``max_shift_m`` (at the hand's depth) that
   maximises the IoU of the shifted render with the observed hand mask, over the pixels the
   object does not cover (where the object hides the hand, the render has hand and the image
   has not: those pixels are no evidence), then refine to a sub-pixel shift by a parabola
   through the IoU of the neighbours;
3. turn it into metres at the hand's mean depth z: t = (du · z / fx, dv · z / fy, 0), and
   ``camera_T_root`` ← translate(t) · ``camera_T_root``.

The shift is refused (no correction, the reason reported) when the best IoU is below
``min_iou`` (the mask and the FK hand do not look alike: another hand, a bad mask).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from physgen_ros.geometry.camera import Intrinsics
from physgen_ros.geometry.render import SceneItem, render
from physgen_ros.inference.frames import PosedFrame


@dataclass(frozen=True)
class AlignmentResult:
    """The correction of one frame: ``translation_m`` (3,) camera frame, applied on the left
    of ``camera_T_root``; ``iou_before`` / ``iou`` of the rendered and the observed hand;
    ``applied`` False when refused (``reason``)."""

    translation_m: np.ndarray
    iou_before: float
    iou: float
    applied: bool
    reason: str | None = None

    def corrected(self, camera_T_root: np.ndarray) -> np.ndarray:
        out = np.array(camera_T_root, dtype=np.float64)
        if self.applied:
            out[:3, 3] += self.translation_m
        return out

    def report(self) -> dict:
        return {"translation_mm": np.round(self.translation_m * 1e3, 2).tolist(),
                "iou_before": round(self.iou_before, 3), "iou": round(self.iou, 3),
                "applied": self.applied, "reason": self.reason}


def _shift(mask: np.ndarray, du: int, dv: int) -> np.ndarray:
    """``mask`` moved by (du, dv) pixels (u right, v down), zero-filled."""
    out = np.zeros_like(mask)
    h, w = mask.shape
    out[max(dv, 0): h + min(dv, 0), max(du, 0): w + min(du, 0)] = mask[
        max(-dv, 0): h + min(-dv, 0), max(-du, 0): w + min(-du, 0)]
    return out


def _iou(a: np.ndarray, b: np.ndarray, care: np.ndarray) -> float:
    union = ((a | b) & care).sum()
    return float((a & b & care).sum() / union) if union else 0.0


def align_hand(
    hand_mesh, hand_mask: np.ndarray, object_mask: np.ndarray, intrinsics: Intrinsics,
    max_shift_m: float = 0.015, min_iou: float = 0.3, rendered: np.ndarray | None = None,
) -> AlignmentResult:
    """The x–y correction of the pose ``hand_mesh`` was posed with (module docstring).

    ``hand_mesh``: the hand posed in the camera frame at the believed pose [m];
    ``hand_mask``, ``object_mask``: the image's (H, W) masks; ``rendered``: the hand's mask
    rendered at that pose, where the caller has it (else rendered here).
    """
    observed = np.asarray(hand_mask, dtype=bool)
    care = ~np.asarray(object_mask, dtype=bool)
    if rendered is None:
        rendered = render(intrinsics, [SceneItem(hand_mesh, np.eye(4), "hand")]).hand_mask
    rendered = np.asarray(rendered, dtype=bool)
    zero = np.zeros(3)
    if not rendered.any() or not observed.any():
        return AlignmentResult(zero, 0.0, 0.0, False, "no hand in the render or the mask")
    z = float(np.asarray(hand_mesh.vertices)[:, 2].mean())
    reach = int(np.ceil(max_shift_m * max(intrinsics.fx, intrinsics.fy) / z))
    # only the window both masks can reach matters: ~10x fewer pixels per IoU
    rows, cols = np.nonzero(rendered | observed)
    r0, r1 = max(rows.min() - reach, 0), min(rows.max() + reach + 1, observed.shape[0])
    c0, c1 = max(cols.min() - reach, 0), min(cols.max() + reach + 1, observed.shape[1])
    rendered, observed, care = (m[r0:r1, c0:c1] for m in (rendered, observed, care))
    # coarse to fine: every second shift, then the 3 × 3 around the best (the IoU of two
    # silhouettes is smooth in the shift at this scale); unvisited shifts score −1
    scores = np.full((2 * reach + 1, 2 * reach + 1), -1.0)

    def score(dv: int, du: int) -> float:
        if scores[dv + reach, du + reach] < 0:
            scores[dv + reach, du + reach] = _iou(_shift(rendered, du, dv), observed, care)
        return float(scores[dv + reach, du + reach])

    for dv in range(-reach, reach + 1, 2):
        for du in range(-reach, reach + 1, 2):
            score(dv, du)
    score(0, 0)
    cv, cu = (int(i) - reach for i in np.unravel_index(int(np.argmax(scores)), scores.shape))
    for dv in range(max(cv - 1, -reach), min(cv + 1, reach) + 1):
        for du in range(max(cu - 1, -reach), min(cu + 1, reach) + 1):
            score(dv, du)
    iv, iu = np.unravel_index(int(np.argmax(scores)), scores.shape)
    for dv, du in ((iv - 1, iu), (iv + 1, iu), (iv, iu - 1), (iv, iu + 1)):  # the parabola's
        if 0 <= dv < scores.shape[0] and 0 <= du < scores.shape[1]:
            score(dv - reach, du - reach)
    before = float(scores[reach, reach])
    best = float(scores[iv, iu])
    if best < min_iou:
        return AlignmentResult(zero, before, best, False,
                               f"the FK hand and the hand mask do not match (IoU {best:.2f})")

    def refine(line: np.ndarray, i: int) -> float:  # vertex of the parabola through 3 points
        if 0 < i < len(line) - 1 and min(line[i - 1], line[i + 1]) >= 0:
            a, b, c = line[i - 1], line[i], line[i + 1]
            den = a - 2 * b + c
            if den < 0:
                return float(np.clip(0.5 * (a - c) / den, -0.5, 0.5))
        return 0.0

    du = iu - reach + refine(scores[iv], iu)
    dv = iv - reach + refine(scores[:, iu], iv)
    t = np.array([du * z / intrinsics.fx, dv * z / intrinsics.fy, 0.0])
    return AlignmentResult(t, before, best, True)


def aligned_pose(frame: PosedFrame, max_shift_m: float) -> tuple[np.ndarray, dict | None]:
    """``frame``'s ``camera_T_root`` corrected by :func:`align_hand` (its kept hand render)
    and the correction's report; unchanged and None when its hand mask was rendered from FK
    (it says nothing new) or ``max_shift_m`` is 0."""
    if max_shift_m <= 0 or frame.obs.hand_mask is None or frame.hand_mesh is None:
        return frame.camera_T_root, None
    res = align_hand(frame.hand_mesh, frame.hand_mask, frame.object_mask, frame.obs.intrinsics,
                     max_shift_m, rendered=frame.hand_render()[0])
    return res.corrected(frame.camera_T_root), res.report()
