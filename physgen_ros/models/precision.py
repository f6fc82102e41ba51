"""Compute precision of training and inference: ``auto``, fp32, or bfloat16 autocast.

bfloat16 pays only where the CPU has native bf16 arithmetic. Measured in this project:

- a Xeon with AMX-BF16 and AVX512-BF16 runs conv3d and matmul ~3× faster in bf16 through
  oneDNN (a VAE training step 7.6 s → 2.1 s, a flow velocity call 534 → 202 ms, one thread);
- a Xeon with AVX-512 but neither AVX512_BF16 nor AMX runs them 3–5× *slower* in bf16
  (emulated): the shipped bf16 default made a reconstruction 19.2 s against 11.1 s in fp32.

So ``auto`` — the default everywhere a precision is chosen — picks per machine, once per
process (cached): on a CPU without ``avx512_bf16`` / ``amx_bf16`` in its flags, fp32 with no
probe (emulated bf16 is never faster); otherwise a short probe (a 512² matmul and a 32-channel
3×3×3 conv on a 16³ grid, best of 5 after warm-up, in both precisions) and bf16 only if it is
at least 20 % faster. On CUDA, bf16 where the GPU supports it. An explicit ``fp32`` or
``bf16`` is kept as given. :func:`precision_report` says what was chosen and why (bench JSON,
``/diagnostics``, ``pose.json``).

Autocast keeps the parameters, the optimiser state and every loss in float32 and only runs
the convolutions and matmuls in bfloat16 (float32 accumulation); model outputs are cast back
to float32 before any loss or physics term sees them.
"""

from __future__ import annotations

import contextlib
import functools
import time
from pathlib import Path

import torch

from physgen_ros.models.fast_conv import conv3d

PRECISIONS = ("auto", "fp32", "bf16")
BF16_FLAGS = ("avx512_bf16", "amx_bf16")
REPORTED_FLAGS = ("avx2", "avx512f", "avx512_bf16", "amx_bf16")
# bf16 must beat fp32 by this factor in the probe to be chosen (timing noise, casts)
BF16_MIN_SPEEDUP = 1.2


def check_precision(precision: str) -> str:
    """Return ``precision`` or raise ``ValueError`` naming the known ones."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
    return precision


@functools.cache
def cpu_flags() -> frozenset[str]:
    """The CPU's feature flags from ``/proc/cpuinfo`` (empty where it cannot be read)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return frozenset()
    for line in text.splitlines():
        if line.startswith(("flags", "Features")):
            return frozenset(line.split(":", 1)[1].split())
    return frozenset()


def _best_ms(fn, repeats: int = 5, warmup: int = 2) -> float:
    for _ in range(warmup):
        fn()
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best * 1e3


def _probe_cpu() -> dict[str, float]:
    """Matmul and conv3d times [ms] in fp32 and under bf16 autocast on this CPU."""
    g = torch.Generator().manual_seed(0)
    a, b = torch.randn(512, 512, generator=g), torch.randn(512, 512, generator=g)
    x, w = torch.randn(1, 32, 16, 16, 16, generator=g), torch.randn(32, 32, 3, 3, 3, generator=g)
    out = {}
    with torch.no_grad():
        for name, ctx in (("fp32", contextlib.nullcontext),
                          ("bf16", functools.partial(torch.autocast, "cpu", torch.bfloat16))):
            def work(ctx=ctx):
                with ctx():
                    torch.mm(a, b)
                    conv3d(x, w, padding=1)  # the models' conv (fast_conv)

            out[f"{name}_ms"] = round(_best_ms(work), 3)
    return out


@functools.cache
def _auto_choice(device_type: str, threads: int) -> tuple[str, str, tuple]:
    """(precision, reason, probe items) for ``auto`` on this device; cached per process."""
    if device_type == "cuda":
        ok = torch.cuda.is_available() and torch.cuda.is_bf16_supported()
        return ("bf16", "CUDA device with bf16 support", ()) if ok else (
            "fp32", "CUDA device without bf16 support", ())
    if device_type != "cpu":
        return "fp32", f"device type {device_type!r}: fp32 by default", ()
    flags = cpu_flags()
    if flags and not flags & set(BF16_FLAGS):
        return "fp32", "CPU without native bf16 (no avx512_bf16 / amx_bf16): bf16 is emulated", ()
    probe = _probe_cpu()
    speedup = probe["fp32_ms"] / max(probe["bf16_ms"], 1e-9)
    probe["bf16_speedup"] = round(speedup, 2)
    if speedup >= BF16_MIN_SPEEDUP:
        choice, why = "bf16", f"bf16 measured {speedup:.2f}× faster than fp32 on this CPU"
    else:
        choice, why = "fp32", f"bf16 measured only {speedup:.2f}× fp32's speed on this CPU"
    return choice, why, tuple(sorted(probe.items()))


def resolve_precision(precision: str, device: str | torch.device = "cpu") -> str:
    """``fp32`` or ``bf16``: an explicit choice as given, ``auto`` as chosen for this machine."""
    check_precision(precision)
    if precision != "auto":
        return precision
    return _auto_choice(torch.device(device).type, torch.get_num_threads())[0]


def precision_report(precision: str, device: str | torch.device = "cpu") -> dict:
    """What ``precision`` resolves to on this machine and why (JSON-ready)."""
    check_precision(precision)
    flags = sorted(f for f in REPORTED_FLAGS if f in cpu_flags())
    if precision != "auto":
        return {"requested": precision, "resolved": precision, "reason": "explicit",
                "cpu_flags": flags}
    choice, why, probe = _auto_choice(torch.device(device).type, torch.get_num_threads())
    report = {"requested": "auto", "resolved": choice, "reason": why, "cpu_flags": flags}
    if probe:
        report["probe"] = dict(probe)
    return report


def autocast(
    precision: str, device: str | torch.device = "cpu"
) -> contextlib.AbstractContextManager:
    """The context to run model forwards in: bfloat16 autocast for ``bf16`` (or ``auto``
    resolved to it), nothing for fp32."""
    resolved = resolve_precision(precision, device)
    if resolved == "fp32":
        return contextlib.nullcontext()
    return torch.autocast(torch.device(device).type, dtype=torch.bfloat16)
