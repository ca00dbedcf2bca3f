"""The paper config builds and trains: a few optimizer steps of the paper-size M (and A for L_ARD)
at a reduced batch and window on the CPU, through the same code as ``make gpu-check``."""

from __future__ import annotations

import math

import pytest


@pytest.mark.timeout(300)
def test_paper_config_runs_a_few_steps_on_cpu():
    from violin_lightning.gpu_check import check

    res = check(steps=1, batch=1, device="cpu", precision="32-true", overrides=["data.window=8"])
    assert [r["phase"] for r in res] == [1, 2]
    assert res[0]["lambda_ard"] == 0.0 and res[1]["lambda_ard"] > 0
    for r in res:
        assert math.isfinite(r["loss"]) and r["ms_per_step"] > 0
