"""The evaluation protocol end to end on a tiny grasp set: the baseline alone, then with tiny
untrained models as ours / ours_no_guidance / a variant, input noise, the qualitative grid."""

import json
import math
from dataclasses import replace

import pytest
import torch
import yaml
from blob_model import blob_reconstructor
from PIL import Image

from physgen_ros.data.generate import GenerateConfig, generate
from physgen_ros.data.grasps import GraspConfig
from physgen_ros.data.samples import SampleConfig
from physgen_ros.data.storage import ShardedDataset
from physgen_ros.eval.aggregate import aggregate, per_bin_spread
from physgen_ros.eval.config import METHODS, EvalConfig, occlusion_bin
from physgen_ros.eval.predict import load_variants
from physgen_ros.eval.protocol import run_eval
from physgen_ros.eval.qualitative import CELL_PX, pick_spread
from physgen_ros.eval.report import TABLE_METRICS
from physgen_ros.models.checkpoint import save_checkpoint
from physgen_ros.models.flow import FlowTransformer
from physgen_ros.models.flow_config import flow_tiny, with_ablation
from physgen_ros.models.vae import StructureVAE, vae_tiny
from physgen_ros.resources import config_path

GRASP = GenerateConfig(
    kind="grasp",
    objects=1,
    views=2,
    grasps_per_object=1,
    seed=1,
    sample=SampleConfig(volume_resolution=48, image_width=160, image_height=120),
    grasp=GraspConfig(candidates=12, steps=120),
)


@pytest.fixture(scope="module")
def grasp_dir(tmp_path_factory):
    torch.set_num_threads(1)
    out = tmp_path_factory.mktemp("eval_grasp")
    assert generate(GRASP, out, workers=1, progress=False)["samples_written"] == 2
    return out


def test_occlusion_bins():
    assert [occlusion_bin(r) for r in (0.0, 0.19, 0.2, 0.5, 0.99, 1.0)] == [
        "B1",
        "B1",
        "B2",
        "B3",
        "B5",
        "B5",
    ]
    with pytest.raises(ValueError):
        occlusion_bin(1.5)
    with pytest.raises(ValueError, match="unknown methods"):
        EvalConfig(test="x", methods=("oracle",))


def test_invalid_records_are_excluded_from_means():
    recs = [
        {
            "method": "baseline",
            "bin": "B1",
            "valid": True,
            "metrics": {"cd": 1.0},
            "timings_ms": {"a_ms": 2.0},
        },
        {"method": "baseline", "bin": "B1", "valid": False, "metrics": {}, "timings_ms": {}},
    ]
    res = aggregate(recs, ["baseline"], ["B1", "B2"])["baseline"]
    assert res["B1"]["cd"] == 1.0 and res["B1"]["valid_rate"] == 0.5
    assert res["All"]["n"] == 1 and res["All"]["n_total"] == 2
    assert res["B2"]["n_total"] == 0 and res["B2"]["cd"] is None


def test_run_eval_baseline(grasp_dir, tmp_path):
    torch.set_num_threads(1)
    cfg = EvalConfig(test=str(grasp_dir), seeds=(0,), methods=("baseline", "ours"))
    out = run_eval(cfg, tmp_path)
    # the model method is skipped with a reason, not crashed
    assert "ours" in out["skipped"] and "reconstructor" in out["skipped"]["ours"]
    results = json.loads((tmp_path / "results.json").read_text())
    assert set(results) == {"baseline"}
    ds = ShardedDataset(grasp_dir)
    bins = {occlusion_bin(ds.metadata(i)["occlusion_ratio"]) for i in range(len(ds))}
    base = results["baseline"]
    assert {"All", *bins} <= set(base)
    for b in ["All", *bins]:
        assert base[b]["n"] >= 1 and base[b]["valid_rate"] == 1.0
        for key, _, _ in TABLE_METRICS:
            assert base[b][key] is not None and math.isfinite(base[b][key]), (b, key)
    assert base["All"]["n_total"] == len(ds)
    assert base["All"]["timings_ms"]["baseline_ms"] > 0
    tables = (tmp_path / "tables.md").read_text()
    for label in (
        "CD",
        "NC",
        "F@0.02",
        "Voxel-IoU",
        "EMD",
        "3D IoU",
        "ICP-Rot",
        "ADD-S@0.1",
        "Interpenetration",
        "Contact residual",
        "ours",
    ):
        assert label in tables
    for key, _, _ in TABLE_METRICS:
        assert (tmp_path / f"plot_{key}.png").stat().st_size > 0
    meta = json.loads((tmp_path / "meta.json").read_text())
    assert meta["skipped"] == out["skipped"] and meta["samples"] == len(ds)


