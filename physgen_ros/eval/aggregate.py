"""Records → tables: means (and median timings) per method and occlusion bin or per object,
over the valid records of each cell; the JSON form of results; spreading a budget of samples
evenly over the occlusion bins.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from physgen_ros.eval.config import occlusion_bin
from physgen_ros.eval.report import ALL_BIN, TABLE_METRICS


def _finite(values: Iterable[float]) -> list[float]:
    return [float(x) for x in values if x is not None and math.isfinite(float(x))]


def _finite_mean(values: Iterable[float]) -> float | None:
    v = _finite(values)
    return float(np.mean(v)) if v else None


def _finite_median(values: Iterable[float]) -> float | None:
    v = _finite(values)
    return float(np.median(v)) if v else None


def aggregate(records: Sequence[dict], methods: Sequence[str], bin_names: Sequence[str]) -> dict:
    """results[method][bin][metric]: means over the valid records of each cell, plus ``n``
    (valid), ``n_total``, ``valid_rate``, ``timings_ms`` (mean per stage) and
    ``timings_median_ms`` (median per stage). Pass the records of one noise setting."""
    results: dict[str, dict] = {}
    for method in methods:
        rows = [r for r in records if r["method"] == method]
        per_bin: dict[str, dict] = {}
        for b in [*bin_names, ALL_BIN]:
            cell = rows if b == ALL_BIN else [r for r in rows if r["bin"] == b]
            valid = [r for r in cell if r["valid"]]
            keys = sorted({k for r in valid for k in r["metrics"]})
            stages = sorted({k for r in valid for k in r["timings_ms"]})
            entry: dict[str, Any] = {
                k: _finite_mean(r["metrics"].get(k) for r in valid) for k in keys
            }
            if not keys:
                entry.update({k: None for k, _, _ in TABLE_METRICS})
            entry["n"] = len(valid)
            entry["n_total"] = len(cell)
            entry["valid_rate"] = len(valid) / len(cell) if cell else None
            entry["timings_ms"] = {
                s: _finite_mean(r["timings_ms"].get(s) for r in valid) for s in stages
            }
            entry["timings_median_ms"] = {
                s: _finite_median(r["timings_ms"].get(s) for r in valid) for s in stages
            }
            per_bin[b] = entry
        results[method] = per_bin
    return results


def aggregate_per_object(records: Sequence[dict], methods: Sequence[str]) -> dict:
    """results[method][object][metric]: :func:`aggregate`'s cells per object instead of per
    occlusion bin (which of a user's objects fail)."""
    objects = sorted({str(r["object"]) for r in records})
    by_object = aggregate([{**r, "bin": str(r["object"])} for r in records], methods, objects)
    return {m: {o: cells[o] for o in objects} for m, cells in by_object.items()}


def jsonable(obj: Any) -> Any:
    """``obj`` with numpy scalars as Python numbers and non-finite floats as None (JSON)."""
    if isinstance(obj, dict):
        return {k: jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [jsonable(v) for v in obj]
    if isinstance(obj, float | np.floating):
        return float(obj) if math.isfinite(float(obj)) else None
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def per_bin_spread(ratios: Sequence[tuple[int, float]], bins: int, n: int) -> list[int]:
    """Up to ``n`` sample indices per occlusion bin, evenly spaced within each bin's samples
    (in the given order), returned in that order."""
    by_bin: dict[str, list[int]] = {}
    for i, r in ratios:
        by_bin.setdefault(occlusion_bin(r, bins), []).append(i)
    keep: set[int] = set()
    for members in by_bin.values():
        picks = np.rint(np.linspace(0, len(members) - 1, min(n, len(members)))).astype(int)
        keep.update(members[p] for p in picks)
    return [i for i, _ in ratios if i in keep]
