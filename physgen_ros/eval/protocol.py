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
- ``ours_no_touch``, ``ours_no_hand``, ``ours_vision_only`` — the same model with touch, its
  hand stream, or both left out at test time (:data:`~physgen_ros.eval.config.INPUT_DROPS`);
- each entry of ``variants`` (ablations as trained checkpoints, e.g. ``vision_only``) — its
  own Stage A folder, evaluated like ``ours`` (guidance as configured in that folder) with
  the inputs its model was trained without left out as well
  (:func:`~physgen_ros.eval.predict.trained_without`: a no-touch model gets no touch). A
  folder that does not exist is skipped, the reason recorded, like a model method without a
  model — unless every record it needs is already in the run (reused from a finished one,
  ``physgen eval --reuse``): then it is tabled from those records, so a variant's figures,
  kept in git, outlive its weights, which are not.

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
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from physgen_ros.data.catalog import rebuild_object
from physgen_ros.data.storage import ShardedDataset
from physgen_ros.eval.aggregate import per_bin_spread
from physgen_ros.eval.config import (
    INPUT_DROPS,
    MODEL_METHODS,
    EvalConfig,
    occlusion_bin,
    split_view_method,
    view_method,
)
from physgen_ros.eval.metrics import evaluate_reconstruction, is_valid_mesh
from physgen_ros.eval.multiview import GraspViews, frame_observations, view_angles_deg
from physgen_ros.eval.noise import noise_rng, perturb_observation
from physgen_ros.eval.predict import (
    HandCache,
    Prediction,
    load_variants,
    physics_metrics,
    predict_baseline,
    predict_model,
    trained_without,
)
from physgen_ros.eval.qualitative import QualitativeRow, pick_spread
from physgen_ros.eval.records import RecordLog, new_record, write_outputs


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


def _recorded_variants(
    cfg: EvalConfig, skipped: Mapping[str, str], records: Mapping[tuple, dict],
    indices: list[int],
) -> list[str]:
    """The skipped variants (no folder) of which ``records`` already holds every record this
    run would compute: each sample of ``indices`` × seed × number of views, clean and under
    each noise setting it runs under."""
    specs = [None, *(n.name for n in cfg.noise)]
    out = []
    for name in cfg.variants:
        if name not in skipped or not indices:
            continue
        noisy = cfg.noise_methods is None or name in cfg.noise_methods
        keys = [(i, view_method(name, n), seed, spec) for i in indices for seed in cfg.seeds
                for n in cfg.views for spec in (specs if noisy else [None])]
        if all(k in records for k in keys):
            out.append(name)
    return out


def _reused_drops(reuse: str | Path | None, names: list[str]) -> dict[str, list[str]]:
    """``dropped_inputs`` of the record-only variants ``names``, as the run they were reused
    from wrote them."""
    if reuse is None or not names:
        return {}
    old = json.loads((Path(reuse) / "meta.json").read_text()).get("dropped_inputs", {})
    return {n: old[n] for n in names if n in old}


def _predict(
    method: str,
    obs: Any,
    arrays: dict,
    meta: dict,
    seed: int,
    cfg: EvalConfig,
    runners: dict[str, tuple[Any, bool, tuple[str, ...]]],
    hands: HandCache,
    clean_cache: dict[str, Prediction] | None,
    frames: list,
) -> Prediction:
    """One method's prediction (``method`` fusing ``obs`` and ``frames``); ``clean_cache``
    keeps the clean baseline per number of views (None: noisy)."""
    if method != "baseline":
        model, guidance, drop = runners[method]
        return predict_model(obs, meta, model, seed, cfg.k, guidance, hands, frames, drop)
    name = view_method(method, 1 + len(frames))
    if clean_cache is None:
        return predict_baseline(obs, arrays, meta, hands, frames, cfg.depth_prior)
    if name not in clean_cache:
        clean_cache[name] = predict_baseline(obs, arrays, meta, hands, frames, cfg.depth_prior)
    return clean_cache[name]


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
    if pred.precision is not None:
        rec["precision"] = pred.precision
    return pred


