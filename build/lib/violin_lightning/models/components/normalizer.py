"""Per-channel normalisation with statistics held in buffers (saved in every checkpoint).

Public API (stable)::

    Normalizer(shape: Sequence[int] | int)
        .mean         buffer [*shape] float32 (persistent)
        .std          buffer [*shape] float32 (persistent), always >= the eps given to set_stats
        .initialized  buffer [] bool (persistent), True once set_stats has been called
        .set_stats(mean, std, eps: float = 1e-6) -> None     # numpy or tensor, shape [*shape]
        .normalize(x: Tensor [..., *shape]) -> Tensor [..., *shape]      (x - mean) / std
        .denormalize(x: Tensor [..., *shape]) -> Tensor [..., *shape]    x * std + mean

This is the only code in the project that normalises or denormalises (``docs/design.md``). The
statistics come from the training split (``datamodule.stats``) and are copied into the buffers at fit
start; because they are buffers they move with the module's device and are stored in its checkpoint,
so generation needs no dataset. ``normalize``/``denormalize`` broadcast over any leading dimensions
and compute in the input's dtype.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import Tensor, nn


class Normalizer(nn.Module):
    """Per-channel affine normalisation ``(x - mean) / std`` over the trailing ``shape`` dims.

    Args:
        shape: the trailing shape of the statistics, e.g. ``(77, 3)`` for the model tensor or
            ``128`` for the mel spectrogram.

    Before :meth:`set_stats` is called the statistics are the identity (mean 0, std 1) and
    ``initialized`` is False; callers that need real statistics check ``initialized`` (or call
    :meth:`require_initialized`).
    """

    mean: Tensor
    std: Tensor
    initialized: Tensor

    def __init__(self, shape: Sequence[int] | int) -> None:
        super().__init__()
        self.shape = (int(shape),) if isinstance(shape, int) else tuple(int(s) for s in shape)
        self.register_buffer("mean", torch.zeros(self.shape))
        self.register_buffer("std", torch.ones(self.shape))
        self.register_buffer("initialized", torch.tensor(False))

    @torch.no_grad()
    def set_stats(self, mean: np.ndarray | Tensor, std: np.ndarray | Tensor, eps: float = 1e-6) -> None:
        """Copy statistics into the buffers (in place, keeping device and dtype).

        ``std`` is clamped from below at ``eps`` (a constant channel, e.g. a fixed bow row, would
        otherwise divide by zero). Raises ``ValueError`` on a shape mismatch or non-finite values.
        """
        m = torch.as_tensor(np.asarray(mean) if not isinstance(mean, Tensor) else mean)
        s = torch.as_tensor(np.asarray(std) if not isinstance(std, Tensor) else std)
        for name, v in (("mean", m), ("std", s)):
            if tuple(v.shape) != self.shape:
                raise ValueError(
                    f"Normalizer.set_stats: {name} has shape {tuple(v.shape)}, expected {self.shape}"
                )
            if not torch.isfinite(v).all():
                raise ValueError(f"Normalizer.set_stats: {name} has non-finite values")
        if (s < 0).any():
            raise ValueError("Normalizer.set_stats: std has negative values")
        self.mean.copy_(m.to(self.mean))
        self.std.copy_(s.to(self.std).clamp_min(eps))
        self.initialized.fill_(True)

    def require_initialized(self, what: str = "Normalizer") -> None:
        """Raise ``RuntimeError`` if :meth:`set_stats` was never called (nor loaded from a checkpoint)."""
        if not bool(self.initialized):
            raise RuntimeError(
                f"{what}: normalisation statistics were never set; they are set from "
                "datamodule.stats at fit start or restored from a checkpoint"
            )

    def _check(self, x: Tensor) -> None:
        if tuple(x.shape[x.dim() - len(self.shape) :]) != self.shape:
            raise ValueError(
                f"Normalizer: input trailing shape {tuple(x.shape)} does not end with {self.shape}"
            )

    def normalize(self, x: Tensor) -> Tensor:
        """``(x - mean) / std`` for ``x [..., *shape]`` (units of ``x`` in, unitless out)."""
        self._check(x)
        return (x - self.mean.to(x.dtype)) / self.std.to(x.dtype)

    def denormalize(self, x: Tensor) -> Tensor:
        """``x * std + mean`` for ``x [..., *shape]``: the exact inverse of :meth:`normalize`."""
        self._check(x)
        return x * self.std.to(x.dtype) + self.mean.to(x.dtype)

    def extra_repr(self) -> str:
        return f"shape={self.shape}"
