"""The evaluation's tables by number of fused views and by the angle between them
(``EvalConfig.views``; ``tables.md``).

- **By views**: every method's CD, Voxel-IoU and physics metrics over all bins for each
  number of frames it fused (``ours``, ``ours@3v``, ...), and per occlusion bin for CD and
  Voxel-IoU.
- **By angle**: the records of each multi-view method grouped by the largest angle between
  the reference viewpoint and a fused one (``view_angles_deg``), beside the same samples'
  single-view figure — how much a robot turning its wrist by tens of degrees gains, against
  the data engine's median 93°.
"""

from __future__ import annotations

import itertools
import math
from typing import Any

import numpy as np

from physgen_ros.eval.config import split_view_method, view_method
from physgen_ros.eval.report import ALL_BIN, _fmt, _table  # the tables.md formatting

VIEW_METRICS = (
    ("cd", "CD ↓"),
    ("voxel_iou", "Voxel-IoU ↑"),
    ("fscore", "F@0.02 ↑"),
    ("interpenetration_cm3", "Interp. [cm³] ↓"),
    ("contact_residual_mm", "Contact [mm] ↓"),
)
ANGLE_EDGES = (0.0, 30.0, 60.0, 90.0, 120.0, 180.01)


def _mean(values: list) -> float | None:
    vals = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    return float(np.mean(vals)) if vals else None


def render_views(results: dict, records: list[dict], cfg: Any) -> str:
    """The two tables (module docstring); empty when only one number of views ran."""
    if len(cfg.views) < 2:
        return ""
    bases = list(dict.fromkeys(split_view_method(m)[0] for m in results))
    lines = ["", "## By number of views (clean, all bins)", ""]
    rows = []
    for base in bases:
        for n in cfg.views:
            cell = results.get(view_method(base, n), {}).get(ALL_BIN)
            if cell is None:
                continue
            rows.append([base, str(n), *(_fmt(cell.get(k)) for k, _ in VIEW_METRICS),
                         f"{cell['n']}/{cell['n_total']}"])
    lines += _table(["method", "views", *(lab for _, lab in VIEW_METRICS), "valid"], rows)
    lines += ["", "Per occlusion bin (CD / Voxel-IoU):", ""]
    rows = []
    for base in bases:
        for n in cfg.views:
            m = results.get(view_method(base, n))
            if m is None:
                continue
            rows.append([base, str(n), *(
                f"{_fmt(m[b].get('cd'))} / {_fmt(m[b].get('voxel_iou'))}"
                for b in [*cfg.bin_names, ALL_BIN])])
    lines += _table(["method", "views", *cfg.bin_names, ALL_BIN], rows)
    lines += render_angles(records, cfg)
    return "\n".join(lines) + "\n"


def render_angles(records: list[dict], cfg: Any) -> list[str]:
    """Multi-view Voxel-IoU and CD by the largest fused angle, beside one view's."""
    clean = [r for r in records if r["noise"] is None and r["valid"]]
    single = {(r["sample"], split_view_method(r["method"])[0], r["seed"]): r
              for r in clean if r.get("views", 1) == 1}
    lines = ["", "By the largest angle between the reference and a fused viewpoint (clean; "
             "Voxel-IoU / CD, the same samples with one view in brackets):", ""]
    rows = []
    for n in cfg.views:
        if n == 1:
            continue
        multi = [r for r in clean if r.get("views") == n]
        for base in dict.fromkeys(split_view_method(r["method"])[0] for r in multi):
            cells = []
            for lo, hi in itertools.pairwise(ANGLE_EDGES):
                group = [r for r in multi if split_view_method(r["method"])[0] == base
                         and lo <= max(r["view_angles_deg"], default=0.0) < hi]
                pairs = [(r, single.get((r["sample"], base, r["seed"]))) for r in group]
                one = [s for _, s in pairs if s is not None]
                if not group:
                    cells.append("–")
                    continue
                cells.append(
                    f"{_fmt(_mean([r['metrics'].get('voxel_iou') for r in group]))} / "
                    f"{_fmt(_mean([r['metrics'].get('cd') for r in group]))} "
                    f"({_fmt(_mean([s['metrics'].get('voxel_iou') for s in one]))} / "
                    f"{_fmt(_mean([s['metrics'].get('cd') for s in one]))}) n={len(group)}"
                )
            rows.append([base, str(n), *cells])
    header = ["method", "views", *(f"{lo:.0f}–{min(hi, 180):.0f}°"
                                   for lo, hi in itertools.pairwise(ANGLE_EDGES))]
    return lines + _table(header, rows)
