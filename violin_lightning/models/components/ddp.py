"""What makes a training step on several processes equal one process's: masked means over the global batch
(:func:`ddp_counts`) and evaluation batches numbered across the ranks (:func:`global_eval_batch`); and the masked
frame differences (:func:`first_differences`) that A, T and M share."""

from __future__ import annotations

import lightning as L
import torch
from torch import Tensor


def first_differences(x: Tensor, mask: Tensor | None = None) -> Tensor:
    """Frame-to-frame differences along dim 1: ``d[:, t] = x[:, t] - x[:, t-1]``, ``d[:, 0] = 0``.

    ``x [B, F, ...]``; where ``mask [B, F]`` is given, ``d[:, t]`` is 0 unless frames t and t-1 are
    both valid. Units: those of ``x`` per frame.
    """
    d = torch.zeros_like(x)
    d[:, 1:] = x[:, 1:] - x[:, :-1]
    if mask is not None:
        ok = torch.zeros_like(mask)
        ok[:, 1:] = mask[:, 1:] & mask[:, :-1]
        d = d * ok.reshape(ok.shape + (1,) * (x.dim() - 2)).to(x.dtype)
    return d


def ddp_counts(module: L.LightningModule):
    """Under DDP: maps a rank's count of valid entries to ``all_reduce_sum(count) / world_size``, so
    that each rank's masked mean is ``world_size x (its masked sum) / (global count)`` and DDP's
    average of the ranks' gradients is the global masked mean's, as one process at the same global
    batch computes it. None with one process (the plain masked mean)."""
    tr = module._trainer
    if tr is None or int(tr.world_size) <= 1:
        return None
    world, strategy = int(tr.world_size), tr.strategy

    def counts(n: Tensor) -> Tensor:
        return strategy.reduce(n.detach().to(torch.float32).clone(), reduce_op="sum").clamp_min(1) / world

    return counts


def global_eval_batch(trainer, batch_idx: int) -> int:
    """The batch's number in the whole split: the data module deals evaluation batches out to the
    ranks round-robin (rank ``r`` gets ``r, r + world_size, ...``), so rank ``r``'s ``batch_idx``
    is batch ``batch_idx * world_size + r``."""
    if trainer is None or int(trainer.world_size) <= 1:
        return int(batch_idx)
    return int(batch_idx) * int(trainer.world_size) + int(trainer.global_rank)
