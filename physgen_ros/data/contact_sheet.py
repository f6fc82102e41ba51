"""``physgen data show``: a contact sheet of dataset samples to look at.

One row per sample: the raw render, the conditioning canvas I (with M_o / M_h outlines), I_o,
the object (red) and hand (blue) occupancy projected along grid z with the contacts (yellow),
and the SDF slice through the grid centre.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from physgen_ros.data.storage import ShardedDataset
from physgen_ros.geometry.grid import GridPlacement


def _projection(arrays: dict, placement: GridPlacement) -> np.ndarray:
    """RGB image of occupancy along z (the canvas view of the grid)."""
    res = placement.resolution
    img = np.zeros((res, res, 3))
    img[..., 0] = (arrays["object_sdf"] < 0).mean(axis=0) > 0
    if "hand_sdf" in arrays:
        img[..., 2] = (arrays["hand_sdf"] < 0).mean(axis=0) > 0
    return img


def save_contact_sheet(root: str | Path, out: str | Path, count: int = 8, seed: int = 0) -> Path:
    """Render ``count`` random samples of the dataset at ``root`` into the PNG ``out``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ds = ShardedDataset(root)
    if count < 1:
        raise ValueError(f"count must be ≥ 1, got {count}")
    rng = np.random.default_rng(seed)
    picks = sorted(rng.choice(len(ds), size=min(count, len(ds)), replace=False).tolist())
    fig, axes = plt.subplots(len(picks), 5, figsize=(15, 3.1 * len(picks)), squeeze=False)
    for row, idx in zip(axes, picks, strict=True):
        arrays, meta = ds[idx]
        placement = GridPlacement.from_dict(meta["placement"])
        res = placement.resolution
        row[0].imshow(arrays["rgb"])
        row[0].set_title(
            f"#{idx} {meta['object']['instance_id'][:22]}\nocclusion {meta['occlusion_ratio']:.2f}",
            fontsize=8,
        )
        row[1].imshow(arrays["cond_image"])
        row[1].contour(arrays["cond_object_mask"], levels=[0.5], colors="lime", linewidths=0.6)
        if arrays["cond_hand_mask"].any():
            row[1].contour(arrays["cond_hand_mask"], levels=[0.5], colors="cyan", linewidths=0.6)
        row[1].set_title("I with M_o (green), M_h (cyan)", fontsize=8)
        row[2].imshow(arrays["cond_image"] * arrays["cond_object_mask"][..., None])
        row[2].set_title("I_o", fontsize=8)
        row[3].imshow(_projection(arrays, placement), extent=(0, res, res, 0))
        if len(arrays.get("contact_points", ())):
            idx_c = placement.metric_to_index(arrays["contact_points"].astype(np.float64))
            row[3].scatter(idx_c[:, 0] + 0.5, idx_c[:, 1] + 0.5, s=4, c="yellow")
        row[3].set_title(
            f"occupancy along z, half-extent {placement.half_extent:.3f} m", fontsize=8
        )
        sdf = arrays["object_sdf"].astype(np.float32)[res // 2]
        row[4].imshow(sdf, cmap="RdBu", vmin=-0.3, vmax=0.3)
        row[4].contour(sdf, levels=[0.0], colors="k", linewidths=0.6)
        if "hand_sdf" in arrays:
            row[4].contour(
                arrays["hand_sdf"].astype(np.float32)[res // 2],
                levels=[0.0],
                colors="b",
                linewidths=0.6,
            )
        row[4].set_title("SDF slice z = mid (object red/blue, hand contour)", fontsize=8)
        for ax in row:
            ax.set_xticks([])
            ax.set_yticks([])
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=80)
    plt.close(fig)
    return out
