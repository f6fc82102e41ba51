"""Benchmarks behind ``physgen bench ...``: each returns one flat dict printed as a JSON line.

Benchmarks measure; tests check correctness. Figures from these go into issue notes.
"""

from __future__ import annotations

import os
import platform
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch


def machine_info() -> dict:
    """The facts a timing needs next to it."""
    return {
        "cpu_count": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "machine": platform.machine(),
        "python": platform.python_version(),
    }


def time_calls(fn: Callable[[], object], repeats: int, warmup: int = 1) -> np.ndarray:
    """Wall-clock milliseconds of ``repeats`` calls of ``fn`` after ``warmup`` untimed calls."""
    if repeats < 1:
        raise ValueError(f"repeats must be ≥ 1, got {repeats}")
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return np.asarray(times)


def bench_sdf(repeats: int = 5) -> dict:
    """64³ SDF of the iCub mk3 left hand mesh (icub-models, ~40k faces) on a tight placement."""
    from physgen_ros.geometry.placement import canonical_placement
    from physgen_ros.geometry.sdf import mesh_to_sdf
    from physgen_ros.geometry.urdf_mesh import load_urdf, posed_mesh
    from physgen_ros.resources import icub_model_file

    mesh = posed_mesh(load_urdf(icub_model_file("left_hand_mk3")))
    placement = canonical_placement(mesh.vertices, mesh.vertices.mean(axis=0, keepdims=True))
    sdf = None

    def run() -> None:
        nonlocal sdf
        sdf = mesh_to_sdf(mesh.vertices, mesh.faces, placement)

    times = time_calls(run, repeats)
    return {
        "bench": "sdf",
        "ms_median": round(float(np.median(times)), 1),
        "ms_min": round(float(times.min()), 1),
        "repeats": repeats,
        "resolution": placement.resolution,
        "faces": len(mesh.faces),
        "inside_voxels": int((sdf < 0).sum()),
        **machine_info(),
    }


def bench_data(objects: int = 2, grasps: int = 10, views: int = 24) -> dict:
    """Grasp-scene samples per minute of ``physgen data generate`` with every core.

    The default is the paper's shape of a dataset (10 grasps × 24 views per object), one object
    per core, so the per-object work (SDF volume, grasp synthesis) is amortised as it is in a
    real run; the time covers everything from start to written shards.
    """
    import tempfile

    from physgen_ros.data.generate import GenerateConfig, generate

    cfg = GenerateConfig(kind="grasp", objects=objects, views=views, grasps_per_object=grasps)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        summary = generate(cfg, tmp, workers=os.cpu_count(), progress=False)
        seconds = time.perf_counter() - t0
        size = sum(p.stat().st_size for p in Path(tmp).glob("shard_*"))
    n = summary["samples_written"]
    return {
        "bench": "data",
        "grasp_samples_per_minute": round(60.0 * n / seconds, 1),
        "samples": n,
        "seconds": round(seconds, 1),
        "mb_per_sample": round(size / max(n, 1) / 1e6, 3),
        "workers": summary["workers"],
        **machine_info(),
    }


def matmul_peak_gflops(
    n: int = 1024, repeats: int = 20, dtype: torch.dtype = torch.float32
) -> float:
    """Achieved matmul GFLOP/s in ``dtype`` with torch's current threads (the peak proxy)."""
    a, b = torch.randn(n, n, dtype=dtype), torch.randn(n, n, dtype=dtype)
    times = time_calls(lambda: a @ b, repeats, warmup=3)
    return 2.0 * n**3 / (float(np.median(times)) * 1e-3) / 1e9


