"""The optimiser both models use: AdamW with a linear warm-up, stepped every iteration."""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import torch


def adamw_with_warmup(
    params: Iterable[torch.nn.Parameter],
    lr: float,
    weight_decay: float,
    warmup_steps: int,
    betas: Sequence[float] = (0.9, 0.999),
) -> dict:
    """Lightning's ``configure_optimizers`` result: AdamW over the parameters that require gradients,
    its learning rate ramped linearly from ``lr / warmup_steps`` to ``lr`` over ``warmup_steps``
    optimiser steps and constant after (no warm-up when ``warmup_steps <= 0``)."""
    opt = torch.optim.AdamW([p for p in params if p.requires_grad], lr=lr, weight_decay=weight_decay,
                            betas=tuple(betas))
    warm = max(int(warmup_steps), 0)

    def factor(step: int) -> float:
        return 1.0 if warm == 0 else min(1.0, (step + 1) / warm)

    sched = torch.optim.lr_scheduler.LambdaLR(opt, factor)
    return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step", "frequency": 1}}
