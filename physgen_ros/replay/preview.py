"""Writing a reconstruction to disk: meshes, pose JSON, a preview PNG, metrics.

Shared by ``physgen reconstruct``, ``physgen replay`` and the demo, so every caller leaves the
same files: ``object.ply`` / ``object.glb`` (metres, camera frame), ``pose.json``,
``preview.png``, ``views.png`` when several frames were fused (each frame's image with the
fused mesh projected) and, when ground truth is known, ``metrics.json``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import trimesh

from physgen_ros.geometry.fused import relative_pose
from physgen_ros.geometry.render import SceneItem, render
from physgen_ros.inference.pipeline import Observation, Reconstruction


def _overlay(obs: Observation, rec: Reconstruction, camera_T_ref: np.ndarray | None = None
             ) -> np.ndarray:
    """The image with the reconstructed surface rendered over it (50 % blend); the mesh
    moved by ``camera_T_ref`` first (another frame's camera; None: the reference's)."""
    mesh = trimesh.Trimesh(rec.vertices, rec.faces, process=False)
    pose = np.eye(4) if camera_T_ref is None else np.asarray(camera_T_ref, dtype=np.float64)
    shown = render(obs.intrinsics, [SceneItem(mesh, pose, "object")])
    out = np.asarray(obs.rgb, dtype=np.float64).copy()
    hit = shown.object_mask
    tint = shown.rgb.astype(np.float64) * np.array([0.6, 1.0, 0.6])
    out[hit] = 0.5 * out[hit] + 0.5 * tint[hit]
    return out.astype(np.uint8)


def save_preview(
    obs: Observation,
    rec: Reconstruction,
    path: str | Path,
    hand_vertices: np.ndarray | None = None,
    gt_vertices: np.ndarray | None = None,
) -> Path:
    """PNG: the image with the mesh projected, and three orthogonal views of mesh, hand
    (grey), contacts (red) and the ground truth (blue outline points) when given."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 4, figsize=(17, 4.4))
    axes[0].imshow(_overlay(obs, rec))
    axes[0].set_title("image + reconstruction (green)", fontsize=9)
    mesh = trimesh.Trimesh(rec.vertices, rec.faces, process=False)
    pts = trimesh.sample.sample_surface(mesh, 4000, seed=0)[0]
    views = [
        ((0, 1), "camera view: x right, y down"),
        ((0, 2), "top: x, z (depth)"),
        ((2, 1), "side: z (depth), y"),
    ]
    for ax, ((a, b), title) in zip(axes[1:], views, strict=True):
        if hand_vertices is not None:
            step = max(1, len(hand_vertices) // 4000)
            hv = hand_vertices[::step]
            ax.scatter(hv[:, a], hv[:, b], s=0.3, c="0.6")
        if gt_vertices is not None:
            step = max(1, len(gt_vertices) // 3000)
            gv = gt_vertices[::step]
            ax.scatter(gv[:, a], gv[:, b], s=0.3, c="tab:blue")
        ax.scatter(pts[:, a], pts[:, b], s=0.3, c="tab:green")
        if len(rec.contact_points):
            cp = rec.contact_points
            ax.scatter(cp[:, a], cp[:, b], s=6, c="red")
        ax.set_aspect("equal")
        ax.invert_yaxis() if b == 1 else None
        ax.set_title(title + " [m]", fontsize=9)
    fig.suptitle(
        f"interpenetration {rec.interpenetration_cm3:.2f} cm³, contact residual "
        + ("—" if rec.contact_residual_mm is None else f"{rec.contact_residual_mm:.1f} mm")
        + f", touch {'on' if rec.used_touch else 'off'}, seed {rec.seed}",
        fontsize=10,
    )
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def save_views_preview(
    obs: Observation, rec: Reconstruction, frames: list[Observation], path: str | Path
) -> Path:
    """PNG: every fused frame's image (the reference first) with the fused mesh projected
    through the hand root into that frame's camera."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shown = [(obs, None)] + [
        (f, relative_pose(f.camera_T_root, obs.camera_T_root)) for f in frames]
    fig, axes = plt.subplots(1, len(shown), figsize=(4.4 * len(shown), 3.8), squeeze=False)
    angles = {f["stamp_ns"]: f["angle_deg"] for f in rec.frames}
    for ax, (f, f_T_ref) in zip(axes[0], shown, strict=True):
        ax.imshow(_overlay(f, rec, f_T_ref))
        ax.set_axis_off()
        what = "reference" if f_T_ref is None else f"{angles.get(f.stamp_ns, 0.0):.0f}° away"
        dt = (f.stamp_ns - obs.stamp_ns) / 1e9
        ax.set_title(f"frame at {dt:+.2f} s ({what})", fontsize=9)
    fig.suptitle(f"{rec.views} views fused: the mesh projected into each (green)", fontsize=10)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def write_outputs(
    obs: Observation,
    rec: Reconstruction,
    out: str | Path,
    hand_vertices: np.ndarray | None = None,
    gt_mesh: trimesh.Trimesh | None = None,
    frames: list[Observation] = (),
) -> dict:
    """Write every output file of one reconstruction into ``out``; return the summary.
    ``frames``: the earlier frames offered to the reconstruction; those it fused are shown in
    ``views.png`` beside the reference."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    mesh = trimesh.Trimesh(rec.vertices, rec.faces, process=False)
    mesh.export(out / "object.ply")
    mesh.export(out / "object.glb")
    summary = rec.pose_dict()
    (out / "pose.json").write_text(json.dumps(summary, indent=2))
    save_preview(
        obs, rec, out / "preview.png", hand_vertices, None if gt_mesh is None else gt_mesh.vertices
    )
    fused = {f["stamp_ns"] for f in rec.frames[1:] if f["fused"]}
    shown = [f for f in frames if f.stamp_ns in fused]
    if shown:
        save_views_preview(obs, rec, shown, out / "views.png")
    if gt_mesh is not None:
        from physgen_ros.eval.metrics import evaluate_reconstruction

        metrics = evaluate_reconstruction(rec.vertices, rec.faces, gt_mesh.vertices, gt_mesh.faces)
        (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
        summary = {**summary, "metrics": metrics}
    summary["files"] = sorted(p.name for p in out.iterdir())
    return summary
