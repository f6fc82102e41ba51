"""The evaluation protocol of issue 8: methods × test samples × seeds (× input noise) → tables.

For each grasp sample of a test dataset and each method a mesh is produced in the camera
frame and compared with the ground-truth mesh at its true pose (``camera_T_object``):

- ``baseline`` — :func:`~physgen_ros.eval.baseline.geometric_baseline` on the sample's own
  grid placement, the observation's masks, contacts and ``camera_T_root`` (fingertips), and
  the stored hand SDF (re-posed under hand-eye noise). No learning: on clean inputs it is
  deterministic, so the seeds only change the metrics' surface sampling;
- ``ours`` — :meth:`Reconstructor.reconstruct` on the sample as the live path sees it
  (:func:`~physgen_ros.data.samples.sample_observation`), guidance as configured;
- ``ours_no_guidance`` — the same with physics guidance disabled;
- each entry of ``variants`` (ablations as trained checkpoints, e.g. ``vision_only``) — its
  own Stage A folder, evaluated like ``ours`` (guidance as configured in that folder). A
  folder that does not exist is skipped, the reason recorded, like a model method without a
  model.

Metrics: :func:`~physgen_ros.eval.metrics.evaluate_reconstruction` (normalised units, see its
module), interpenetration volume [cm³] against the *true* hand (the sample's joints and
``camera_T_root`` posed on the method's grid) and the mean contact residual [mm] at the
*true* contacts inside the method's grid. On clean inputs without hand-pose refinement this is
the method's own hand and contacts; under noise it keeps a method from being scored against
the hand it wrongly believed in. An invalid prediction (no surface, ``ValueError``) is
recorded as invalid and left out of the means — the paper considers "only valid output
meshes" — and each cell reports its valid rate.

Input noise (``noise``, :mod:`physgen_ros.eval.noise`): every setting reruns every method on
perturbed inputs (the same draw for all methods, seeded by sample and seed); those rows carry
the setting's name and go to ``robustness.json`` and the robustness table, the clean rows to
``results.json`` and all other tables.

Results are stratified by occlusion (``meta["occlusion_ratio"]``) into K equal-width bins
over [0, 1] (B1…BK, the last one closed) and "All", averaged over samples and seeds.

Outputs of :func:`run_eval` in ``out_dir``: ``results.json`` (method → bin → metric, with
mean and median ms per stage), ``robustness.json`` (noise → method → bin → metric, when there
is noise), ``meta.json`` (config, skipped methods, counts), ``records.json`` (one row per
sample, noise setting, method and seed), ``tables.md``, ``plot_<metric>.png`` and
``qualitative.png`` (:mod:`physgen_ros.eval.qualitative`).
"""

from __future__ import annotations

import functools
import json
import math
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from physgen_ros.data.catalog import rebuild_object
from physgen_ros.data.storage import ShardedDataset
from physgen_ros.eval.metrics import (
    evaluate_reconstruction,
    is_valid_mesh,
)
from physgen_ros.eval.noise import NoiseSpec, noise_rng, perturb_observation
from physgen_ros.eval.predict import (
    HandCache,
    Prediction,
    load_variants,
    physics_metrics,
    predict_baseline,
    predict_model,
)
from physgen_ros.eval.qualitative import QualitativeRow, pick_spread, render_grid
from physgen_ros.eval.report import (
    ALL_BIN,
    PHYSICS_METRICS,
    POSE_METRICS,
    RECONSTRUCTION_METRICS,
    TABLE_METRICS,
    plot_metrics,
    render_per_object,
    render_tables,
)

METHODS = ("ours", "ours_no_guidance", "baseline")
MODEL_METHODS = frozenset({"ours", "ours_no_guidance"})
__all__ = [
    "ALL_BIN",
    "METHODS",
    "MODEL_METHODS",
    "PHYSICS_METRICS",
    "POSE_METRICS",
    "RECONSTRUCTION_METRICS",
    "TABLE_METRICS",
    "EvalConfig",
    "aggregate",
    "load_variants",
    "occlusion_bin",
    "per_bin_spread",
    "render_tables",
    "run_eval",
]


