"""The evaluation's Markdown tables and metric plots (:mod:`physgen_ros.eval.protocol`).

Tables (``tables.md``), all on clean inputs unless named otherwise: reconstruction (Table 1
analogue), pose (Table 2 analogue), physical plausibility, ablations (Table 4 analogue: ours,
ours without guidance and the trained variants), each metric by occlusion bin, valid rates,
robustness (method × noise setting, All bin) and speed (median ms per stage).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

ALL_BIN = "All"
CLEAN = "clean"

# (key, column label, higher is better)
RECONSTRUCTION_METRICS = (
    ("cd", "CD", False),
    ("nc", "NC", True),
    ("fscore", "F@0.02", True),
    ("voxel_iou", "Voxel-IoU", True),
    ("emd", "EMD", False),
)
POSE_METRICS = (
    ("iou_3d", "3D IoU", True),
    ("icp_rot_deg", "ICP-Rot [°]", False),
    ("add_s", "ADD-S", False),
    ("add_s_01", "ADD-S@0.1", True),
)
PHYSICS_METRICS = (
    ("interpenetration_cm3", "Interpenetration [cm³]", False),
    ("contact_residual_mm", "Contact residual [mm]", False),
)
TABLE_METRICS = RECONSTRUCTION_METRICS + POSE_METRICS + PHYSICS_METRICS
ROBUSTNESS_METRICS = (
    ("cd", "CD", False),
    ("voxel_iou", "Voxel-IoU", True),
    *PHYSICS_METRICS,
)
ABLATION_METRICS = RECONSTRUCTION_METRICS + PHYSICS_METRICS
# pipeline stages in their order (Reconstruction.timings_ms; the baseline's own), then totals
STAGE_ORDER = (
    "hand_ms",
    "inputs_ms",
    "encode_ms",
    "sample_ms",
    "baseline_ms",
    "mesh_ms",
    "total_ms",
    "metrics_ms",
)


def _fmt(value: Any, digits: int = 4) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "–"
    if isinstance(value, float):
        return f"{value:.{digits}g}" if abs(value) < 1e4 else f"{value:.3e}"
    return str(value)


def _arrow(up: bool) -> str:
    return "↑" if up else "↓"


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return lines


def _all_bin_table(results: dict, methods: Sequence[str], group: Sequence[tuple]) -> list[str]:
    header = ["method"] + [f"{lab} {_arrow(up)}" for _, lab, up in group] + ["valid", "n"]
    rows = []
    for m in methods:
        a = results[m][ALL_BIN]
        rows.append(
            [m]
            + [_fmt(a.get(k)) for k, _, _ in group]
            + [_fmt(a["valid_rate"], 3), str(a["n_total"])]
        )
    return _table(header, rows) + [""]


def _ordered_stages(stages: set[str]) -> list[str]:
    known = [s for s in STAGE_ORDER if s in stages]
    return known + sorted(stages - set(known))


def speed_table(results: dict) -> list[str]:
    """Median ms per stage over the valid clean predictions of each method (All bin)."""
    methods = list(results)
    stages = _ordered_stages(
        {s for m in methods for s in results[m][ALL_BIN].get("timings_median_ms", {})}
    )
    rows = [
        [m] + [_fmt(results[m][ALL_BIN].get("timings_median_ms", {}).get(s), 4) for s in stages]
        for m in methods
    ]
    return _table(["method", *stages], rows) + [""]


def robustness_tables(results: dict, robustness: dict) -> list[str]:
    """Per metric: method × noise setting (the clean column first), All bin."""
    settings = [CLEAN, *robustness]
    # the methods rerun under noise (``noise_methods``), in the results' order
    methods = [m for m in results if any(m in robustness[s] for s in robustness)]

    def cell(setting: str, m: str) -> dict | None:
        source = results if setting == CLEAN else robustness[setting]
        return source.get(m, {}).get(ALL_BIN)

    out: list[str] = []
    for key, label, up in (*ROBUSTNESS_METRICS, ("valid_rate", "Valid rate", True)):
        out += [f"### {label} {_arrow(up)}", ""]
        rows = []
        for m in methods:
            cells = [cell(s, m) for s in settings]
            rows.append([m] + [_fmt(None if c is None else c.get(key)) for c in cells])
        out += _table(["method", *settings], rows) + [""]
    return out


def render_per_object(per_object: dict) -> str:
    """The per-object table (method × object: valid n, CD, Voxel-IoU, F@0.02) in Markdown."""
    if not per_object:
        return ""
    out = ["", "## Per object, clean inputs", "",
           "| method | object | valid | CD ↓ | Voxel-IoU ↑ | F@0.02 ↑ |",
           "| --- | --- | --- | --- | --- | --- |"]

    for method, objects in per_object.items():
        for name, cell in objects.items():
            out.append(
                f"| {method} | {name} | {cell['n']}/{cell['n_total']} | {_fmt(cell.get('cd'))} "
                f"| {_fmt(cell.get('voxel_iou'))} | {_fmt(cell.get('fscore'))} |"
            )
    return "\n".join(out) + "\n"


def render_tables(
    results: dict,
    bin_names: Sequence[str],
    skipped: dict[str, str],
    cfg: Any = None,
    robustness: dict | None = None,
    ablation_methods: Sequence[str] = (),
) -> str:
    """The Markdown report of ``results`` (method → bin → metric, clean inputs) and of
    ``robustness`` (noise name → method → bin → metric); ``ablation_methods``: the rows of
    the ablation table (those measured)."""
    methods = list(results)
    out = ["# Evaluation results", ""]
    if cfg is not None:
        out += [
            f"Test set `{cfg.test}`, seeds {list(cfg.seeds)}, best-of-K = {cfg.k}, "
            f"{cfg.bins} equal-width occlusion bins over [0, 1]. Means over valid "
            "predictions only (↓ lower is better, ↑ higher is better); clean inputs "
            "unless a table says otherwise.",
            "",
        ]
    for name, group in (
        ("Reconstruction (Table 1 analogue)", RECONSTRUCTION_METRICS),
        ("Pose (Table 2 analogue)", POSE_METRICS),
        ("Physical plausibility", PHYSICS_METRICS),
    ):
        out += [f"## {name}, all samples", ""] + _all_bin_table(results, methods, group)
    ablation = [m for m in ablation_methods if m in results]
    if ablation:
        out += [
            "## Ablations (Table 4 analogue), all samples",
            "",
            "Trained variants are evaluated like `ours` (guidance as configured in their "
            "folder); `ours_no_guidance` is `ours` with guidance off; `ours_no_touch`, "
            "`ours_no_hand`, `ours_vision_only` are `ours` with touch, its hand stream, or "
            "both left out at test time.",
            "",
        ]
        out += _all_bin_table(results, ablation, ABLATION_METRICS)
    out += ["## By occlusion bin", ""]
    for key, label, up in TABLE_METRICS:
        out += [f"### {label} {_arrow(up)}", ""]
        header = ["method", *bin_names, ALL_BIN]
        rows = [
            [m] + [_fmt(results[m][b].get(key)) for b in [*bin_names, ALL_BIN]] for m in methods
        ]
        out += _table(header, rows) + [""]
    out += ["### Valid rate (and samples × seeds)", ""]
    rows = [
        [m]
        + [
            f"{_fmt(results[m][b]['valid_rate'], 3)} ({results[m][b]['n_total']})"
            for b in [*bin_names, ALL_BIN]
        ]
        for m in methods
    ]
    out += _table(["method", *bin_names, ALL_BIN], rows) + [""]
    if robustness:
        out += ["## Robustness to input noise, all samples", ""]
        if cfg is not None:
            out += [
                "Settings: "
                + ", ".join(f"`{s.name}` ({s.kind}, {s.magnitude:g} {s.unit})" for s in cfg.noise)
                + ". The noise is applied to the inputs of every method (`eval/noise.py`); "
                "the ground truth, and the hand and contacts the physics metrics are "
                "measured against, stay clean.",
                "",
            ]
        out += robustness_tables(results, robustness)
    out += [
        "## Speed (median ms per stage, clean inputs, all samples)",
        "",
        "`total_ms`: the prediction (all stages but `metrics_ms`, the evaluation).",
        "",
    ]
    out += speed_table(results)
    if skipped:
        out += ["## Skipped methods", ""]
        out += [f"- `{m}`: {why}" for m, why in skipped.items()] + [""]
    return "\n".join(out)


def plot_metrics(results: dict, bin_names: Sequence[str], out_dir: Path) -> list[Path]:
    """One PNG per table metric: the metric against the occlusion bin, a line per method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    x = np.arange(len(bin_names))
    for key, label, up in TABLE_METRICS:
        fig, ax = plt.subplots(figsize=(5, 3.5))
        for m, per_bin in results.items():
            y = np.array(
                [np.nan if per_bin[b].get(key) is None else per_bin[b][key] for b in bin_names],
                dtype=float,
            )
            ax.plot(x, y, marker="o", label=m)
        ax.set_xticks(x, bin_names)
        ax.set_xlabel("occlusion bin")
        ax.set_ylabel(f"{label} ({'higher' if up else 'lower'} is better)")
        ax.grid(alpha=0.3)
        ax.legend()
        fig.tight_layout()
        path = out_dir / f"plot_{key}.png"
        fig.savefig(path, dpi=100)
        plt.close(fig)
        paths.append(path)
    return paths