def flop_counter():
    """torch's ``FlopCounterMode`` that also counts attention on the CPU.

    torch registers FLOP formulas for the CUDA attention kernels only: on the CPU,
    ``scaled_dot_product_attention`` runs ``_scaled_dot_product_flash_attention_for_cpu``,
    which the stock counter skips (0 FLOP: every ``gflop_per_run`` measured before this
    counter left out the transformer's attention products, Q·Kᵀ and A·V). Its forward and backward
    get the stock SDPA formulas here (4·B·H·Lq·Lk·D forward, 2.5× that backward).
    """
    from torch.utils.flop_counter import (
        FlopCounterMode,
        conv_flop_count,
        sdpa_backward_flop_count,
        sdpa_flop_count,
    )

    # custom_mapping hands the formulas shapes (it wraps them itself)
    def forward(query, key, value, *args, out_shape=None, **kwargs) -> int:
        return sdpa_flop_count(query, key, value)

    def backward(grad_out, query, key, value, *args, out_shape=None, **kwargs) -> int:
        return sdpa_backward_flop_count(grad_out, query, key, value)

    def mkldnn_conv(x, weight, bias, padding, stride, dilation, groups, out_shape=None) -> int:
        return conv_flop_count(x, weight, out_shape)

    aten = torch.ops.aten
    return FlopCounterMode(
        display=False,
        custom_mapping={
            aten._scaled_dot_product_flash_attention_for_cpu: forward,
            aten._scaled_dot_product_flash_attention_for_cpu_backward: backward,
            # models.fast_conv calls it directly (one float32 sample on the CPU), forward and
            # backward; the stock counter sees only aten.convolution
            aten.mkldnn_convolution: mkldnn_conv,
        },
    )


def flops_by_module(counter) -> dict[str, float]:
    """GFLOP per model part (flow transformer and its children, VAE encoder and decoder) of a
    ``FlopCounterMode`` run: where a reconstruction's work goes."""
    out = {}
    for name, ops in counter.get_flop_counts().items():
        if name == "Global" or name.count(".") > 1:
            continue
        out[name] = round(sum(ops.values()) / 1e9, 2)
    return out