@dataclass(frozen=True)
class EvalConfig:
    """One evaluation run.

    test : dataset folder (``ShardedDataset``) of grasp samples; max_samples : first N grasp
    samples (None: all); seeds : one prediction per seed and sample; methods : among
    :data:`METHODS`; checkpoint : Stage A folder for ``Reconstructor.from_checkpoint`` (None:
    model methods need a reconstructor passed to :func:`run_eval`, else they are skipped);
    bins : K equal-width occlusion bins over [0, 1]; k : best-of-K of the model methods;
    variants : method name → Stage A folder, each evaluated like ``ours``; noise : input noise
    settings (:class:`~physgen_ros.eval.noise.NoiseSpec` or ``{name, kind, magnitude}``);
    qualitative : rows of ``qualitative.png`` (0: none); sample_stride : every n-th grasp
    sample of ``test`` (applied before ``max_samples``: views of every grasp, spread over the
    folder); samples_per_bin : at most this many samples per occlusion bin, evenly spread
    over each bin's samples in folder order (None: all) — the held-out views are mostly
    lightly occluded, so a budget spent evenly over the folder leaves B4/B5 nearly empty;
    noise_methods : the methods rerun under each noise setting (None: all).
    """

    test: str
    max_samples: int | None = None
    sample_stride: int = 1
    samples_per_bin: int | None = None
    noise_methods: tuple[str, ...] | None = None
    seeds: tuple[int, ...] = (42,)
    methods: tuple[str, ...] = METHODS
    checkpoint: str | None = None
    bins: int = 5
    k: int = 1
    variants: dict[str, str] = field(default_factory=dict)
    noise: tuple[NoiseSpec, ...] = ()
    qualitative: int = 6
    metric_kwargs: dict = field(default_factory=dict)  # evaluate_reconstruction counts (tests)

    def __post_init__(self) -> None:
        object.__setattr__(self, "test", str(self.test))
        object.__setattr__(self, "seeds", tuple(int(s) for s in self.seeds))
        object.__setattr__(self, "methods", tuple(str(m) for m in self.methods))
        if self.checkpoint is not None:
            object.__setattr__(self, "checkpoint", str(self.checkpoint))
        if self.noise_methods is not None:
            object.__setattr__(self, "noise_methods", tuple(str(m) for m in self.noise_methods))
            unknown = [m for m in self.noise_methods if m not in (*self.methods, *self.variants)]
            if unknown:
                raise ValueError(f"noise_methods {unknown} are not among the methods or variants")
        if self.samples_per_bin is not None and self.samples_per_bin < 1:
            raise ValueError(f"samples_per_bin must be ≥ 1 or None, got {self.samples_per_bin}")
        if self.sample_stride < 1:
            raise ValueError(f"sample_stride must be ≥ 1, got {self.sample_stride}")
        if not isinstance(self.variants, Mapping):
            raise ValueError(f"variants must map method names to folders, got {self.variants!r}")
        object.__setattr__(self, "variants", {str(k): str(v) for k, v in self.variants.items()})
        object.__setattr__(
            self,
            "noise",
            tuple(
                n if isinstance(n, NoiseSpec) else NoiseSpec.from_dict(dict(n)) for n in self.noise
            ),
        )
        unknown = [m for m in self.methods if m not in METHODS]
        if unknown:
            raise ValueError(f"unknown methods {unknown}; choose from {list(METHODS)}")
        if not self.methods and not self.variants:
            raise ValueError("methods must not be empty")
        if len(set(self.methods)) != len(self.methods):
            raise ValueError(f"methods are repeated: {list(self.methods)}")
        clash = [v for v in self.variants if v in METHODS or not v]
        if clash:
            raise ValueError(f"variant names must be new method names, got {clash}")
        names = [n.name for n in self.noise]
        if len(set(names)) != len(names):
            raise ValueError(f"noise names are repeated: {names}")
        if not self.seeds:
            raise ValueError("seeds must not be empty")
        if self.bins < 1:
            raise ValueError(f"bins must be ≥ 1, got {self.bins}")
        if self.k < 1:
            raise ValueError(f"k must be ≥ 1, got {self.k}")
        if self.max_samples is not None and self.max_samples < 1:
            raise ValueError(f"max_samples must be ≥ 1 or None, got {self.max_samples}")
        if self.qualitative < 0:
            raise ValueError(f"qualitative must be ≥ 0, got {self.qualitative}")

    @classmethod
    def from_dict(cls, data: dict) -> EvalConfig:
        unknown = set(data) - {f for f in cls.__dataclass_fields__}
        if unknown:
            raise ValueError(f"unknown EvalConfig keys: {sorted(unknown)}")
        return cls(**data)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["seeds"], d["methods"] = list(self.seeds), list(self.methods)
        d["noise"] = [asdict(n) for n in self.noise]
        if self.noise_methods is not None:
            d["noise_methods"] = list(self.noise_methods)
        return d

    @property
    def bin_names(self) -> list[str]:
        return [f"B{i + 1}" for i in range(self.bins)]


