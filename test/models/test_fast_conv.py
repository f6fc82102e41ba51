"""fast_conv: one float32 CPU sample's conv3d on oneDNN, forward and backward, equal to
PyTorch's own convolution (its native kernel is the reference), and counted by the bench."""

import pytest
import torch
import torch.nn.functional as F
from torch import nn

from physgen_ros.bench.benchmark import flop_counter
from physgen_ros.models.fast_conv import Conv3d, _torch_would_go_native, conv3d

# (input shape, out channels, kernel, padding, stride): the decoder's convs and a few others
CASES = [
    ((1, 32, 16, 16, 16), 32, 3, 1, 1),
    ((1, 16, 12, 10, 8), 64, 3, 1, 1),  # non-cubic, channels up
    ((1, 8, 9, 7, 6), 1, 3, 1, 1),  # one output channel (the SDF head)
    ((1, 32, 8, 8, 8), 16, 1, 0, 1),  # 1×1 skip
    ((1, 4, 10, 10, 10), 6, 3, 0, 1),  # no padding
    ((1, 8, 10, 10, 10), 8, 3, 1, 2),  # strided (the encoder)
]


def _relative(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a - b).abs().max() / b.abs().max().clamp_min(1e-12))


@pytest.mark.parametrize(("shape", "c_out", "k", "pad", "stride"), CASES)
def test_forward_and_gradients_equal_pytorchs_convolution(shape, c_out, k, pad, stride):
    g = torch.Generator().manual_seed(0)
    x = torch.randn(shape, generator=g)
    w = torch.randn(c_out, shape[1], k, k, k, generator=g) / (shape[1] * k**3) ** 0.5
    b = torch.randn(c_out, generator=g)
    assert _torch_would_go_native(x, w, 1)  # every case is one PyTorch sends native
    with torch.no_grad():
        ref = F.conv3d(x, w, b, stride, pad)
        assert _relative(conv3d(x, w, b, stride, pad), ref) < 1e-5
        assert _relative(conv3d(x, w, None, stride, pad), F.conv3d(x, w, None, stride, pad)) < 1e-5

    xs = [x.clone().requires_grad_() for _ in range(2)]
    ws = [w.clone().requires_grad_() for _ in range(2)]
    bs = [b.clone().requires_grad_() for _ in range(2)]
    out_ref = F.conv3d(xs[0], ws[0], bs[0], stride, pad)
    out = conv3d(xs[1], ws[1], bs[1], stride, pad)
    grad = torch.randn(out_ref.shape, generator=g)
    out_ref.backward(grad)
    out.backward(grad)
    assert _relative(out.detach(), out_ref.detach()) < 1e-5
    for mine, theirs in ((xs[1], xs[0]), (ws[1], ws[0]), (bs[1], bs[0])):
        assert _relative(mine.grad, theirs.grad) < 1e-5


def test_only_the_input_or_only_the_weight_may_need_a_gradient():
    g = torch.Generator().manual_seed(1)
    x, w = torch.randn(1, 8, 8, 8, 8, generator=g), torch.randn(8, 8, 3, 3, 3, generator=g)
    xr = x.clone().requires_grad_()
    conv3d(xr, w, None, 1, 1).square().sum().backward()
    xq = x.clone().requires_grad_()
    F.conv3d(xq, w, None, 1, 1).square().sum().backward()
    assert _relative(xr.grad, xq.grad) < 1e-5
    wr = w.clone().requires_grad_()
    conv3d(x, wr, None, 1, 1).square().sum().backward()
    wq = w.clone().requires_grad_()
    F.conv3d(x, wq, None, 1, 1).square().sum().backward()
    assert _relative(wr.grad, wq.grad) < 1e-5


def test_the_native_kernel_no_longer_runs_for_one_sample():
    from torch.profiler import ProfilerActivity, profile

    conv = Conv3d(16, 16, 3, padding=1)
    x = torch.randn(1, 16, 12, 12, 12, requires_grad=True)
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        with torch.no_grad():
            conv(x)
        conv(x).sum().backward()
    names = {e.key for e in prof.key_averages()}
    assert not {n for n in names if "slow_conv3d" in n}, names
    assert "aten::mkldnn_convolution" in names


def test_batches_autocast_and_other_dtypes_are_left_to_pytorch():
    w = torch.randn(8, 8, 3, 3, 3)
    assert not _torch_would_go_native(torch.randn(2, 8, 8, 8, 8), w, 1)  # a batch: oneDNN
    assert not _torch_would_go_native(torch.randn(1, 64, 20, 20, 8), torch.randn(8, 64, 3, 3, 3), 1)
    assert not _torch_would_go_native(torch.randn(1, 8, 8, 8, 8).double(), w.double(), 1)
    assert not _torch_would_go_native(torch.randn(1, 8, 8, 8, 8), w, 2)  # groups
    with torch.autocast("cpu", dtype=torch.bfloat16):
        assert not _torch_would_go_native(torch.randn(1, 8, 8, 8, 8), w, 1)


def test_conv3d_module_loads_an_nn_conv3d_state_dict_and_matches_it():
    torch.manual_seed(2)
    plain = nn.Conv3d(4, 8, 3, padding=1)
    fast = Conv3d(4, 8, 3, padding=1)
    fast.load_state_dict(plain.state_dict())
    x = torch.randn(1, 4, 6, 7, 5)
    with torch.no_grad():
        assert _relative(fast(x), plain(x)) < 1e-5
    reflect = Conv3d(4, 8, 3, padding=1, padding_mode="reflect")  # left to nn.Conv3d
    reflect.load_state_dict(plain.state_dict())
    plain_reflect = nn.Conv3d(4, 8, 3, padding=1, padding_mode="reflect")
    plain_reflect.load_state_dict(plain.state_dict())
    with torch.no_grad():
        assert torch.equal(reflect(x), plain_reflect(x))


def test_the_bench_counts_the_fast_path_flops():
    # 2 · C_out · C_in · k³ · D·H·W multiply-adds forward; the backward's two convs the same each
    c_in, c_out, dhw = 8, 16, (6, 5, 4)
    x = torch.randn(1, c_in, *dhw, requires_grad=True)
    w = torch.randn(c_out, c_in, 3, 3, 3, requires_grad=True)
    forward = 2 * c_out * c_in * 27 * 6 * 5 * 4
    with flop_counter() as counter, torch.no_grad():
        conv3d(x, w, None, 1, 1)
    assert counter.get_total_flops() == forward
    with flop_counter() as counter:
        conv3d(x, w, None, 1, 1).sum().backward()
    assert counter.get_total_flops() == 3 * forward