def bench_stage_a(
    checkpoint: str | None = None, repeats: int = 3, precision: str | None = None,
    views: int = 1,
) -> dict:
    """Stage A inference on one grasp observation: K = 1 and K = 4, guidance on (defaults).

    ``checkpoint``: a Stage A folder, by default the shipped one with its inference defaults
    (``stage_a.json``); ``"untrained"`` runs the ``small`` presets with random weights and the
    default sampler (the cost of a run depends on the architecture and the sampler settings,
    not on the weights' values). ``precision`` (``auto``, ``fp32``, ``bf16``) replaces the
    folder's, e.g. ``fp32`` on a bf16 machine to time what CPUs without native bf16 run. The
    matmul peak is measured in float32 and bfloat16 in the
    same run, so the achieved fraction of the machine is visible for either precision.
    ``views`` > 1 also times the fused reconstruction of that many views of the grasp
    (``views_ms_median``, ``views_over_k1``, its peak-normalised figure) in the same run.
    """
    import resource

    from physgen_ros.data.grasps import GraspConfig, synthesize_grasps
    from physgen_ros.data.samples import SampleConfig, grasp_samples, sample_observation
    from physgen_ros.data.shapes import make_object
    from physgen_ros.geometry.posed_sdf import build_object_volume
    from physgen_ros.hand.model import HandModel
    from physgen_ros.inference.pipeline import Reconstructor
    from physgen_ros.models.flow import FlowTransformer
    from physgen_ros.models.flow_config import flow_small
    from physgen_ros.models.precision import (
        BF16_FLAGS,
        check_precision,
        cpu_flags,
        precision_report,
    )
    from physgen_ros.models.vae import StructureVAE, vae_small
    from physgen_ros.touch.sensor_file import load_sensor_file

    hand = HandModel.from_description()
    sensors = load_sensor_file(hand.description.sensors_path())
    if checkpoint is None:
        from physgen_ros.resources import default_checkpoint

        try:
            checkpoint = str(default_checkpoint())
        except FileNotFoundError:
            checkpoint = "untrained"
    if checkpoint != "untrained":
        rec = Reconstructor.from_checkpoint(checkpoint)
    else:
        torch.manual_seed(0)
        rec = Reconstructor(StructureVAE(vae_small()), FlowTransformer(flow_small()), hand, sensors)
    if precision is not None:
        sampler = replace(rec.cfg.sampler, precision=check_precision(precision))
        rec.cfg = replace(rec.cfg, sampler=sampler)
    obj = make_object("bottle", 3)
    grasp = synthesize_grasps(hand, sensors, obj.mesh, seed=0, cfg=GraspConfig(max_grasps=1))[0]
    volume = build_object_volume(obj.mesh.vertices, obj.mesh.faces, resolution=48)
    if views < 1:
        raise ValueError(f"views must be ≥ 1, got {views}")
    samples = list(grasp_samples(
        obj, volume, grasp, 0, hand, sensors, views, np.random.default_rng(0), SampleConfig()
    ))
    obs = sample_observation(*samples[0])  # the first view of a one-view run, as before
    others = [sample_observation(a, m) for a, m in samples[1:]]
    fusion = replace(rec.cfg.fusion, max_frames=views, min_view_angle_deg=0.0)
    # the fp32 peak is noisy on shared machines: the best of several short probes, before
    # and after the timed runs
    peaks = [matmul_peak_gflops(repeats=5) for _ in range(3)]
    rec.reconstruct(obs)  # warm-up: allocations, caches, the auto-precision probe
    k1 = time_calls(lambda: rec.reconstruct(obs), repeats, warmup=0)
    k4 = time_calls(lambda: rec.reconstruct(obs, k=4), repeats, warmup=0)
    fused = (time_calls(lambda: rec.reconstruct(obs, frames=others, fusion=fusion), repeats,
                        warmup=1) if others else None)
    with flop_counter() as counter:
        stages = rec.reconstruct(obs).timings_ms
    peaks += [matmul_peak_gflops(repeats=5) for _ in range(3)]
    peak = max(peaks)
    precision = precision_report(rec.cfg.sampler.precision)
    # emulated bf16 is 3-50x slower: its peak is measured only where it is native (or used)
    peak_bf16 = (
        round(matmul_peak_gflops(repeats=5, dtype=torch.bfloat16), 1)
        if cpu_flags() & set(BF16_FLAGS) or precision["resolved"] == "bf16"
        else None
    )
    ms, ms4 = float(np.median(k1)), float(np.median(k4))
    gflop = counter.get_total_flops() / 1e9
    in_use_peak = peak_bf16 if precision["resolved"] == "bf16" else peak
    multi = {}
    if fused is not None:
        msv = float(np.median(fused))
        multi = {"views": views, "views_ms_median": round(msv, 1),
                 "views_over_k1": round(msv / ms, 2),
                 "views_peak_normalised_gflop": round(msv * peak / 1e3, 1)}
    return {
        "bench": "stage-a",
        "ms_median": round(ms, 1),
        "k4_ms_median": round(ms4, 1),
        "k4_over_k1": round(ms4 / ms, 2),
        # the work the fp32 matmul peak would do during one reconstruction [GFLOP]: a target
        # that means the same on every machine
        "peak_normalised_gflop": round(ms * peak / 1e3, 1),
        "k4_peak_normalised_gflop": round(ms4 * peak / 1e3, 1),
        **multi,
        "stage_ms": stages,
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
        "gflop_per_run": round(gflop, 2),
        "gflop_by_module": flops_by_module(counter),
        "achieved_fraction_of_peak": round(gflop / (ms * 1e-3) / in_use_peak, 3),
        "matmul_peak_gflops": round(peak, 1),
        "matmul_peak_probes_gflops": [round(p, 1) for p in peaks],
        "matmul_peak_gflops_bf16": peak_bf16,
        "steps": rec.cfg.sampler.steps,
        "precision": rec.cfg.sampler.precision,
        "precision_resolved": precision,
        "cpu_flags": precision["cpu_flags"],
        "guidance": {
            k: getattr(rec.cfg.sampler.guidance, k) for k in ("enabled", "start_step", "interval")
        },
        "checkpoint": checkpoint,
        "repeats": repeats,
        **machine_info(),
    }
