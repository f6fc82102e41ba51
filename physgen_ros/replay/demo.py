"""``physgen demo``: the shipped model on the bundled sample bags, through the node's path.

Each bundled bag (``physgen_ros/sample_bags/``, made by ``physgen data to-bag`` from held-out
grasps: object families and instances never seen in training) is replayed with
:func:`physgen_ros.replay.bag_replay.replay_bag` — the synchroniser, ObservationBuilder and
Reconstructor the live node uses — on the shipped Stage A checkpoint, reconstructing its last
frame as a Trigger at the end of the bag would: a bag with a moving viewpoint fuses the
earlier frames of its grasp. For every bag it writes the mesh (``object.ply``/``object.glb``,
metres, camera frame), ``pose.json``, ``preview.png`` (``views.png`` too when frames were
fused) and ``metrics.json`` against the bag's ground truth into ``OUT/<bag>/frame_0000/``, and
a ``summary.json`` for the whole run. Nothing is downloaded.
"""

from __future__ import annotations

import json
import time
from dataclasses import replace
from pathlib import Path

from physgen_ros.inference.pipeline import Reconstructor
from physgen_ros.replay.bag_replay import replay_bag
from physgen_ros.resources import default_checkpoint

SAMPLE_BAGS = Path(__file__).resolve().parents[1] / "sample_bags"  # physgen_ros/sample_bags/


def bundled_bags() -> list[Path]:
    """The sample bag folders shipped with the package (sorted)."""
    bags = sorted(p for p in SAMPLE_BAGS.iterdir() if (p / "metadata.yaml").is_file())
    if not bags:
        raise FileNotFoundError(f"no sample bags in {SAMPLE_BAGS}")
    return bags


def run_demo(
    out_dir: str | Path,
    checkpoint: str | Path | None = None,
    bags: list[Path] | None = None,
    steps: int | None = None,
) -> dict:
    """Replay ``bags`` (default: the bundled ones) with ``checkpoint`` (default: shipped)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    ckpt = Path(checkpoint) if checkpoint is not None else default_checkpoint()
    rec = Reconstructor.from_checkpoint(ckpt)
    if steps is not None:
        rec.cfg = replace(rec.cfg, sampler=replace(rec.cfg.sampler, steps=int(steps)))
    runs = []
    for bag in bags or bundled_bags():
        # the bag's last frame, fusing the earlier frames of its grasp (a moving viewpoint;
        # a static bag's repeated frames add no viewpoint, so that is its single view)
        summary = replay_bag(bag, rec, out / bag.name, camera_T_root="auto", last_only=True)
        frame = next((f for f in summary["frames"] if "folder" in f), None)
        entry = {"bag": str(bag), "reconstructed": summary["reconstructed"]}
        if frame is not None:
            entry["folder"] = frame["folder"]
            entry["metrics"] = frame.get("metrics", {})
            entry["interpenetration_cm3"] = frame.get("interpenetration_cm3")
            entry["contact_residual_mm"] = frame.get("contact_residual_mm")
            entry["timings_ms"] = frame.get("timings_ms")
            entry["views"] = frame.get("views")
        else:
            entry["errors"] = [f["error"] for f in summary["frames"] if "error" in f]
        runs.append(entry)
    result = {
        "what": "the shipped Stage A model on the bundled held-out sample bags, replayed "
        "through the node's synchroniser and Reconstructor",
        "checkpoint": str(ckpt),
        "bags": runs,
        "seconds": round(time.perf_counter() - t0, 1),
    }
    (out / "summary.json").write_text(json.dumps(result, indent=2))
    return result
