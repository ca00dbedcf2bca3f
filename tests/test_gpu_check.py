"""The paper config builds and trains: a few optimizer steps of the paper-size M (and A for L_ARD)
at a reduced batch and window on the CPU, through the same code as ``make gpu-check``; its FLOP count
against the formula, and its MFU against the matmul peak it measured."""

from __future__ import annotations

import math

import pytest
import torch


def test_step_flops_count_linear_layers_and_cpu_attention_by_the_formula():
    """One ``nn.MultiheadAttention`` forward + backward on the CPU: the four projections
    (3 × 2·B·L·d·d each: forward, and two backward matmuls) and the attention itself (QKᵀ and AV:
    4·B·L²·d forward, 2.5× that backward, the formula of the CUDA kernels) — the CPU kernel is counted."""
    from violin_lightning.commands.gpu_check import step_flops

    B, L, d = 2, 100, 64
    mha = torch.nn.MultiheadAttention(d, 4, batch_first=True)
    x = torch.randn(B, L, d, requires_grad=True)
    got = step_flops(lambda b: mha(b, b, b, need_weights=False)[0].sum(), x)
    proj = 4 * 3 * 2 * B * L * d * d
    attn = 4 * B * L * L * d
    assert got == proj + attn + int(2.5 * attn)


def test_matmul_peak_is_the_flop_rate_of_a_matmul():
    from violin_lightning.commands.gpu_check import matmul_peak

    peak = matmul_peak("cpu", n=256, repeats=2)
    assert 1e8 < peak < 1e13  # between 0.1 GFLOP/s and 10 TFLOP/s on any CPU


@pytest.mark.timeout(300)
def test_paper_config_runs_a_few_steps_on_cpu():
    from violin_lightning.commands.gpu_check import check

    res = check(steps=1, batch=1, device="cpu", precision="32-true", overrides=["data.window=8"])
    assert [r["phase"] for r in res] == [1, 2]
    assert res[0]["lambda_ard"] == 0.0 and res[1]["lambda_ard"] > 0
    for r in res:
        assert math.isfinite(r["loss"]) and r["ms_per_step"] > 0
        assert r["gflop_per_step"] > 0 and 0 < r["mfu"] < 1.5
        achieved = r["gflop_per_step"] * 1e9 / (r["ms_per_step"] / 1000)
        assert r["mfu"] == pytest.approx(achieved / (r["matmul_peak_tflops"] * 1e12), rel=0.02)
    assert res[1]["gflop_per_step"] > res[0]["gflop_per_step"]  # phase 2 adds A's forward and backward