# ------------------------------------------------- variants, noise, qualitative, speed
QUICK_METRICS = {"n_surface_points": 2000, "n_emd_points": 256, "n_icp_points": 500}
NOISE = (
    {"name": "tactile_3mm", "kind": "tactile", "magnitude": 0.003},
    {"name": "hand_eye_5mm", "kind": "hand_eye", "magnitude": 0.005},
    {"name": "mask_2px", "kind": "mask", "magnitude": 2},
)


def test_variants_are_loaded_from_their_folders_or_skipped(tmp_path):
    folder = tmp_path / "stage_a_vision_only"
    save_checkpoint(folder / "vae", StructureVAE(vae_tiny()))
    save_checkpoint(folder / "flow", FlowTransformer(flow_tiny()))
    (folder / "stage_a.json").write_text(
        json.dumps({"hand": "icub_left_hand_mk3", "sampler": {"steps": 2}})
    )
    (tmp_path / "not_stage_a").mkdir()
    cfg = EvalConfig(
        test="x",
        variants={
            "vision_only": str(folder),
            "no_touch": str(tmp_path / "missing"),
            "broken": str(tmp_path / "not_stage_a"),
        },
    )
    loaded, skipped = load_variants(cfg)
    assert set(loaded) == {"vision_only"} and loaded["vision_only"].cfg.sampler.steps == 2
    assert "does not exist" in skipped["no_touch"] and "stage_a.json" in skipped["broken"]
    with pytest.raises(ValueError, match="new method names"):
        EvalConfig(test="x", variants={"ours": str(folder)})
    with pytest.raises(ValueError, match="repeated"):
        EvalConfig(test="x", noise=(NOISE[0], NOISE[0]))


def test_per_bin_spread_caps_each_bin_and_keeps_the_order():
    ratios = [(i, r) for i, r in enumerate([0.01, 0.02, 0.03, 0.04, 0.05, 0.5, 0.9, 0.95])]
    assert per_bin_spread(ratios, 5, 2) == [0, 4, 5, 6, 7]
    assert per_bin_spread(ratios, 5, 3) == [0, 2, 4, 5, 6, 7]
    assert per_bin_spread(ratios, 5, 100) == list(range(8))


def test_pick_spread_covers_the_bins():
    ratios = [(0, 0.05), (1, 0.1), (2, 0.15), (3, 0.5), (4, 0.55), (5, 0.95)]
    assert pick_spread(ratios, 5, 3) == [0, 3, 5]
    assert pick_spread(ratios, 5, 4) == [0, 1, 3, 5]
    assert pick_spread(ratios, 5, 10) == [0, 1, 2, 3, 4, 5]
    assert pick_spread(ratios, 5, 0) == []


def test_pick_spread_prefers_objects_not_shown_yet():
    # two bins, each listing object "a" first: without groups both picks are "a"
    ratios = [(0, 0.05), (1, 0.1), (2, 0.15), (3, 0.9), (4, 0.95)]
    groups = {0: "a", 1: "a", 2: "b", 3: "a", 4: "c"}
    assert pick_spread(ratios, 5, 2) == [0, 3]
    assert pick_spread(ratios, 5, 2, groups) == [0, 4]
    assert pick_spread(ratios, 5, 3, groups) == [0, 2, 4]
    # when a bin holds only shown objects it still gives its first sample
    assert pick_spread(ratios, 5, 5, {i: "a" for i in range(5)}) == [0, 1, 2, 3, 4]