def occlusion_bin(ratio: float, bins: int = 5) -> str:
    """``"B1"``…``"BK"`` of an occlusion ratio in [0, 1] (equal width, 1.0 falls in BK)."""
    r = float(ratio)
    if not (0.0 <= r <= 1.0):
        raise ValueError(f"occlusion ratio must be in [0, 1], got {r}")
    return f"B{min(int(r * bins), bins - 1) + 1}"


# ------------------------------------------------------------------ aggregation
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


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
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


# -------------------------------------------------------------------------- run
class _Progress:
    """``records.partial[.I-of-N].jsonl`` in the output folder: each record as it is made, so
    a run cut off (a session ends, a machine goes away) resumes where it stopped, and the
    records of shard runs (``shard=(I, N)``: parallel processes) are reused by the final,
    unsharded run. The first line of each file is the config; a folder holding another
    config's records is refused, not mixed."""

    def __init__(self, out: Path, cfg: EvalConfig, shard: tuple[int, int] | None = None) -> None:
        suffix = "" if shard is None else f".{shard[0]}-of-{shard[1]}"
        self.path = out / f"records.partial{suffix}.jsonl"
        self.records: dict[tuple, dict] = {}
        header = json.dumps({"config": _jsonable(cfg.to_dict())})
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
                self.records[(r["sample"], r["method"], r["seed"], r["noise"])] = r
        text = self.path.read_text() if self.path.exists() else ""
        self._file = self.path.open("a")
        if not text:
            self._file.write(header + "\n")
        elif not text.endswith("\n"):
            self._file.write("\n")  # after a cut-off line
        self._file.flush()

    def append(self, rec: dict) -> None:
        self._file.write(json.dumps(_jsonable(rec)) + "\n")
        self._file.flush()

    def close(self) -> None:
        self._file.close()


def _available(
    cfg: EvalConfig,
    reconstructor: Any,
    variants: dict[str, Any],
    skipped: dict[str, str],
    progress: bool,
) -> list[str]:
    """The methods to run in table order: model methods, variants, baseline."""
    methods = []
    for m in cfg.methods:
        if m in MODEL_METHODS and reconstructor is None:
            skipped[m] = "needs a trained model: no reconstructor and no checkpoint given"
            if progress:
                print(f"[eval] skipping {m!r}: {skipped[m]}", flush=True)
        elif m != "baseline":
            methods.append(m)
    methods += list(variants)
    return methods + (["baseline"] if "baseline" in cfg.methods else [])


def _record(
    idx: int, meta: dict, b: str, method: str, seed: int, spec: NoiseSpec | None, draw: Any
) -> dict[str, Any]:
    """A fresh records.json row (invalid until :func:`_evaluate` fills it)."""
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
        "valid": False,
        "metrics": {},
        "timings_ms": {},
        "error": None,
    }


def _predict(
    method: str,
    obs: Any,
    arrays: dict,
    meta: dict,
    seed: int,
    k: int,
    runners: dict[str, tuple[Any, bool]],
    hands: HandCache,
    clean_cache: dict[str, Prediction] | None,
) -> Prediction:
    """One method's prediction; ``clean_cache`` keeps the clean baseline (None: noisy)."""
    if method != "baseline":
        model, guidance = runners[method]
        return predict_model(obs, meta, model, seed, k, guidance, hands)
    if clean_cache is None:
        return predict_baseline(obs, arrays, meta, hands)
    if method not in clean_cache:
        clean_cache[method] = predict_baseline(obs, arrays, meta, hands)
    return clean_cache[method]


def _evaluate(
    predict: Any, gt: Any, contacts: np.ndarray, seed: int, metric_kwargs: dict, rec: dict
) -> Prediction | None:
    """Run ``predict()`` and score it into ``rec``; None when the prediction is invalid."""
    try:
        pred = predict()
        if not is_valid_mesh(pred.vertices, pred.faces):
            raise ValueError("the predicted mesh is empty or degenerate")
        t0 = time.perf_counter()
        metrics = evaluate_reconstruction(
            pred.vertices, pred.faces, gt.vertices, gt.faces, seed=seed, **metric_kwargs
        )
        metrics.update(physics_metrics(pred, contacts))
    except ValueError as exc:
        rec["error"] = str(exc)
        return None
    rec["timings_ms"] = {
        **pred.timings_ms,
        "total_ms": sum(pred.timings_ms.values()),
        "metrics_ms": (time.perf_counter() - t0) * 1e3,
    }
    rec["metrics"], rec["valid"] = metrics, True
    return pred


