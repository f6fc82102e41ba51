"""3D convolutions that stay on oneDNN for one float32 sample on the CPU.

Why (measured with torch 2.13 on the CPU, AMD EPYC, 2 threads): PyTorch sends a float32
CPU conv3d to oneDNN only when the batch is > 1, the kernel is > 3, groups > 1 or
N·C·D·H > 20480 (``ConvParams::use_mkldnn``: "for some case, native is faster"). Every conv
of a K = 1 reconstruction (batch 1, 3³ kernels, at most 64 channels of 16³ or 16 of 24×32²)
therefore ran the native im2col kernel (``slow_conv3d_forward``) and its backward: 32→32
channels at 16³ took 7.5 ms forward against 1.3 ms on oneDNN, 16→16 at 24×32×32 42.5 against
2.4 ms. That made the fp32 path — the one ``precision: auto`` picks on every CPU without
native bf16 — 3.3 s a reconstruction, 21 % of the fp32 matmul peak. bf16 (autocast) always
took oneDNN, so the bf16 path did not have the problem.

The remedy keeps the math and the module (``Conv3d`` is an ``nn.Conv3d``: same parameters,
same state dict, checkpoints load unchanged), and calls ``torch.ops.aten.mkldnn_convolution``
(the op PyTorch itself runs for a batch of two) for one float32 CPU sample:

- without autograd, directly;
- with autograd (guidance gradients; stride 1, dilation 1, groups 1: every conv of the
  decoder), through :class:`_OneDnnConv3d`, whose backward is two more oneDNN convolutions:
  the input gradient is the convolution of the output gradient with the flipped, transposed
  kernel (padding k − 1 − p), the weight gradient the convolution of the padded input, its
  channels as the batch, with the output gradient as the kernel. Measured against PyTorch's
  native backward at batch 1: 32 ch 16³ 1.2 + 1.8 ms against ~20 ms; equal to 1e-6 relative.
  A zero sample beside the real one (batch 2, PyTorch then picks oneDNN) was tried first:
  2-6× slower backward than this, and half its FLOPs were wasted on zeros.

Other cases (batches, bf16 autocast, other devices, padding modes other than zeros, strided
convs under autograd, no oneDNN) are left to PyTorch.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

NATIVE_NUMEL_LIMIT = 20480  # N·C·D·H at or below which torch 2.13 picks its native kernel


def _torch_would_go_native(x: torch.Tensor, weight: torch.Tensor, groups: int) -> bool:
    """PyTorch's float32 CPU rule (ConvParams::use_mkldnn) would pick the native kernel."""
    if x.device.type != "cpu" or x.dtype != torch.float32 or weight.dtype != torch.float32:
        return False
    if x.ndim != 5 or x.shape[0] != 1 or groups > 1:
        return False
    if weight.shape[-1] > 3 and weight.shape[-2] > 3:
        return False
    if x.shape[0] * x.shape[1] * x.shape[2] * x.shape[3] > NATIVE_NUMEL_LIMIT:
        return False
    if torch.is_autocast_enabled("cpu"):  # autocast runs the conv in bf16: oneDNN anyway
        return False
    return torch.backends.mkldnn.is_available() and torch.backends.mkldnn.enabled


def _triple(v: tuple[int, int, int] | int) -> list[int]:
    return [int(i) for i in v] if isinstance(v, tuple | list) else [int(v)] * 3


def conv3d(
    x: torch.Tensor,
    weight: torch.Tensor,
    bias: torch.Tensor | None = None,
    stride: tuple[int, int, int] | int = 1,
    padding: tuple[int, int, int] | int = 0,
    dilation: tuple[int, int, int] | int = 1,
    groups: int = 1,
) -> torch.Tensor:
    """``F.conv3d`` (integer padding only), on oneDNN where PyTorch would not use it."""
    if not _torch_would_go_native(x, weight, groups):
        return F.conv3d(x, weight, bias, stride, padding, dilation, groups)
    pad, step, dil = _triple(padding), _triple(stride), _triple(dilation)
    needs_grad = torch.is_grad_enabled() and (
        x.requires_grad or weight.requires_grad or (bias is not None and bias.requires_grad)
    )
    if not needs_grad:
        return torch.ops.aten.mkldnn_convolution(x.contiguous(), weight, bias, pad, step, dil, 1)
    if step != [1, 1, 1] or dil != [1, 1, 1] or any(p > k - 1 for p, k in zip(
        pad, weight.shape[2:], strict=True
    )):
        return F.conv3d(x, weight, bias, stride, padding, dilation, groups)
    return _OneDnnConv3d.apply(x, weight, bias, pad)


class _OneDnnConv3d(torch.autograd.Function):
    """Stride-1 conv3d of one float32 sample, forward and backward on oneDNN (module doc)."""

    @staticmethod
    def forward(ctx, x, weight, bias, padding):
        ctx.save_for_backward(x, weight)
        ctx.padding, ctx.has_bias = padding, bias is not None
        one = [1, 1, 1]
        return torch.ops.aten.mkldnn_convolution(x.contiguous(), weight, bias, padding, one, one, 1)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_out):
        x, weight = ctx.saved_tensors
        pad, one = ctx.padding, [1, 1, 1]
        conv = torch.ops.aten.mkldnn_convolution
        g = grad_out.contiguous()
        grad_x = grad_w = grad_b = None
        if ctx.needs_input_grad[0]:
            flipped = weight.flip(2, 3, 4).transpose(0, 1).contiguous()
            back_pad = [k - 1 - p for k, p in zip(weight.shape[2:], pad, strict=True)]
            grad_x = conv(g, flipped, None, back_pad, one, one, 1)
        if ctx.needs_input_grad[1]:
            # (C_in, 1, D + 2p, ...) ⋆ (C_out, 1, D_out, ...) → (C_in, C_out, k, k, k)
            xp = F.pad(x, [p for p in reversed(pad) for _ in (0, 1)]).transpose(0, 1)
            grad_w = conv(xp.contiguous(), g.transpose(0, 1).contiguous(), None,
                          [0, 0, 0], one, one, 1).transpose(0, 1)
        if ctx.has_bias and ctx.needs_input_grad[2]:
            grad_b = g.sum(dim=(0, 2, 3, 4))
        return grad_x, grad_w, grad_b, None


class Conv3d(nn.Conv3d):
    """``nn.Conv3d`` whose batch-1 float32 CPU calls run on oneDNN (module docstring)."""

    def _conv_forward(
        self, input: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None
    ) -> torch.Tensor:
        if self.padding_mode != "zeros" or isinstance(self.padding, str):
            return super()._conv_forward(input, weight, bias)
        return conv3d(input, weight, bias, self.stride, self.padding, self.dilation, self.groups)
