"""The per-sample rows of an evaluation and the files it writes: ``records.partial*.jsonl``
while it runs (:class:`RecordLog`, so a run cut off resumes), then ``results.json``,
``per_object.json``, ``robustness.json``, ``records.json``, ``meta.json``, ``tables.md``, the
plots and the qualitative sheet (:func:`write_outputs`). The protocol that makes the rows is
``eval/protocol.py``.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from physgen_ros.eval.aggregate import aggregate, aggregate_per_object, jsonable
from physgen_ros.eval.config import INPUT_DROPS, EvalConfig, split_view_method, view_method
from physgen_ros.eval.noise import NoiseSpec
from physgen_ros.eval.qualitative import QualitativeRow, render_grid
from physgen_ros.eval.report import plot_metrics, render_per_object, render_tables
from physgen_ros.eval.views_report import render_views


class RecordLog:
    """``records.partial[.I-of-N].jsonl`` in the output folder: each record as it is made, so
    a run cut off (a session ends, a machine goes away) resumes where it stopped, and the
    records of shard runs (``shard=(I, N)``: parallel processes) are reused by the final,
    unsharded run. The first line of each file is the config; a folder holding another
    config's records is refused, not mixed."""

    def __init__(self, out: Path, cfg: EvalConfig, shard: tuple[int, int] | None = None,
                 reuse: Path | None = None) -> None:
        suffix = "" if shard is None else f".{shard[0]}-of-{shard[1]}"
        self.path = out / f"records.partial{suffix}.jsonl"
        self.records: dict[tuple, dict] = {}
        header = json.dumps({"config": jsonable(cfg.to_dict())})
        for path in sorted(out.glob("records.partial*.jsonl")):
            lines = path.read_text().splitlines()
            if lines and lines[0] != header:
                raise ValueError(
                    f"{path} holds the records of another eval config; use a new --out "
                    "folder or delete that file"
                )
            for line in lines[1:]:
                try:
                    r = json.loads(line)
                except json.JSONDecodeError:  # a line cut off by the interruption
                    continue
                self.records[_key(r)] = r
        text = self.path.read_text() if self.path.exists() else ""
        self._file = self.path.open("a")
        if not text:
            self._file.write(header + "\n")
        elif not text.endswith("\n"):
            self._file.write("\n")  # after a cut-off line
        self._file.flush()
        if reuse is not None:  # copied into this log, so a resumed run keeps them
            for r in reusable_records(cfg, reuse):
                if _key(r) not in self.records:
                    self.records[_key(r)] = r
                    self.append(r)

    def append(self, rec: dict) -> None:
        self._file.write(json.dumps(jsonable(rec)) + "\n")
        self._file.flush()

    def close(self) -> None:
        self._file.close()


def _key(r: dict) -> tuple:
    return (r["sample"], r["method"], r["seed"], r["noise"])


#: the config fields every record depends on (which views, how they are scored)
_SHARED = ("test", "max_samples", "sample_stride", "samples_per_bin", "seeds", "bins", "k",
           "metric_kwargs")


def reusable_records(cfg: EvalConfig, run: Path) -> list[dict]:
    """The records of the finished evaluation folder ``run`` that ``cfg`` would compute the
    same way: the same views and scoring (``_SHARED``), then per record the same method —
    the model methods only with the same ``checkpoint``, a variant only with the same
    folder, the baseline only with the same ``depth_prior`` — and, for a noisy record, the
    same noise setting. Adding a variant to a finished run then computes the variant alone
    (``physgen eval --reuse RUN``). Records carry no code version: reuse only the records of
    the same code (the caller's call; ``meta.json`` of the new run names the folder)."""
    meta_path, rec_path = Path(run) / "meta.json", Path(run) / "records.json"
    if not meta_path.is_file() or not rec_path.is_file():
        raise FileNotFoundError(f"{run}: not a finished evaluation folder (no meta.json or "
                                "records.json)")
    old = EvalConfig.from_dict(json.loads(meta_path.read_text())["config"])
    differ = [f for f in _SHARED if getattr(old, f) != getattr(cfg, f)]
    if differ:
        raise ValueError(f"{run} was evaluated with other {differ}: its records cannot be reused")
    methods = {view_method(m, n) for m in (*cfg.methods, *cfg.variants) for n in cfg.views}
    old_noise = {n.name: n for n in old.noise}
    new_noise = {n.name: n for n in cfg.noise}

    def same(r: dict) -> bool:
        base = split_view_method(r["method"])[0]
        if r["method"] not in methods:
            return False
        if r["noise"] is not None and (r["noise"] not in new_noise
                                       or old_noise.get(r["noise"]) != new_noise[r["noise"]]):
            return False
        if base in cfg.variants:
            return old.variants.get(base) == cfg.variants[base]
        if base == "baseline":
            return old.depth_prior == cfg.depth_prior
        return base in old.methods and old.checkpoint == cfg.checkpoint

    return [r for r in json.loads(rec_path.read_text()) if same(r)]