def run_eval(
    cfg: EvalConfig,
    out_dir: str | Path,
    reconstructor: Any = None,
    progress: bool = False,
    variants: Mapping[str, Any] | None = None,
    shard: tuple[int, int] | None = None,
    mesh_folder: str | Path | None = None,
) -> dict:
    """Evaluate ``cfg.methods`` and ``cfg.variants`` on ``cfg.test``, clean and under each
    ``cfg.noise`` setting, and write the outputs into ``out_dir``.

    ``reconstructor``: a :class:`~physgen_ros.inference.pipeline.Reconstructor` for the model
    methods; when None and ``cfg.checkpoint`` is set it is loaded from there; otherwise those
    methods are skipped (listed in ``skipped`` and in ``tables.md``), not failed. ``variants``:
    reconstructors for some of ``cfg.variants`` (tests), the others are loaded from their folders or
    skipped. ``mesh_folder``: where a mesh-folder test set's meshes are now, if they moved (their
    files and sha256 are checked before anything runs).

    Returns ``{"results": method → bin → metric, "robustness": noise → method → bin → metric,
    "skipped": method → reason, "records": [...], "config": ..., "files": [...]}``.

    ``shard=(I, N)`` (0 ≤ I < N): compute only every N-th sample from the I-th, leaving out
    the qualitative ones, into ``records.partial.I-of-N.jsonl``, and write nothing else
    (returns ``{"records": [...], "files": []}``); N such processes in parallel, then one
    unsharded run in the same folder reuses their records and writes the outputs.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    skipped: dict[str, str] = {}
    if reconstructor is None and cfg.checkpoint is not None and MODEL_METHODS & set(cfg.methods):
        from physgen_ros.inference.pipeline import Reconstructor

        reconstructor = Reconstructor.from_checkpoint(cfg.checkpoint)
    variant_models, skipped_variants = load_variants(cfg, variants, progress)
    methods = _available(cfg, reconstructor, variant_models, skipped, progress)
    skipped.update(skipped_variants)
    runners = {
        "ours": (reconstructor, True),
        "ours_no_guidance": (reconstructor, False),
        **{name: (rec, True) for name, rec in variant_models.items()},
    }

    ds = ShardedDataset(cfg.test)
    indices = [i for i in range(len(ds)) if ds.metadata(i).get("kind") == "grasp"]
    if not indices:
        raise ValueError(f"{cfg.test} has no grasp samples")
    indices = indices[:: cfg.sample_stride]
    if cfg.samples_per_bin is not None:
        indices = per_bin_spread(
            [(i, float(ds.metadata(i)["occlusion_ratio"])) for i in indices],
            cfg.bins,
            cfg.samples_per_bin,
        )
    if cfg.max_samples is not None:
        indices = indices[: cfg.max_samples]
    shown = pick_spread(
        [(i, float(ds.metadata(i)["occlusion_ratio"])) for i in indices],
        cfg.bins,
        cfg.qualitative if methods else 0,
        groups={i: ds.metadata(i)["object"].get("instance_id") for i in indices},
    )
    rows: dict[int, QualitativeRow] = {}
    hands = HandCache(reconstructor)
    if shard is not None and not (0 <= shard[0] < shard[1]):
        raise ValueError(f"shard must be (I, N) with 0 ≤ I < N, got {shard}")
    done = _Progress(out, cfg, shard)  # records of interrupted or shard runs, same config
    if shard is not None:
        rest = [i for i in indices if i not in shown]
        indices, shown = rest[shard[0] :: shard[1]], []
    records: list[dict] = []
    from physgen_ros.data.samples import sample_observation

    # every ground truth first: a missing or changed mesh file fails before any model runs
    ground_truth = {}
    for idx in indices:
        obj_meta = ds.metadata(idx)["object"]
        if obj_meta["instance_id"] not in ground_truth:
            ground_truth[obj_meta["instance_id"]] = rebuild_object(obj_meta, mesh_folder).mesh

    for n, idx in enumerate(indices):
        arrays, meta = ds[idx]
        ratio = float(meta["occlusion_ratio"])
        b = occlusion_bin(ratio, cfg.bins)
        gt = ground_truth[meta["object"]["instance_id"]].copy()
        gt.apply_transform(np.asarray(meta["camera_T_object"]))
        clean_obs = sample_observation(arrays, meta)
        true_contacts = np.asarray(arrays["contact_points"], dtype=np.float64).reshape(-1, 3)
        if idx in shown:
            rows[idx] = QualitativeRow(
                idx,
                ratio,
                arrays["rgb"],
                clean_obs.object_mask,
                clean_obs.intrinsics,
                (gt.vertices, gt.faces),
            )
        clean_baseline: dict[str, Prediction] = {}  # deterministic on clean inputs
        for spec in (None, *cfg.noise):
            run_methods = (
                methods
                if spec is None or cfg.noise_methods is None
                else [m for m in methods if m in cfg.noise_methods]
            )
            for seed in cfg.seeds:
                obs, draw = (
                    (clean_obs, None)
                    if spec is None
                    else perturb_observation(clean_obs, spec, noise_rng(spec, idx, seed))
                )
                for method in run_methods:
                    key = (idx, method, seed, None if spec is None else spec.name)
                    if idx not in rows and key in done.records:  # qualitative rows: rerun
                        records.append(done.records[key])
                        continue
                    predict = functools.partial(
                        _predict,
                        method,
                        obs,
                        arrays,
                        meta,
                        seed,
                        cfg.k,
                        runners,
                        hands,
                        clean_baseline if spec is None else None,
                    )
                    rec = _record(idx, meta, b, method, seed, spec, draw)
                    pred = _evaluate(predict, gt, true_contacts, seed, cfg.metric_kwargs, rec)
                    records.append(rec)
                    done.append(rec)
                    if idx in rows and spec is None and seed == cfg.seeds[0]:
                        rows[idx].predictions[method] = (
                            None if pred is None else (pred.vertices, pred.faces)
                        )
            if progress:
                print(
                    f"[eval] {n + 1}/{len(indices)} sample {idx} "
                    f"{'clean' if spec is None else spec.name}",
                    flush=True,
                )

    done.close()
    if shard is not None:
        return {"records": records, "files": []}
    results = aggregate([r for r in records if r["noise"] is None], methods, cfg.bin_names)
    per_object = aggregate_per_object([r for r in records if r["noise"] is None], methods)
    noisy = [m for m in methods if cfg.noise_methods is None or m in cfg.noise_methods]
    robustness = {
        spec.name: aggregate([r for r in records if r["noise"] == spec.name], noisy, cfg.bin_names)
        for spec in cfg.noise
    }
    # skipped methods are listed in meta.json and tables.md; results.json holds measured ones
    files = [out / "results.json", out / "per_object.json", out / "records.json",
             out / "meta.json", out / "tables.md"]
    (out / "results.json").write_text(json.dumps(_jsonable(results), indent=2))
    (out / "per_object.json").write_text(json.dumps(_jsonable(per_object), indent=2))
    if robustness:
        (out / "robustness.json").write_text(json.dumps(_jsonable(robustness), indent=2))
        files.append(out / "robustness.json")
    (out / "records.json").write_text(json.dumps(_jsonable(records), indent=1))
    (out / "meta.json").write_text(
        json.dumps(
            _jsonable(
                {
                    "config": cfg.to_dict(),
                    "methods": methods,
                    "skipped": skipped,
                    "samples": len(indices),
                    "bins": cfg.bin_names,
                    "noise": [n.name for n in cfg.noise],
                    "qualitative_samples": sorted(rows),
                }
            ),
            indent=2,
        )
    )
    ablation = [m for m in ("ours", "ours_no_guidance", *cfg.variants) if m in methods]
    (out / "tables.md").write_text(
        render_tables(results, cfg.bin_names, skipped, cfg, robustness, ablation)
        + render_per_object(per_object)
    )
    files += plot_metrics(results, cfg.bin_names, out) if methods else []
    if rows:
        files.append(render_grid([rows[i] for i in shown], methods, out / "qualitative.png"))
    return {
        "results": results,
        "per_object": per_object,
        "robustness": robustness,
        "skipped": skipped,
        "records": records,
        "config": cfg.to_dict(),
        "files": [str(p) for p in files],
    }