def run_eval(
    cfg: EvalConfig,
    out_dir: str | Path,
    reconstructor: Any = None,
    progress: bool = False,
    variants: Mapping[str, Any] | None = None,
    shard: tuple[int, int] | None = None,
    mesh_folder: str | Path | None = None,
    reuse: str | Path | None = None,
) -> dict:
    """Evaluate ``cfg.methods`` and ``cfg.variants`` on ``cfg.test``, clean and under each
    ``cfg.noise`` setting, and write the outputs into ``out_dir``.

    ``reconstructor``: a :class:`~physgen_ros.inference.pipeline.Reconstructor` for the model
    methods; when None and ``cfg.checkpoint`` is set it is loaded from there; otherwise those
    methods are skipped (listed in ``skipped`` and in ``tables.md``), not failed. ``variants``:
    reconstructors for some of ``cfg.variants`` (tests), the others are loaded from their folders or
    skipped. ``mesh_folder``: where a mesh-folder test set's meshes are now, if they moved (their
    files and sha256 are checked before anything runs). ``reuse``: a finished evaluation folder
    whose records this config would compute the same way are taken, not recomputed
    (:func:`~physgen_ros.eval.records.reusable_records`).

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
        "ours": (reconstructor, True, ()),
        "ours_no_guidance": (reconstructor, False, ()),
        **{name: (reconstructor, True, drop) for name, drop in INPUT_DROPS.items()},
        **{name: (rec, True, trained_without(rec)) for name, rec in variant_models.items()},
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
    # records of interrupted or shard runs of this config, and those reused from another run
    done = RecordLog(out, cfg, shard, None if reuse is None else Path(reuse))
    if shard is not None:
        rest = [i for i in indices if i not in shown]
        indices, shown = rest[shard[0] :: shard[1]], []
    recorded = _recorded_variants(cfg, skipped_variants, done.records, indices)
    if recorded:
        for name in recorded:
            del skipped[name]
        if progress:
            print(f"[eval] {recorded} from the reused records alone (no folder)", flush=True)
        # the table order again, the record-only variants in their config places
        tabled = {v: None for v in cfg.variants if v in variant_models or v in recorded}
        methods = _available(cfg, reconstructor, tabled, {}, False)
    records: list[dict] = []
    from physgen_ros.data.samples import sample_observation

    grasp_views = GraspViews(ds)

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
        frames_of = {n_views: grasp_views.frames(idx, n_views) for n_views in cfg.views}
        angles = {n_views: view_angles_deg(meta, [ds.metadata(i) for i in f])
                  for n_views, f in frames_of.items()}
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
                for n_views in cfg.views:
                    frame_idx = frames_of[n_views]
                    frame_obs = None  # loaded once a method needs them
                    for method in run_methods:
                        name = view_method(method, n_views)
                        key = (idx, name, seed, None if spec is None else spec.name)
                        # qualitative rows rerun, but for a variant known by its records alone
                        if key in done.records and (idx not in rows or method in recorded):
                            records.append(done.records[key])
                            continue
                        if frame_obs is None:
                            frame_obs = frame_observations(ds, frame_idx, spec, seed)
                        predict = functools.partial(
                            _predict, method, obs, arrays, meta, seed, cfg, runners, hands,
                            clean_baseline if spec is None else None, frame_obs,
                        )
                        rec = new_record(idx, meta, b, name, seed, spec, draw, frame_idx,
                                      angles[n_views])
                        pred = _evaluate(predict, gt, true_contacts, seed, cfg.metric_kwargs, rec)
                        records.append(rec)
                        done.append(rec)
                        if idx in rows and spec is None and seed == cfg.seeds[0]:
                            rows[idx].predictions[name] = (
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
    results, per_object, robustness, files = write_outputs(
        out, cfg, methods, records, skipped, len(indices), rows, shown,
        {  # the inputs each model method left out (INPUT_DROPS, trained_without)
            "dropped_inputs": {**{m: runners[m][2] for m in methods
                                  if m in runners and runners[m][2]},
                               **_reused_drops(reuse, recorded)},
            "reused_from": None if reuse is None else str(reuse),
            # as resolved where each record was made (records of older code carry none)
            "precision": {m: sorted({r["precision"] for r in records
                                     if split_view_method(r["method"])[0] == m
                                     and r.get("precision")}) for m in methods
                          if m != "baseline"},
        },
    )
    return {
        "results": results,
        "per_object": per_object,
        "robustness": robustness,
        "skipped": skipped,
        "records": records,
        "config": cfg.to_dict(),
        "files": [str(p) for p in files],
    }
