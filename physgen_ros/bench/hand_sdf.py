"""``physgen bench hand-sdf``: speed and accuracy of the posed hand SDF (``HandModel.posed_sdf``).

Speed: the live path (no autograd) at 64³ on the tightest placement of the hand (the hand alone,
canonicalised as in the paper, so it spans the grid and touches the most voxels), plus the
forward + backward cost of the differentiable path. Accuracy: against ``sdf.mesh_to_sdf`` of the
posed mesh (``urdf_mesh.posed_mesh``) on the same placement, at three random poses (joints
uniform within limits, random root rotation); the worst of the three is reported.
"""

from __future__ import annotations

import time
from functools import partial

import numpy as np
import torch
import trimesh

from physgen_ros.bench.benchmark import machine_info, time_calls


def _forward_backward(model, q: torch.Tensor, placement, root: np.ndarray) -> None:
    """One differentiable evaluation and backward pass, as a guidance step would run it."""
    torch.relu(-model.posed_sdf(q, placement, root)).sum().backward()


def bench_hand_sdf(repeats: int = 20, seed: int = 0, hand: str = "icub_left_hand_mk3") -> dict:
    """Benchmark the posed hand SDF; one flat dict (a JSON line for the CLI).

    Keys: ``ms_median``/``ms_min`` (64³ live path, median over poses of per-pose medians),
    ``ms_backward_median`` (forward + backward of ``relu(-sdf).sum()``),
    ``band_mean_abs_err_voxels`` (worst of three poses; band = |reference| < 2 voxels),
    ``sign_agreement`` (worst of three poses, fraction of all voxels), ``grid_mean_abs_err_voxels``
    (worst, all voxels), ``reference_ms`` (mesh2sdf reference, for scale), plus machine facts.
    """
    from physgen_ros.geometry.placement import canonical_placement
    from physgen_ros.geometry.sdf import mesh_to_sdf
    from physgen_ros.geometry.urdf_mesh import posed_mesh
    from physgen_ros.hand.model import HandModel

    if repeats < 1:
        raise ValueError(f"repeats must be ≥ 1, got {repeats}")
    model = HandModel.from_description(hand)
    rng = np.random.default_rng(seed)
    cases = []
    for _ in range(3):
        q = rng.uniform(model.lower, model.upper)
        root = trimesh.transformations.random_rotation_matrix(rng.random(3))
        root[:3, 3] = [0.0, 0.0, 0.4]
        mesh = posed_mesh(model.urdf, dict(zip(model.joint_names, q, strict=True)))
        verts = mesh.vertices @ root[:3, :3].T + root[:3, 3]
        tips = model.fingertip_positions(torch.as_tensor(q), root).numpy()
        cases.append(
            (torch.as_tensor(q), root, verts, mesh.faces, canonical_placement(verts, tips))
        )

    # Step 1: timings first, before any mesh2sdf/libigl call runs in this process.
    fwd, bwd = [], []
    for q, root, _, _, placement in cases:
        live = partial(model.posed_sdf_numpy, q, placement, root)
        fwd.append(np.median(time_calls(live, repeats, warmup=2)))
        grad = partial(_forward_backward, model, q.clone().requires_grad_(True), placement, root)
        bwd.append(np.median(time_calls(grad, max(1, repeats // 4))))

    # Step 2: accuracy against the exact reference on the same placements.
    band_err, sign, grid_err, ref_ms = [], [], [], []
    for q, root, verts, faces, placement in cases:
        start = time.perf_counter()
        ref = mesh_to_sdf(verts, faces, placement)
        ref_ms.append((time.perf_counter() - start) * 1e3)
        ours = model.posed_sdf_numpy(q, placement, root)
        vox = placement.voxel_size_normalized
        err = np.abs(ours - ref) / vox
        band = np.abs(ref) < 2 * vox
        band_err.append(float(err[band].mean()))
        grid_err.append(float(err.mean()))
        sign.append(float(((ours < 0) == (ref < 0)).mean()))

    return {
        "bench": "hand-sdf",
        "hand": hand,
        "ms_median": round(float(np.median(fwd)), 1),
        "ms_min": round(float(np.min(fwd)), 1),
        "ms_backward_median": round(float(np.median(bwd)), 1),
        "band_mean_abs_err_voxels": round(max(band_err), 4),
        "sign_agreement": round(min(sign), 5),
        "accuracy_over": "worst of 3 random poses",
        "grid_mean_abs_err_voxels": round(max(grid_err), 3),
        "reference_ms": round(float(np.median(ref_ms)), 1),
        "half_extents_m": [round(c[4].half_extent, 4) for c in cases],
        "links": len(model.links),
        "resolution": cases[0][4].resolution,
        "repeats": repeats,
        **machine_info(),
    }