def test_run_eval_variants_noise_qualitative_and_speed(grasp_dir, tmp_path):
    torch.set_num_threads(1)
    cfg = EvalConfig(
        test=str(grasp_dir),
        max_samples=1,
        seeds=(0,),
        methods=("ours", "ours_no_guidance", "baseline"),
        variants={"vision_only": "given in the call", "no_touch": str(tmp_path / "missing")},
        noise=NOISE,
        qualitative=2,
        metric_kwargs=QUICK_METRICS,
    )
    out = run_eval(
        cfg,
        tmp_path,
        reconstructor=blob_reconstructor(0),
        variants={"vision_only": blob_reconstructor(1)},
    )
    methods = ["ours", "ours_no_guidance", "vision_only", "baseline"]
    assert list(out["results"]) == methods
    assert "does not exist" in out["skipped"]["no_touch"]
    meta = json.loads((tmp_path / "meta.json").read_text())
    assert meta["skipped"]["no_touch"] == out["skipped"]["no_touch"]
    assert meta["noise"] == [n["name"] for n in NOISE] and meta["qualitative_samples"] == [0]
    # one row per noise setting (and clean) × method × seed, tagged with the setting
    recs = out["records"]
    assert len(recs) == 4 * len(methods)
    assert {r["noise"] for r in recs} == {None, "tactile_3mm", "hand_eye_5mm", "mask_2px"}
    for r in recs:
        assert r["valid"], r
    results = json.loads((tmp_path / "results.json").read_text())
    robustness = json.loads((tmp_path / "robustness.json").read_text())
    assert set(robustness) == {"tactile_3mm", "hand_eye_5mm", "mask_2px"}
    for setting in robustness.values():
        assert list(setting) == methods and setting["ours"]["All"]["n"] == 1
    # the noise changed what every method saw; the clean rows are the ones in results.json
    for m in methods:
        clean = results[m]["All"]
        assert clean["voxel_iou"] is not None
        assert any(
            robustness[s][m]["All"]["voxel_iou"] != clean["voxel_iou"] for s in robustness
        ), m
    # speed: median per stage, the model stages and the baseline's, plus the totals
    speed = results["ours"]["All"]["timings_median_ms"]
    assert {
        "hand_ms",
        "inputs_ms",
        "encode_ms",
        "sample_ms",
        "mesh_ms",
        "total_ms",
        "metrics_ms",
    } <= set(speed)
    assert speed["total_ms"] >= speed["sample_ms"] > 0
    assert results["baseline"]["All"]["timings_median_ms"]["baseline_ms"] > 0
    tables = (tmp_path / "tables.md").read_text()
    for heading in (
        "## Ablations (Table 4 analogue)",
        "## Robustness to input noise",
        "## Speed (median ms per stage",
        "## Skipped methods",
    ):
        assert heading in tables
    ablation = tables.split("## Ablations")[1].split("\n## ")[0]
    assert all(f"| {m} |" in ablation for m in ("ours", "ours_no_guidance", "vision_only"))
    assert "| baseline |" not in ablation
    robust = tables.split("## Robustness")[1].split("\n## ")[0]
    assert "| method | clean | tactile_3mm | hand_eye_5mm | mask_2px |" in robust
    assert "`no_touch`" in tables.split("## Skipped methods")[1]
    # the qualitative grid: 1 row (one sample) × (input, 4 methods, ground truth)
    with Image.open(tmp_path / "qualitative.png") as img:
        assert img.size == (6 * CELL_PX, 1 * CELL_PX)


def test_the_inference_time_ablations_drop_their_inputs(grasp_dir, tmp_path):
    torch.set_num_threads(1)
    rec = blob_reconstructor(0)
    drops = []
    reconstruct = rec.reconstruct
    rec.reconstruct = lambda *a, drop=(), **kw: drops.append(tuple(drop)) or reconstruct(
        *a, drop=drop, **kw)
    methods = ("ours", "ours_no_touch", "ours_no_hand", "ours_vision_only")
    assert set(methods) <= set(METHODS)
    cfg = EvalConfig(test=str(grasp_dir), max_samples=1, seeds=(0,), methods=methods,
                     qualitative=0, metric_kwargs=QUICK_METRICS)
    out = run_eval(cfg, tmp_path, reconstructor=rec)
    assert list(out["results"]) == list(methods)
    assert drops == [(), ("touch",), ("hand",), ("hand", "touch")]
    assert all(r["valid"] for r in out["records"])
    ablation = (tmp_path / "tables.md").read_text().split("## Ablations")[1].split("\n## ")[0]
    assert all(f"| {m} |" in ablation for m in methods)


