"""``physgen demo --data-engine``: the data engine end to end, with nothing downloaded.

The data engine and the geometry core on the real iCub hand: a procedural mug (a family held
out from training) is grasped by the iCub mk3 hand through optimised FK, seen by a camera,
rendered on the CPU, and turned into the paper's sample — the camera-aligned 64³ grid (scene
canonicalisation), the object and hand SDFs, the touch contacts and the pose-consistent
conditioning canvas — and into an MCAP rosbag2 with the live node's six topics. Everything it
writes is in metres in the camera frame.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import trimesh
from PIL import Image

from physgen_ros.data.bags import sample_to_bag
from physgen_ros.data.contact_sheet import save_contact_sheet
from physgen_ros.data.grasps import GraspConfig, synthesize_grasps
from physgen_ros.data.samples import SampleConfig, grasp_samples
from physgen_ros.data.shapes import make_object
from physgen_ros.data.storage import write_shard
from physgen_ros.geometry.grid import GridPlacement
from physgen_ros.geometry.posed_sdf import build_object_volume
from physgen_ros.geometry.sdf import sdf_to_mesh
from physgen_ros.hand.model import HandModel
from physgen_ros.touch.sensor_file import load_sensor_file

DEMO_FAMILY, DEMO_SEED = "mug", 7


def run_engine_demo(out_dir: str | Path, seed: int = 0) -> dict:
    """Run the demo and write its outputs to ``out_dir``; return a summary dict."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()

    hand = HandModel.from_description()
    sensors = load_sensor_file(hand.description.sensors_path())
    obj = make_object(DEMO_FAMILY, DEMO_SEED)
    grasps = synthesize_grasps(hand, sensors, obj.mesh, seed=seed, cfg=GraspConfig(max_grasps=1))
    if not grasps:
        raise ValueError(f"no valid grasp of {obj.instance_id} with seed {seed}; try another")
    volume = build_object_volume(obj.mesh.vertices, obj.mesh.faces, resolution=64)
    # of a few random views, show the one where the hand hides the object the most (up to
    # 70 %): the situation the method is for
    rng = np.random.default_rng(seed)
    views = list(grasp_samples(obj, volume, grasps[0], 0, hand, sensors, 8, rng, SampleConfig()))
    arrays, meta = max(
        views, key=lambda v: v[1]["occlusion_ratio"] if v[1]["occlusion_ratio"] <= 0.7 else -1
    )
    placement = GridPlacement.from_dict(meta["placement"])
    camera_T_object = np.asarray(meta["camera_T_object"])

    # the scene as meshes, and the grid's SDFs turned back into surfaces (metres, camera frame)
    posed_obj = obj.mesh.copy().apply_transform(camera_T_object)
    posed_obj.export(out / "object_posed.ply")
    hand.posed_mesh(meta["joints"], np.asarray(meta["camera_T_root"])).export(
        out / "hand_posed.ply"
    )
    for key in ("object_sdf", "hand_sdf"):
        v, f = sdf_to_mesh(arrays[key].astype(np.float32), placement)
        trimesh.Trimesh(v, f).export(out / f"{key}_surface.ply")
    trimesh.PointCloud(arrays["contact_points"]).export(out / "contacts.ply")
    Image.fromarray(arrays["rgb"]).save(out / "render.png")
    Image.fromarray(arrays["cond_image"]).save(out / "conditioning.png")

    write_shard(out / "dataset", 0, [(arrays, meta)])
    save_contact_sheet(out / "dataset", out / "sample_sheet.png", count=1)
    bag = out / "sample_bag"
    if bag.exists():
        import shutil

        shutil.rmtree(bag)
    sample_to_bag(arrays, meta, bag, sensors, hand.root_link, object_mesh=obj.mesh)

    summary = {
        "what": "a procedural mug grasped by the iCub mk3 hand, seen by a camera, as the paper's "
        "sample (64³ camera-aligned grid) and as a rosbag2 with the node's topics",
        "object": meta["object"],
        "grasp": {
            "contact_taxels": len(grasps[0].contact_taxels),
            "penetration_mm": round(grasps[0].penetration_mm, 2),
            "intersection_cm3": round(grasps[0].intersection_cm3, 3),
        },
        "occlusion_ratio": round(meta["occlusion_ratio"], 3),
        "placement": meta["placement"],
        "seconds": round(time.perf_counter() - t0, 1),
        "files": sorted(p.name for p in out.iterdir()),
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary
