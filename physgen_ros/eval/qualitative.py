"""The qualitative grid of the evaluation (``qualitative.png``): samples × methods.

One row per sample (up to N, spread over the occlusion bins by :func:`pick_spread`), columns:
the input RGB with the object mask outlined, each method's mesh, the ground truth. Every mesh
is ray cast from the sample's camera (:func:`physgen_ros.geometry.render.render`, the data
engine's renderer), so all columns share the input's view; each row is cropped to one square
around the visible object and the ground truth's projection. Predictions are the clean-input
ones of the first seed.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from physgen_ros.eval.config import occlusion_bin
from physgen_ros.geometry.camera import Intrinsics
from physgen_ros.geometry.render import RenderConfig, SceneItem, render

CELL_INCHES = 2.0
DPI = 80
CELL_PX = int(CELL_INCHES * DPI)  # the PNG is (columns · CELL_PX) × (rows · CELL_PX)
GT_COLOR = (0.35, 0.65, 0.35)
METHOD_COLORS = (
    (0.35, 0.5, 0.8),
    (0.85, 0.55, 0.25),
    (0.6, 0.45, 0.75),
    (0.75, 0.35, 0.4),
    (0.3, 0.7, 0.75),
    (0.65, 0.65, 0.3),
)


def pick_spread(
    ratios: Sequence[tuple[int, float]],
    bins: int,
    n: int,
    groups: Mapping[int, object] | None = None,
) -> list[int]:
    """Up to ``n`` sample ids spread over the occlusion bins, ordered by occlusion.

    ``ratios``: (sample id, occlusion ratio in [0, 1]) pairs. The bins (``bins`` equal-width)
    take turns B1 → BK, each giving its next sample in the given order, until ``n`` are chosen.
    ``groups`` (sample id → object id): a bin gives its first sample of an object not shown
    yet, if it has one. The eval folders are grouped by object, so without this every bin's
    first sample can be the same object and the grid shows one box four times.
    """
    if n <= 0:
        return []
    group = (lambda s: groups.get(s, s)) if groups is not None else (lambda s: s)
    by_bin: dict[str, list[tuple[int, float]]] = {}
    for sample, ratio in ratios:
        by_bin.setdefault(occlusion_bin(ratio, bins), []).append((sample, float(ratio)))
    queues = [by_bin[b] for b in sorted(by_bin, key=lambda b: int(b[1:]))]
    chosen: list[tuple[int, float]] = []
    shown: set = set()
    while len(chosen) < n and any(queues):
        for q in queues:
            if q and len(chosen) < n:
                k = next((j for j, (s, _) in enumerate(q) if group(s) not in shown), 0)
                chosen.append(q.pop(k))
                shown.add(group(chosen[-1][0]))
    return [s for s, _ in sorted(chosen, key=lambda sr: (sr[1], sr[0]))]


@dataclass(eq=False)
class QualitativeRow:
    """One sample's inputs, ground truth (camera frame, m) and predictions (None: invalid)."""

    sample: int
    occlusion_ratio: float
    rgb: np.ndarray
    object_mask: np.ndarray
    intrinsics: Intrinsics
    gt: tuple[np.ndarray, np.ndarray]
    predictions: dict[str, tuple[np.ndarray, np.ndarray] | None] = field(default_factory=dict)


def _crop_box(row: QualitativeRow) -> tuple[int, int, int, int]:
    """Square (u0, v0, u1, v1) around the visible object and the GT's projection."""
    h, w = row.object_mask.shape
    vs, us = np.nonzero(row.object_mask)
    pts = row.gt[0][row.gt[0][:, 2] > 1e-3]
    uv = row.intrinsics.project(pts) if len(pts) else np.zeros((0, 2))
    u, v = np.concatenate([us, uv[:, 0]]), np.concatenate([vs, uv[:, 1]])
    if len(u) == 0:
        return 0, 0, w, h
    u = np.clip(u, 0, w - 1)
    v = np.clip(v, 0, h - 1)
    cu, cv = 0.5 * (u.min() + u.max()), 0.5 * (v.min() + v.max())
    half = min(max(u.max() - u.min(), v.max() - v.min()) * 0.65 + 4, 0.5 * min(h, w))
    u0 = int(np.clip(round(cu - half), 0, w - 2 * half))
    v0 = int(np.clip(round(cv - half), 0, h - 2 * half))
    side = int(np.round(2 * half))
    return u0, v0, min(u0 + side, w), min(v0 + side, h)


def _render_mesh(
    mesh: tuple[np.ndarray, np.ndarray], intr: Intrinsics, color: tuple[float, float, float]
) -> np.ndarray | None:
    try:
        item = SceneItem(trimesh.Trimesh(mesh[0], mesh[1], process=False), np.eye(4), "object")
        cfg = RenderConfig(background=(1.0, 1.0, 1.0), object_color=color)
        return render(intr, [item], cfg).rgb
    except ValueError:
        return None


def render_grid(rows: Sequence[QualitativeRow], methods: Sequence[str], path: str | Path) -> Path:
    """Write the grid PNG (``len(rows)`` × ``len(methods) + 2`` cells of CELL_PX pixels)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not rows:
        raise ValueError("no rows to draw")
    columns = ["input", *methods, "ground truth"]
    n_rows, n_cols = len(rows), len(columns)
    fig = plt.figure(figsize=(n_cols * CELL_INCHES, n_rows * CELL_INCHES), dpi=DPI)
    axes = fig.subplots(n_rows, n_cols, squeeze=False)
    fig.subplots_adjust(
        left=0.01,
        right=0.99,
        bottom=0.01,
        top=1.0 - 0.22 / (n_rows * CELL_INCHES),
        wspace=0.04,
        hspace=0.04,
    )
    for r, row in enumerate(rows):
        u0, v0, u1, v1 = _crop_box(row)
        crop = (slice(v0, v1), slice(u0, u1))
        images: list[np.ndarray | None] = [row.rgb]
        for k, m in enumerate(methods):
            pred = row.predictions.get(m)
            color = METHOD_COLORS[k % len(METHOD_COLORS)]
            images.append(None if pred is None else _render_mesh(pred, row.intrinsics, color))
        images.append(_render_mesh(row.gt, row.intrinsics, GT_COLOR))
        for c, (ax, img) in enumerate(zip(axes[r], images, strict=True)):
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:
                ax.set_title(columns[c], fontsize=8, pad=2)
            if img is None:
                ax.text(
                    0.5,
                    0.5,
                    "invalid",
                    ha="center",
                    va="center",
                    fontsize=8,
                    transform=ax.transAxes,
                )
                continue
            ax.imshow(img[crop], interpolation="nearest")
            if c == 0:
                ax.contour(
                    row.object_mask[crop].astype(float), levels=[0.5], colors="lime", linewidths=0.8
                )
                ax.text(
                    1,
                    1,
                    f"#{row.sample} occ {row.occlusion_ratio:.2f}",
                    color="white",
                    fontsize=6,
                    va="top",
                    ha="left",
                    bbox={"facecolor": "black", "alpha": 0.5, "pad": 1, "lw": 0},
                )
    out = Path(path)
    fig.savefig(out, dpi=DPI)
    plt.close(fig)
    return out