def test_a_trained_variant_is_evaluated_without_the_inputs_it_was_trained_without(
        grasp_dir, tmp_path):
    torch.set_num_threads(1)
    drops = {}

    def variant(ablation):
        rec = blob_reconstructor(0)
        if ablation is not None:
            rec.flow = FlowTransformer(with_ablation(flow_tiny(), ablation))
        reconstruct = rec.reconstruct

        def recording(*a, drop=(), **kw):  # what the protocol asks this variant to drop
            drops.setdefault(ablation, tuple(drop))
            return reconstruct(*a, drop=drop, **kw)

        rec.reconstruct = recording
        return rec

    names = {"full": None, "no_touch": "no_touch", "vision_only": "vision_only",
             "contact_only": "contact_only"}
    cfg = EvalConfig(test=str(grasp_dir), max_samples=1, seeds=(0,), methods=("baseline",),
                     variants={n: "given in the call" for n in names}, qualitative=0,
                     metric_kwargs=QUICK_METRICS)
    out = run_eval(cfg, tmp_path, variants={n: variant(a) for n, a in names.items()})
    assert drops == {None: (), "no_touch": ("touch",), "vision_only": ("hand", "touch"),
                     "contact_only": ()}
    assert all(r["valid"] for r in out["records"])
    meta = json.loads((tmp_path / "meta.json").read_text())
    assert meta["dropped_inputs"] == {"no_touch": ["touch"], "vision_only": ["hand", "touch"]}


def test_a_finished_run_s_records_are_reused_where_they_would_be_the_same(grasp_dir, tmp_path):
    torch.set_num_threads(1)
    base = dict(test=str(grasp_dir), max_samples=1, seeds=(0,), methods=("baseline",),
                qualitative=0, metric_kwargs=QUICK_METRICS)
    first = run_eval(EvalConfig(**base, variants={"a": "folder a"}), tmp_path / "first",
                     variants={"a": blob_reconstructor(0)})
    # a second run adds variant b and points a at another folder: b and the new a are
    # computed (by models that differ from the first a), the baseline is taken as it was
    cfg = EvalConfig(**base, variants={"a": "another folder", "b": "folder b"})
    second = run_eval(cfg, tmp_path / "second", reuse=tmp_path / "first",
                      variants={"a": blob_reconstructor(1), "b": blob_reconstructor(1)})
    old = {r["method"]: r for r in first["records"]}
    new = {r["method"]: r for r in second["records"]}
    assert new["baseline"] == old["baseline"]
    assert new["a"]["metrics"] != old["a"]["metrics"]  # recomputed with the other model
    assert new["a"]["metrics"] == new["b"]["metrics"]  # the same model, computed here
    meta = json.loads((tmp_path / "second" / "meta.json").read_text())
    assert meta["reused_from"] == str(tmp_path / "first")
    # the reused records are in the new folder's log: a resumed run does not need the old one
    log = (tmp_path / "second" / "records.partial.jsonl").read_text().splitlines()
    assert sum(json.loads(line).get("method") == "baseline" for line in log[1:]) == 1
    # other views or scoring: refused, not mixed
    with pytest.raises(ValueError, match="seeds"):
        run_eval(replace(cfg, seeds=(1,)), tmp_path / "third", reuse=tmp_path / "first")
    with pytest.raises(FileNotFoundError, match="not a finished evaluation"):
        run_eval(cfg, tmp_path / "fourth", reuse=tmp_path / "missing")


