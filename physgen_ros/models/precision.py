"""Compute precision of training and inference: fp32, or bfloat16 autocast.

This project's CPUs (Xeon with AMX-BF16 and AVX512-BF16) run conv3d and matmul in bfloat16
~3× faster than in float32 through oneDNN: measured on the `small` presets, a VAE training
step 7.6 s → 2.1 s and a flow velocity call 534 → 202 ms (one thread, busy machine). Autocast
keeps the parameters, the optimiser state and every loss in float32 and only runs the
convolutions and matmuls in bfloat16 (float32 accumulation); model outputs are cast back to
float32 before any loss or physics term sees them. A GPU run may use bf16 as well.
"""

from __future__ import annotations

import contextlib

import torch

PRECISIONS = ("fp32", "bf16")


def check_precision(precision: str) -> str:
    """Return ``precision`` or raise ``ValueError`` naming the known ones."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
    return precision


def autocast(
    precision: str, device: str | torch.device = "cpu"
) -> contextlib.AbstractContextManager:
    """The context to run model forwards in: bfloat16 autocast for ``bf16``, nothing for fp32."""
    check_precision(precision)
    device_type = torch.device(device).type
    if precision == "fp32":
        return contextlib.nullcontext()
    return torch.autocast(device_type, dtype=torch.bfloat16)
