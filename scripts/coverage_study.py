"""Issue 28: after the carve, how much of each fused view's object silhouette does the
shape leave uncovered, and does filling the hull on the uncovered rays (geometry/coverage.py)
raise Voxel-IoU? By the number of frames whose uncovered rays must cross (1, 2, 3), and with
the fill cut to the fused depth band. On a validation set only (never the test views):

    python scripts/coverage_study.py datasets/grasp_val 48 > runs/coverage_study.log

On 48 grasp_val views with 3 frames (2026-12-21, before the speck drop, which left the mean
as it was): carved 0.2849; fill with 1 vote 0.3653 (43 better, 5 worse), 2 votes 0.3643
(46 better, none worse), 3 votes 0.3190; cut to the band 0.3339 / 0.3289: the band cuts
objects long along a ray. Two votes ship (FusionConfig.fill_min_views).
"""

import json
import sys
from dataclasses import replace

import numpy as np

from physgen_ros.geometry.coverage import fill_uncovered, silhouette_coverage
from physgen_ros.geometry.fused import fused_depth_band, fused_lifted_evidence, in_front_of_hand
from physgen_ros.geometry.lifted import depth_anchor

sys.path.insert(0, "scripts")
from fusion_evidence_study import truth_occupancy, validation_views


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max((a | b).sum(), 1))


def main(folder: str, count: int, checkpoint: str | None = None) -> None:
    items = validation_views(folder, count, checkpoint)
    rec = next(items)
    fusion = rec.cfg.fusion
    rows = []
    for i, meta, obs, frames in items:
        # the carved sample the fill starts from (the pipeline's default fills it already)
        r = rec.reconstruct(obs, frames=frames, fusion=replace(fusion, fill_min_views=None))
        ref, others, _ = rec.pose_frames(obs, frames, fusion)
        placement = r.placement
        evidence = [ref.evidence()] + [f.evidence(t) for f, t in others]
        seen = [ref.evidence(depth=ref.hand_render()[1])] + [
            f.evidence(t, f.hand_render()[1]) for f, t in others]
        free = fused_lifted_evidence(evidence, placement)[2] > 0
        free |= in_front_of_hand(seen, placement, fusion.carve_margin_voxels)
        truth = truth_occupancy(placement.metric_points().reshape(-1, 3), meta)
        truth = truth.reshape(r.sdf.shape)
        occ = r.sdf < 0
        row = {"i": i, "object": meta["object"]["instance_id"],
               "cov": [round(c, 3) for c in silhouette_coverage(occ, evidence, placement)],
               "carve": round(iou(occ, truth), 4),
               "truth_cov": [round(c, 3) for c in
                             silhouette_coverage(truth, evidence, placement)]}
        band = fused_depth_band(seen, placement, depth_anchor(r.contact_points, ref.fingertips))
        for m in (1, 2, 3):
            filled = fill_uncovered(occ, evidence, placement, ~free & (r.hand_sdf > 0), m)
            row[f"fill{m}"] = round(iou(filled, truth), 4)
            row[f"fill{m}_band"] = round(iou(occ | (filled & band), truth), 4)
        rows.append(row)
        print(json.dumps(row), flush=True)
    keys = ["carve"] + [f"fill{m}{b}" for m in (1, 2, 3) for b in ("", "_band")]
    print(json.dumps({"mean": {k: round(float(np.mean([r[k] for r in rows])), 4) for k in keys},
                      "views": len(rows)}))


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]), sys.argv[3] if len(sys.argv) > 3 else None)
