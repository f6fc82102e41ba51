"""Precision per machine: ``auto`` resolves to a precision this machine supports and runs
fastest by measurement; an explicit choice is kept."""

import pytest
import torch

from physgen_ros.models import precision as prec


def test_auto_resolves_to_a_supported_precision_and_explains_it():
    resolved = prec.resolve_precision("auto")
    assert resolved in ("fp32", "bf16")
    report = prec.precision_report("auto")
    assert report["requested"] == "auto" and report["resolved"] == resolved
    assert report["reason"]
    assert set(report["cpu_flags"]) <= set(prec.REPORTED_FLAGS)
    flags = prec.cpu_flags()
    if flags and not flags & set(prec.BF16_FLAGS):
        assert resolved == "fp32"  # emulated bf16 is never chosen
    if resolved == "bf16":  # only after a probe that measured it faster
        assert report["probe"]["bf16_speedup"] >= prec.BF16_MIN_SPEEDUP
    # the choice runs: autocast gives the resolved dtype
    with prec.autocast("auto"):
        y = torch.mm(torch.ones(4, 4), torch.ones(4, 4))
    assert y.dtype == (torch.bfloat16 if resolved == "bf16" else torch.float32)


@pytest.mark.parametrize("explicit", ["fp32", "bf16"])
def test_an_explicit_choice_is_kept(explicit):
    assert prec.resolve_precision(explicit) == explicit
    assert prec.precision_report(explicit)["resolved"] == explicit
    with prec.autocast(explicit):
        y = torch.mm(torch.ones(4, 4), torch.ones(4, 4))
    assert y.dtype == (torch.bfloat16 if explicit == "bf16" else torch.float32)


def test_the_probe_decides_where_the_flags_allow_bf16(monkeypatch):
    prec._auto_choice.cache_clear()
    monkeypatch.setattr(prec, "cpu_flags", lambda: frozenset({"avx512f", "amx_bf16"}))
    monkeypatch.setattr(prec, "_probe_cpu", lambda: {"fp32_ms": 10.0, "bf16_ms": 4.0})
    assert prec.resolve_precision("auto") == "bf16"
    assert prec.precision_report("auto")["probe"]["bf16_speedup"] == 2.5
    prec._auto_choice.cache_clear()
    monkeypatch.setattr(prec, "_probe_cpu", lambda: {"fp32_ms": 10.0, "bf16_ms": 9.0})
    assert prec.resolve_precision("auto") == "fp32"  # 1.11× is below the margin
    prec._auto_choice.cache_clear()
    monkeypatch.setattr(prec, "cpu_flags", lambda: frozenset({"avx2", "avx512f"}))
    monkeypatch.setattr(prec, "_probe_cpu", lambda: pytest.fail("no probe without bf16 flags"))
    assert prec.resolve_precision("auto") == "fp32"
    prec._auto_choice.cache_clear()


def test_unknown_precisions_are_refused():
    with pytest.raises(ValueError, match="precision must be one of"):
        prec.resolve_precision("fp16")