def test_a_variant_whose_folder_is_gone_is_tabled_from_the_records_it_left(grasp_dir, tmp_path):
    torch.set_num_threads(1)
    base = dict(test=str(grasp_dir), max_samples=1, seeds=(0,), methods=("baseline",),
                qualitative=0, metric_kwargs=QUICK_METRICS,
                variants={"a": str(tmp_path / "gone")})
    first = run_eval(EvalConfig(**base), tmp_path / "first", variants={"a": blob_reconstructor(0)})
    # each model record says the precision it was computed in (runs in two are not equal)
    used = {r.get("precision") for r in first["records"] if r["method"] == "a"}
    assert len(used) == 1 and used <= {"fp32", "bf16"}  # as this machine resolves "auto"
    assert all("precision" not in r for r in first["records"] if r["method"] == "baseline")
    meta = json.loads((tmp_path / "first" / "meta.json").read_text())
    assert meta["precision"] == {"a": sorted(used)}
    # no folder and nothing to reuse: skipped, as before
    alone = run_eval(EvalConfig(**base), tmp_path / "alone")
    assert "a" in alone["skipped"] and "a" not in alone["results"]
    # every record it needs reused: tabled as it was, nothing computed for it
    again = run_eval(EvalConfig(**base), tmp_path / "again", reuse=tmp_path / "first")
    assert "a" not in again["skipped"]
    assert again["results"]["a"] == first["results"]["a"]
    assert [r for r in again["records"] if r["method"] == "a"] == [
        r for r in first["records"] if r["method"] == "a"]
    # a noise setting its records lack: it cannot be completed, so it is skipped
    noisy = run_eval(EvalConfig(**base, noise=(NOISE[0],)), tmp_path / "noisy",
                     reuse=tmp_path / "first")
    assert "a" in noisy["skipped"] and "a" not in noisy["results"]


def test_the_eval_presets_load():
    full = EvalConfig.from_dict(yaml.safe_load(config_path("eval_full.yaml").read_text()))
    assert {n.name for n in full.noise} == {
        "tactile_3mm",
        "tactile_5mm",
        "hand_eye_5mm",
        "hand_eye_1cm",
        "mask_2px",
        "mask_5px",
    }
    assert [n.magnitude for n in full.noise if n.kind == "hand_eye"] == [0.005, 0.01]
    assert "vision_only" in full.variants and full.qualitative > 0
    assert full.noise_methods == ("ours", "baseline") and full.samples_per_bin == 8
    assert full.to_dict()["noise"][0] == {
        "name": "tactile_3mm",
        "kind": "tactile",
        "magnitude": 0.003,
    }
    quick = EvalConfig.from_dict(yaml.safe_load(config_path("eval_quick.yaml").read_text()))
    assert quick.variants == {} and len(quick.noise) == 3
    ours = EvalConfig.from_dict(yaml.safe_load(config_path("eval_ours.yaml").read_text()))
    assert ours.methods == ("ours",) and ours.variants == {} and not ours.noise
    # the same 40 views as the full preset, so their records pair per view
    assert (ours.test, ours.samples_per_bin, ours.seeds, ours.bins) == (
        full.test,
        full.samples_per_bin,
        full.seeds,
        full.bins,
    )


