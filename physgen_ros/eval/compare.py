"""Paired comparison of two evaluation runs, view by view (issues 14 and 15).

Two runs of ``physgen eval`` on the same test views (one model against another, or a model
against the baseline) differ by far less than the views differ from each other, so their
means alone say little on 40 views. Here every clean record of method A in run A is paired
with the record of the same (sample, seed) of method B in run B; a pair counts where both
are valid. Per bin and over all bins, for each table metric: both means over the pairs, the
mean difference B − A, its standard error, a 95 % interval (normal approximation: the pairs
are independent views), and how many pairs B wins (lower is better except for
the metrics the tables mark ↑). A difference whose interval excludes zero is the
"beyond the per-view noise" of issue 15's quality check.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from physgen_ros.eval.report import ALL_BIN, TABLE_METRICS

HIGHER_IS_BETTER = {key for key, _, up in TABLE_METRICS if up}


def load_records(run: str | Path) -> list[dict]:
    """The records of an evaluation folder (``records.json``)."""
    path = Path(run) / "records.json"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: not an evaluation folder (run physgen eval first)")
    return json.loads(path.read_text())


def _clean(records: Sequence[dict], method: str) -> dict[tuple, dict]:
    return {(r["sample"], r["seed"]): r for r in records
            if r["method"] == method and r.get("noise") is None}


def paired(
    records_a: Sequence[dict],
    method_a: str,
    records_b: Sequence[dict],
    method_b: str,
    metrics: Sequence[str] | None = None,
) -> dict[str, Any]:
    """``{bin: {metric: {...}, "pairs": n, "views": m}}`` of B against A (module docstring)."""
    a, b = _clean(records_a, method_a), _clean(records_b, method_b)
    if not a or not b:
        missing = method_a if not a else method_b
        raise ValueError(f"no clean records of method {missing!r}")
    keys = sorted(set(a) & set(b))
    if not keys:
        raise ValueError("the two runs share no (sample, seed): not the same test views")
    metrics = list(metrics or [m for m, _, _ in TABLE_METRICS])
    bins = sorted({a[k]["bin"] for k in keys})
    out: dict[str, Any] = {}
    for bin_name in [*bins, ALL_BIN]:
        cell = [k for k in keys if bin_name == ALL_BIN or a[k]["bin"] == bin_name]
        both = [k for k in cell if a[k]["valid"] and b[k]["valid"]]
        entry: dict[str, Any] = {
            "views": len(cell),
            "pairs": len(both),
            "valid_a": sum(bool(a[k]["valid"]) for k in cell),
            "valid_b": sum(bool(b[k]["valid"]) for k in cell),
        }
        for m in metrics:
            pairs = [(a[k]["metrics"].get(m), b[k]["metrics"].get(m)) for k in both]
            pairs = [(x, y) for x, y in pairs if _finite(x) and _finite(y)]
            entry[m] = _stats(pairs, m in HIGHER_IS_BETTER)
        out[bin_name] = entry
    return out


def _finite(x: Any) -> bool:
    return isinstance(x, int | float) and math.isfinite(x)


def _stats(pairs: list[tuple[float, float]], higher_better: bool) -> dict[str, Any] | None:
    n = len(pairs)
    if n == 0:
        return None
    d = [y - x for x, y in pairs]
    mean_d = sum(d) / n
    se = math.sqrt(sum((v - mean_d) ** 2 for v in d) / (n - 1) / n) if n > 1 else float("nan")
    wins = sum((v > 0) if higher_better else (v < 0) for v in d)
    return {
        "a": sum(x for x, _ in pairs) / n,
        "b": sum(y for _, y in pairs) / n,
        "diff": mean_d,
        "se": se,
        "ci95": [mean_d - 1.96 * se, mean_d + 1.96 * se],
        "b_wins": wins,
        "n": n,
        # +1: B better beyond the per-view noise, −1: worse, 0: neither
        "verdict": _verdict(mean_d, se, higher_better),
    }


def _verdict(mean_d: float, se: float, higher_better: bool) -> int:
    if not math.isfinite(se) or abs(mean_d) <= 1.96 * se:
        return 0
    better = mean_d > 0 if higher_better else mean_d < 0
    return 1 if better else -1


def table(result: dict[str, Any], label_a: str, label_b: str,
          metrics: Sequence[str] = ("cd", "voxel_iou", "fscore", "contact_residual_mm",
                                    "interpenetration_cm3")) -> str:
    """Markdown: one row per bin, for each metric "A → B (±1.96 se, wins)"."""
    head = "| bin | pairs | " + " | ".join(metrics) + " |"
    rows = [f"{label_a} → {label_b}, paired per view (B − A ± 95 %; B's wins of the pairs; "
            "* beyond the per-view noise)", "", head,
            "| --- | --- | " + " | ".join("---" for _ in metrics) + " |"]
    for bin_name, entry in result.items():
        cells = []
        for m in metrics:
            s = entry.get(m)
            if s is None:
                cells.append("–")
                continue
            mark = "*" if s["verdict"] else ""
            cells.append(f"{s['a']:.4g} → {s['b']:.4g} ({s['diff']:+.3g} ± "
                         f"{1.96 * s['se']:.2g}, {s['b_wins']}/{s['n']}){mark}")
        rows.append(f"| {bin_name} | {entry['pairs']}/{entry['views']} | " + " | ".join(cells)
                    + " |")
    return "\n".join(rows) + "\n"
