"""Issue 28: with 3 views of a grasp, does the shipped model do better reading every frame's
evidence (FusionConfig.model_evidence "fused") or the reference's alone ("reference"), the
others carving? Voxel-IoU on the reconstruction's grid against the truth, on a validation set
(never the test views), and the truth's share inside the fused free space (the hull must not
cut the object). One JSON line per view, then the means:

    python scripts/fusion_evidence_study.py datasets/grasp_val 96 > runs/evidence_study.log
    python scripts/fusion_evidence_study.py datasets/grasp_val 96 runs/stage_a_candidate

(the third argument: a Stage A folder instead of the shipped one)
"""

import json
import sys
from dataclasses import replace

import numpy as np
import torch

from physgen_ros.data.catalog import rebuild_object
from physgen_ros.data.samples import sample_observation
from physgen_ros.data.storage import ShardedDataset
from physgen_ros.eval.multiview import GraspViews, frame_observations
from physgen_ros.inference.pipeline import Reconstructor
from physgen_ros.resources import default_checkpoint


def truth_occupancy(rec_points: np.ndarray, meta: dict) -> np.ndarray:
    """Which of the grid's points lie inside the true object (camera frame)."""
    gt = rebuild_object(meta["object"]).mesh.copy()
    gt.apply_transform(np.asarray(meta["camera_T_object"]))
    near = np.all((rec_points >= gt.bounds[0] - 0.005) & (rec_points <= gt.bounds[1] + 0.005), 1)
    inside = np.zeros(len(rec_points), bool)
    inside[near] = gt.contains(rec_points[near])
    return inside


def validation_views(folder: str, count: int, checkpoint: str | None = None):
    """The Reconstructor (one torch thread), then ``count`` grasp views of ``folder`` spread
    over it, each as ``(index, meta, observation, its next two frames)``."""
    torch.set_num_threads(1)
    ds = ShardedDataset(folder)
    views = GraspViews(ds)
    yield Reconstructor.from_checkpoint(checkpoint or default_checkpoint())
    grasps = [i for i in range(len(ds)) if ds.metadata(i).get("kind") == "grasp"]
    for i in grasps[:: max(1, len(grasps) // count)][:count]:
        arrays, meta = ds[i]
        yield i, meta, sample_observation(arrays, meta), frame_observations(
            ds, views.frames(i, 3), None, 0)


def main(folder: str, count: int, checkpoint: str | None = None) -> None:
    items = validation_views(folder, count, checkpoint)
    rec = next(items)
    base = rec.cfg.fusion
    variants = {"1v": None, "fused+carve": replace(base, model_evidence="fused"),
                "ref+carve": replace(base, model_evidence="reference")}
    rows = []
    for i, meta, obs, frames in items:
        row = {"i": i, "object": meta["object"]["instance_id"],
               "occlusion": round(float(meta["occlusion_ratio"]), 2)}
        for name, fusion in variants.items():
            r = rec.reconstruct(obs, frames=[] if fusion is None else frames, fusion=fusion)
            points = r.placement.metric_points().reshape(-1, 3)
            occ, truth = r.sdf.reshape(-1) < 0, truth_occupancy(points, meta)
            row[name] = round(float((occ & truth).sum() / max((occ | truth).sum(), 1)), 3)
            if name == "fused+carve":  # the fused free space is in what that model read
                free = r.lifted[2].reshape(-1) > 0
                row["truth_in_free"] = round(float((truth & free).sum() / max(truth.sum(), 1)), 3)
        rows.append(row)
        print(json.dumps(row), flush=True)
    keys = [*variants, "truth_in_free"]
    print(json.dumps({"mean": {k: round(float(np.mean([r[k] for r in rows])), 4) for k in keys},
                      "views": len(rows)}))


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]), sys.argv[3] if len(sys.argv) > 3 else None)
