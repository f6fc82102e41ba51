"""The benchmark's FLOP counter counts attention on the CPU (torch's stock counter does not:
its SDPA formulas cover the CUDA kernels only), against the closed forms."""

import torch
import torch.nn.functional as F

from physgen_ros.bench.benchmark import flop_counter
from physgen_ros.models.layers import CrossAttention


def test_cpu_attention_forward_and_backward_are_counted_by_their_closed_forms():
    b, h, lq, lk, d = 2, 5, 64, 48, 32
    q = torch.randn(b, h, lq, d, requires_grad=True)
    k, v = torch.randn(b, h, lk, d), torch.randn(b, h, lk, d)
    forward = 4 * b * h * lq * lk * d  # Q·Kᵀ and A·V, two FLOPs a multiply-add
    with flop_counter() as counter:
        out = F.scaled_dot_product_attention(q, k, v)
    assert counter.get_total_flops() == forward
    with flop_counter() as counter:
        out.sum().backward()
    assert counter.get_total_flops() == 2.5 * forward  # dV, dA (from dO), dQ and dK


def test_a_cross_attention_layer_counts_its_projections_and_its_attention():
    n, lq, lk, dim, ctx, heads = 1, 40, 24, 20, 12, 4
    layer = CrossAttention(dim, ctx, heads)
    x, context = torch.randn(n, lq, dim), torch.randn(n, lk, ctx)
    projections = 2 * n * (lq * dim * dim + lk * ctx * 2 * dim + lq * dim * dim)  # q, kv, proj
    attention = 4 * n * lq * lk * dim  # over the heads: H·(Lq·Lk·D/H)
    with torch.no_grad(), flop_counter() as counter:
        layer(x, context)
    assert counter.get_total_flops() == projections + attention
