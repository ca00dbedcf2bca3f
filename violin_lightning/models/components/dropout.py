"""Dropout whose mask is cheap to draw on CPU.

``torch.nn.Dropout`` on CPU draws one Bernoulli sample per element from the Mersenne twister; at the
demo's sizes that costs more than the matrix products around it (at width 128 T spends a third of its
training step in ``aten::bernoulli_``, docs/benchmarks.md). :class:`ByteDropout` draws 64-bit words
instead and uses seven bytes of each as seven independent uniform bytes: an element is kept when its
byte is at least ``round(p * 256)``, so the rate is ``p`` quantised to a multiple of 1/256 (0.1 is
26/256 = 0.1016) and the kept elements are scaled by ``256 / (256 - round(p * 256))``, so that the
expected output is the input, as in ``nn.Dropout``. Seven bytes per word because ``random_`` on int64
bounds the word below 2**63, which biases its top byte. The draws come from torch's generator, so a
seeded run is reproducible.

On other devices, or when asked for a rate that quantises to 0 or 256, it falls back to
``torch.nn.functional.dropout`` with ``p``. It holds no parameters or buffers: swapping it for
``nn.Dropout`` leaves a state dict unchanged.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

#: The dropout implementations a model may ask for: torch's, or :class:`ByteDropout`.
DROPOUTS = ("torch", "bytes")


def byte_dropout(x: Tensor, p: float, training: bool = True) -> Tensor:
    """``x`` with each element zeroed with probability ``round(p * 256) / 256`` and the rest scaled to
    keep the expectation (see the module docstring); ``x`` itself when not training or ``p == 0``."""
    if not training or p <= 0:
        return x
    k = int(round(float(p) * 256))
    if x.device.type != "cpu" or k <= 0 or k >= 256 or not x.is_floating_point():
        return F.dropout(x, p, True)
    n = x.numel()
    words = torch.empty((n + 6) // 7, dtype=torch.int64, device=x.device).random_()
    u = words.view(torch.uint8).view(-1, 8)[:, :7].reshape(-1)[:n].view(x.shape)
    return x * (u >= k).to(x.dtype).mul_(256.0 / (256 - k))


class ByteDropout(nn.Dropout):
    """``nn.Dropout`` with the mask drawn as bytes (:func:`byte_dropout`); the same ``p`` and interface."""

    def forward(self, x: Tensor) -> Tensor:
        return byte_dropout(x, self.p, self.training)


def make_dropout(p: float, kind: str = "torch") -> nn.Dropout:
    """An ``nn.Dropout(p)`` (``kind="torch"``) or a :class:`ByteDropout(p)` (``kind="bytes"``)."""
    if kind not in DROPOUTS:
        raise ValueError(f"dropout kind must be one of {DROPOUTS}, got {kind!r}")
    return ByteDropout(p) if kind == "bytes" else nn.Dropout(p)