def new_record(
    idx: int, meta: dict, b: str, method: str, seed: int, spec: NoiseSpec | None, draw: Any,
    frames: list[int], angles: list[float],
) -> dict[str, Any]:
    """A fresh records.json row (invalid until ``protocol._evaluate`` fills it)."""
    return {
        "sample": idx,
        "object": meta["object"].get("instance_id"),
        "grasp": meta.get("grasp_index"),
        "view": meta.get("view_index"),
        "occlusion_ratio": float(meta["occlusion_ratio"]),
        "bin": b,
        "method": method,
        "seed": seed,
        "noise": None if spec is None else spec.name,
        "noise_draw": draw,
        "views": 1 + len(frames),
        "frame_samples": frames,
        "view_angles_deg": [round(a, 1) for a in angles],
        "valid": False,
        "metrics": {},
        "timings_ms": {},
        "error": None,
    }


def write_outputs(
    out: Path,
    cfg: EvalConfig,
    methods: list[str],
    records: list[dict],
    skipped: dict[str, str],
    samples: int,
    rows: dict[int, QualitativeRow],
    shown: list[int],
    extra_meta: Mapping[str, Any] | None = None,
) -> tuple[dict, dict, dict, list[Path]]:
    """Aggregate ``records`` of ``methods`` (each run at every ``cfg.views``) and write the
    run's files into ``out``; return (results, per_object, robustness, the files written).
    ``extra_meta``: more entries of ``meta.json`` (the inputs each method left out, the run
    records were reused from)."""
    base_methods = methods
    methods = [view_method(m, n) for m in base_methods for n in cfg.views]
    results = aggregate([r for r in records if r["noise"] is None], methods, cfg.bin_names)
    per_object = aggregate_per_object([r for r in records if r["noise"] is None], methods)
    noisy = [view_method(m, n) for m in base_methods for n in cfg.views
             if cfg.noise_methods is None or m in cfg.noise_methods]
    robustness = {
        spec.name: aggregate([r for r in records if r["noise"] == spec.name], noisy, cfg.bin_names)
        for spec in cfg.noise
    }
    # skipped methods are listed in meta.json and tables.md; results.json holds measured ones
    files = [out / "results.json", out / "per_object.json", out / "records.json",
             out / "meta.json", out / "tables.md"]
    (out / "results.json").write_text(json.dumps(jsonable(results), indent=2))
    (out / "per_object.json").write_text(json.dumps(jsonable(per_object), indent=2))
    if robustness:
        (out / "robustness.json").write_text(json.dumps(jsonable(robustness), indent=2))
        files.append(out / "robustness.json")
    (out / "records.json").write_text(json.dumps(jsonable(records), indent=1))
    (out / "meta.json").write_text(
        json.dumps(
            jsonable(
                {
                    "config": cfg.to_dict(),
                    "methods": methods,
                    "skipped": skipped,
                    "samples": samples,
                    "bins": cfg.bin_names,
                    "noise": [n.name for n in cfg.noise],
                    "qualitative_samples": sorted(rows),
                    **(extra_meta or {}),
                }
            ),
            indent=2,
        )
    )
    ablation = [m for m in ("ours", "ours_no_guidance", *INPUT_DROPS, *cfg.variants)
                if m in methods]
    (out / "tables.md").write_text(
        render_tables(results, cfg.bin_names, skipped, cfg, robustness, ablation)
        + render_views(results, records, cfg)
        + render_per_object(per_object)
    )
    files += plot_metrics(results, cfg.bin_names, out) if methods else []
    if rows:
        files.append(render_grid([rows[i] for i in shown], methods, out / "qualitative.png"))
    return results, per_object, robustness, files