def test_stride_noise_methods_and_resume_after_an_interruption(grasp_dir, tmp_path):
    torch.set_num_threads(1)
    rec = blob_reconstructor(0)
    calls = []
    reconstruct = rec.reconstruct
    rec.reconstruct = lambda *a, **kw: calls.append(1) or reconstruct(*a, **kw)
    cfg = EvalConfig(
        test=str(grasp_dir),
        sample_stride=2,  # of the 2 grasp views: view 0 only
        seeds=(0,),
        methods=("ours", "baseline"),
        noise=NOISE[:2],
        noise_methods=("baseline",),
        qualitative=0,
        metric_kwargs=QUICK_METRICS,
    )
    out = run_eval(cfg, tmp_path, reconstructor=rec)
    recs = out["records"]
    # one sample; ours clean only, the baseline clean and under both noise settings
    assert {r["sample"] for r in recs} == {0}
    assert sorted((r["method"], r["noise"] or "") for r in recs) == [
        ("baseline", ""),
        ("baseline", "hand_eye_5mm"),
        ("baseline", "tactile_3mm"),
        ("ours", ""),
    ]
    assert len(calls) == 1
    assert all(list(v) == ["baseline"] for v in out["robustness"].values())
    robust = (tmp_path / "tables.md").read_text().split("## Robustness")[1].split("\n## ")[0]
    assert "| baseline |" in robust and "| ours |" not in robust
    # a rerun in the same folder reuses every record (nothing predicted again) ...
    partial = (tmp_path / "records.partial.jsonl").read_text().splitlines()
    assert len(partial) == 1 + len(recs)
    again = run_eval(cfg, tmp_path, reconstructor=rec)
    assert len(calls) == 1 and again["records"] == json.loads(json.dumps(recs, default=float))
    # ... also after a cut-off line; the lost record is made again
    (tmp_path / "records.partial.jsonl").write_text(
        "\n".join(partial[:-1]) + "\n" + partial[-1][:9]
    )
    run_eval(cfg, tmp_path, reconstructor=rec)
    assert len(calls) == 1 + (json.loads(partial[-1])["method"] == "ours")
    # shards: records only, reused by the final run in the same folder
    both = replace(cfg, sample_stride=1)
    shards = tmp_path / "sharded"
    parts = [run_eval(both, shards, reconstructor=rec, shard=(i, 2)) for i in range(2)]
    assert [{r["sample"] for r in p["records"]} for p in parts] == [{0}, {1}]
    assert parts[0]["files"] == [] and not (shards / "results.json").exists()
    n_calls = len(calls)
    final = run_eval(both, shards, reconstructor=rec)
    assert len(calls) == n_calls and len(final["records"]) == 8
    with pytest.raises(ValueError, match="shard"):
        run_eval(both, shards, reconstructor=rec, shard=(2, 2))
    # another config in the same folder is refused, not mixed in
    with pytest.raises(ValueError, match="another eval config"):
        run_eval(replace(cfg, seeds=(1,)), tmp_path, reconstructor=rec)
    with pytest.raises(ValueError, match="not among the methods"):
        replace(cfg, noise_methods=("vision_only",))
    with pytest.raises(ValueError, match="sample_stride"):
        replace(cfg, sample_stride=0)


def test_views_fuse_the_next_views_of_the_grasp_and_get_their_own_rows(grasp_dir, tmp_path):
    torch.set_num_threads(1)
    cfg = EvalConfig(test=str(grasp_dir), seeds=(0,), methods=("ours", "baseline"),
                     views=(1, 2), qualitative=0, metric_kwargs=QUICK_METRICS,
                     noise=(NOISE[1],), noise_methods=("baseline",))
    out = run_eval(cfg, tmp_path, reconstructor=blob_reconstructor(0))
    assert set(out["results"]) == {"ours", "ours@2v", "baseline", "baseline@2v"}
    clean = [r for r in out["records"] if r["noise"] is None]
    by = {(r["sample"], r["method"]): r for r in clean}
    for s in (0, 1):  # one grasp, two views: each fuses the other one
        assert by[(s, "ours@2v")]["frame_samples"] == [1 - s]
        assert by[(s, "ours")]["frame_samples"] == [] and by[(s, "ours")]["views"] == 1
        assert by[(s, "baseline@2v")]["valid"] and by[(s, "ours@2v")]["valid"]
        assert by[(s, "ours@2v")]["view_angles_deg"][0] > 1.0
    ds = ShardedDataset(grasp_dir)
    assert set(out["robustness"]["hand_eye_5mm"]) == {"baseline", "baseline@2v"}
    tables = (tmp_path / "tables.md").read_text()
    assert "By number of views" in tables and "largest angle" in tables
    assert "baseline@2v" in tables and len(ds) == 2
    with pytest.raises(ValueError, match="views"):
        EvalConfig(test=str(grasp_dir), views=(0,))
    too_many = EvalConfig(test=str(grasp_dir), methods=("baseline",), views=(3,), qualitative=0)
    with pytest.raises(ValueError, match="2 views, 3 asked"):
        run_eval(too_many, tmp_path / "three")
